"""Training of the single-Sérsic CNN: seeded, checkpointed every epoch, resumable.

``train(config, out_dir)`` reads the training and validation stamp stores into memory,
optimizes the Gaussian negative log-likelihood of the normalized targets
(``galsurvey.nets.targets``) and writes ``OUT/checkpoint.pt`` after every epoch and, at the
end, the shipped artefacts ``OUT/model.pt`` (weights) and ``OUT/model_card.json``.
Re-running with ``resume=True`` continues from the checkpoint and gives the same weights
as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .. import __version__
from ..config import TrainingConfig
from ..errors import InputError, OutputExistsError
from ..evaluate import parameter_errors
from ..io.outputs import sha256_file
from ..io.stamps import open_stamps
from .architectures import build_network
from .augment import dihedral
from .device import autocast, set_threads, use_bf16
from .targets import N_TARGETS, PARAMETERS, decode, encode, preprocess

__all__ = ["TrainResult", "gaussian_nll", "load_training_set", "train"]

CHECKPOINT = "checkpoint.pt"
WEIGHTS = "model.pt"
CARD = "model_card.json"
_LOG_VAR_RANGE = (-12.0, 6.0)


@dataclass(frozen=True)
class TrainingSet:
    """Stretched images (N, 1, 128, 128), normalized targets (N, 6), truth PA and magnitudes."""

    images: torch.Tensor
    targets: torch.Tensor
    pa: torch.Tensor
    mag: np.ndarray
    attrs: dict


@dataclass(frozen=True)
class TrainResult:
    """Where the model went and how it did on the validation set."""

    out_dir: Path
    weights: Path
    card: Path
    val_loss: float
    seconds: float


def load_training_set(store, n: int = 0) -> TrainingSet:
    """Read the first ``n`` (0 = all) stamps of a stamp store with their targets."""
    stamps = open_stamps(store)
    if stamps.attrs.get("model") != "sersic":
        raise InputError(f"{store} holds {stamps.attrs.get('model')} stamps; the Sérsic CNN trains on sersic stamps")
    count = len(stamps) if n == 0 else min(n, len(stamps))
    truth = stamps.truth().iloc[:count]
    images = preprocess(stamps.images[:count])
    targets = torch.from_numpy(encode(truth.mag, truth.re, truth.n, truth.q, truth.pa))
    return TrainingSet(images, targets, torch.from_numpy(truth.pa.to_numpy(np.float32)), truth.mag.to_numpy(),
                       stamps.attrs)


def gaussian_nll(output: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean Gaussian negative log-likelihood (without the constant) of (N, 12) outputs."""
    mean = output[:, :N_TARGETS].float()
    log_var = output[:, N_TARGETS:].float().clamp(*_LOG_VAR_RANGE)
    return 0.5 * (log_var + (targets - mean) ** 2 * torch.exp(-log_var)).mean()


def _augment(images, targets, pa, generator):
    n = len(images)
    flips = torch.rand(3, n, generator=generator) < 0.5
    images, pa = dihedral(images, pa, flips[0], flips[1], flips[2])
    targets = targets.clone()
    two_pa = torch.deg2rad(2.0 * pa)
    targets[:, 4], targets[:, 5] = torch.cos(two_pa), torch.sin(two_pa)
    return images, targets


def _network(config: TrainingConfig):
    if config.architecture == "galnet":
        return build_network("galnet", width=config.width, stem_stride=config.stem_stride)
    return build_network("paper")


def _optimizer(config: TrainingConfig, net, steps_total: int):
    if config.optimizer == "sgd":
        opt = torch.optim.SGD(net.parameters(), lr=config.learning_rate, momentum=0.9, nesterov=True,
                              weight_decay=config.weight_decay)
    else:
        opt = torch.optim.AdamW(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.learning_rate, total_steps=steps_total,
                                                pct_start=0.15)
    return opt, sched


@torch.inference_mode()
def evaluate_outputs(net, images: torch.Tensor, bf16: bool, batch: int = 512) -> torch.Tensor:
    """Network outputs (N, 12) float32 for preprocessed images, in eval mode."""
    net.eval()
    outs = []
    for i in range(0, len(images), batch):
        with autocast(bf16):
            outs.append(net(images[i:i + batch].contiguous(memory_format=torch.channels_last)).float())
    return torch.cat(outs)


def _errors_and_sigmas(outputs: torch.Tensor, data: TrainingSet, sigma_scale: dict | None = None):
    pred = decode(outputs[:, :N_TARGETS].numpy(), outputs[:, N_TARGETS:].clamp(*_LOG_VAR_RANGE).numpy(),
                  sigma_scale=sigma_scale)
    truth = decode(data.targets.numpy(), np.zeros_like(data.targets.numpy()))
    for p in PARAMETERS:
        err = parameter_errors(pred[p], truth[p], p)
        yield p, err, pred[f"{p}_err"] / (truth[p] if p in ("re", "n") else 1.0)


def calibrate_sigmas(outputs: torch.Tensor, data: TrainingSet) -> dict:
    """Per-parameter factors that make the ±1σ intervals hold 68.27% of the (validation) truths."""
    return {p: float(np.quantile(np.abs(err) / sigma, 0.6827)) for p, err, sigma in _errors_and_sigmas(outputs, data)}


def validation_metrics(outputs: torch.Tensor, data: TrainingSet, sigma_scale: dict | None = None) -> dict:
    """NLL, and per parameter the dispersion (68th percentile of |err - median|) and ±1σ coverage."""
    metrics = {"nll": float(gaussian_nll(outputs, data.targets))}
    for p, err, sigma in _errors_and_sigmas(outputs, data, sigma_scale):
        med = np.median(err)
        metrics[f"{p}_bias"] = float(med)
        metrics[f"{p}_dispersion"] = float(np.percentile(np.abs(err - med), 68))
        metrics[f"{p}_coverage_1sigma"] = float(np.mean(np.abs(err) <= sigma))
    return metrics


def _save_atomic(obj, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.partial")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(config: TrainingConfig, out_dir: str | os.PathLike, *, base_dir: str | os.PathLike = ".",
          resume: bool = False, progress: bool = True, epochs_this_run: int | None = None) -> TrainResult | None:
    """Train the CNN of ``config``; write checkpoints and the final model into ``out_dir``.

    ``epochs_this_run`` stops after that many epochs (for batch jobs with a wall-time
    limit; continue with ``resume=True``) and then returns None.

    Raises
    ------
    InputError
        If a store is missing or of the wrong kind.
    OutputExistsError
        If ``out_dir`` already holds a model or checkpoint and ``resume`` is False.
    """
    out_dir, base_dir = Path(out_dir), Path(base_dir)
    checkpoint_path = out_dir / CHECKPOINT
    if not resume and out_dir.exists() and any((out_dir / f).exists() for f in (CHECKPOINT, WEIGHTS)):
        raise OutputExistsError(f"{out_dir} already holds a model or checkpoint; pass --resume or choose another -o")
    set_threads(config.threads)
    bf16 = use_bf16(config.bf16)
    torch.manual_seed(config.seed)
    train_set = load_training_set(base_dir / config.train_store, config.n_train)
    val_set = load_training_set(base_dir / config.val_store, config.n_val)
    _check_compatible(train_set.attrs, val_set.attrs)

    net = _network(config).to(memory_format=torch.channels_last)
    steps_per_epoch = -(-len(train_set.images) // config.batch_size)
    opt, sched = _optimizer(config, net, steps_per_epoch * config.epochs)
    start_epoch, history, elapsed = 0, [], 0.0
    if resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, weights_only=False)
        if state["config"] != dataclasses.asdict(config):
            raise InputError(f"{checkpoint_path} was made with another training config; resume with the same one")
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start_epoch, history, elapsed = state["epoch"], state["history"], state["seconds"]
        if "torch_rng" in state:  # checkpoints of galsurvey 0.1.0 before dropout RNG was saved lack it
            torch.set_rng_state(state["torch_rng"])
    out_dir.mkdir(parents=True, exist_ok=True)

    last_epoch = config.epochs if epochs_this_run is None else min(config.epochs, start_epoch + epochs_this_run)
    for epoch in range(start_epoch, last_epoch):
        t0 = time.perf_counter()
        generator = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
        order = torch.randperm(len(train_set.images), generator=generator)
        net.train()
        running = 0.0
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{config.epochs}", disable=not progress,
                   leave=False)
        for step in bar:
            idx = order[step * config.batch_size:(step + 1) * config.batch_size]
            images, targets = train_set.images[idx], train_set.targets[idx]
            if config.augment:
                images, targets = _augment(images, targets, train_set.pa[idx], generator)
            with autocast(bf16):
                output = net(images.contiguous(memory_format=torch.channels_last))
            loss = gaussian_nll(output, targets)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            sched.step()
            running += loss.detach().item()
            bar.set_postfix(loss=f"{running / (step + 1):.3f}")
        metrics = validation_metrics(evaluate_outputs(net, val_set.images, bf16), val_set)
        elapsed += time.perf_counter() - t0
        history.append({"epoch": epoch + 1, "train_nll": running / steps_per_epoch, **metrics,
                        "seconds": round(elapsed, 1)})
        if progress:
            print(f"epoch {epoch + 1}: train nll {running / steps_per_epoch:.3f}  val nll {metrics['nll']:.3f}  "
                  f"mag disp {metrics['mag_dispersion']:.3f}  re disp {metrics['re_dispersion']:.3f}  "
                  f"n disp {metrics['n_dispersion']:.3f}  q disp {metrics['q_dispersion']:.3f}  ({elapsed:.0f} s)",
                  flush=True)
        _save_atomic({"model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                      "epoch": epoch + 1, "history": history, "seconds": elapsed,
                      "config": dataclasses.asdict(config), "torch_rng": torch.get_rng_state()}, checkpoint_path)
    if last_epoch < config.epochs:
        return None

    return _export(net, config, history, train_set, val_set, out_dir, elapsed, bf16)


def _check_compatible(a: dict, b: dict) -> None:
    for key in ("pixel_scale_arcsec", "zero_point_ab"):
        if a["instrument"][key] != b["instrument"][key]:
            raise InputError(f"training and validation stores differ in {key}")


def _export(net, config, history, train_set, val_set, out_dir: Path, elapsed: float, bf16: bool) -> TrainResult:
    weights = out_dir / WEIGHTS
    state = {k: v.to(torch.bfloat16) if v.is_floating_point() else v for k, v in net.state_dict().items()}
    _save_atomic(state, weights)
    # The card's validation metrics are those of the shipped (bf16-rounded) weights, with
    # the predicted sigmas scaled so that ±1σ holds 68.27% of the validation truths.
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
    outputs = evaluate_outputs(net, val_set.images, bf16)
    sigma_scale = calibrate_sigmas(outputs, val_set)
    shipped_metrics = validation_metrics(outputs, val_set, sigma_scale)
    inst = train_set.attrs["instrument"]
    card = {
        "name": f"sersic-{config.architecture}",
        "galsurvey_version": __version__,
        "task": "single-Sérsic parameters (mag, re, n, q, pa) with 1-sigma uncertainties",
        "architecture": config.architecture,
        "architecture_kwargs": ({"width": config.width, "stem_stride": config.stem_stride}
                                if config.architecture == "galnet" else {}),
        "weights": WEIGHTS,
        "weights_dtype": "bfloat16",
        "sha256": sha256_file(weights),
        "stamp_size": train_set.images.shape[-1],
        "pixel_scale_arcsec": inst["pixel_scale_arcsec"],
        "zero_point_ab": inst["zero_point_ab"],
        "instrument": inst,
        "noise": train_set.attrs["noise"],
        "training_config": dataclasses.asdict(config),
        "data": {"train": {"seed": train_set.attrs["seed"], "n": len(train_set.images)},
                 "val": {"seed": val_set.attrs["seed"], "n": len(val_set.images)}},
        "training_seconds": round(elapsed, 1),
        "sigma_scale": sigma_scale,
        "validation": shipped_metrics,
        "history": history,
        "torch_version": torch.__version__,
    }
    card_path = out_dir / CARD
    tmp = card_path.with_name(f".{CARD}.partial")
    tmp.write_text(json.dumps(card, indent=2) + "\n")
    os.replace(tmp, card_path)
    return TrainResult(out_dir, weights, card_path, shipped_metrics["nll"], elapsed)
