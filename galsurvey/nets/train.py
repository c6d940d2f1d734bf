"""Training of the CNNs: seeded, checkpointed every epoch, resumable.

``train(config, out_dir)`` reads the training and validation stamp stores into memory,
optimizes the Gaussian negative log-likelihood of the task's normalized targets
(``galsurvey.nets.targets``), plus for the ``bulge_disk`` task the class-balanced
cross-entropy of its star / sersic / bulge_disk head, and writes ``OUT/checkpoint.pt`` after every epoch and, at the
end, the shipped artefacts ``OUT/model.pt`` (weights) and ``OUT/model_card.json``.
Re-running with ``resume=True`` continues from the checkpoint and gives the same weights
as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .. import __version__
from ..config import TrainingConfig
from ..errors import InputError, OutputExistsError
from ..evaluate.metrics import COMPONENT_MIN_FRACTION, MAG_BINS, dispersion, parameter_errors, scaled_sigma
from ..io.cutouts import SHARE_GROUPS
from ..io.outputs import sha256_file
from ..io.stamps import open_stamps
from ..psf_image import psf_fwhm_arcsec
from .architectures import build_network, is_conditioned
from .augment import dihedral
from .conditions import (
    PSF_RADII,
    bin_index,
    card_psf_radii,
    cell_sigma_scale,
    centred_mask_share,
    condition_cells,
    condition_vectors,
    mask_share_group,
    signal_magnitude,
)
from .device import autocast, float32_state, set_threads, use_bf16
from .domain import TrainingDomain, galaxy_ranges
from .targets import CLASS_OF_STAMP_MODEL, TASKS, Task, class_probabilities, preprocess

__all__ = ["TrainResult", "gaussian_nll", "load_training_set", "task_loss", "train"]

_DESCRIPTION = {
    "survey": "one network told each stamp's noise and PSF: single-Sérsic parameters, bulge + disk parameters "
              "and the class (star, sersic, bulge_disk), with 1-sigma uncertainties calibrated per noise, PSF, "
              "signal and masking",
    "sersic": "single-Sérsic parameters (mag, re, n, q, pa) with 1-sigma uncertainties",
    "bulge_disk": "bulge + disk parameters (total mag, B/T, bulge re, n, q, disk re, q, total re, disk PA) with "
                  "1-sigma uncertainties, and the class (star, sersic, bulge_disk) with calibrated probabilities",
}
#: Cells of the per-condition error calibration: ranges of background rms and of PSF FWHM.
CALIBRATION_NOISE_BINS = 4
CALIBRATION_FWHM_BINS = 3
#: ... and ranges of the predicted magnitude against the noise (conditions.signal_magnitude), fitted in turn.
CALIBRATION_SIGNAL_BINS = 5
CALIBRATION_ROUNDS = 2
#: Fewest stamps of a head in a cell for the cell to get its own factors.
MIN_CALIBRATION_STAMPS = 50
CHECKPOINT = "checkpoint.pt"
WEIGHTS = "model.pt"
CARD = "model_card.json"
_LOG_VAR_RANGE = (-12.0, 6.0)
#: Class label of a stamp that does not train the class head (torch's cross-entropy ``ignore_index``).
UNLABELLED = -100
#: Sersic log-priors (relative to bulge_disk's; star's stays 0) tried by :func:`calibrate_class_prior`.
_CLASS_PRIOR_GRID = np.linspace(-3.0, 3.0, 121)


@dataclass(frozen=True)
class TrainingSet:
    """Stretched images (N, 1, 128, 128) with what the task learns from them.

    ``targets`` (N, T) are NaN, and ``has_targets`` False, for stamps that only train the
    class head; ``labels`` (N,) are the class indices (-1 for a task without classes, :data:`UNLABELLED` for a
    stamp that does not train the class head);
    ``pa`` is the truth PA that augmentation transforms (NaN where there are no targets).
    """

    images: torch.Tensor
    targets: torch.Tensor
    has_targets: torch.Tensor
    labels: torch.Tensor
    pa: torch.Tensor
    attrs: dict
    class_stores: list = dataclasses.field(default_factory=list)  # model, seed and count of each class store
    conditions: list = dataclasses.field(default_factory=list)  # noise and PSF of each store (_conditions)
    condition_vectors: torch.Tensor | None = None  # (N, N_CONDITIONS) for a conditioned network
    background_rms: np.ndarray | None = None  # (N,) per stamp, e-/s (cutout sets)
    psf_fwhm_arcsec: np.ndarray | None = None  # (N,) per stamp (cutout sets)
    mag: np.ndarray | None = None  # (N,) true total AB magnitude (cutout sets)
    bt: np.ndarray | None = None  # (N,) true B/T, NaN but for bulge + disks (cutout sets)
    unusable: np.ndarray | None = None  # (N, S, ceil(S / 8)) the masks' nonzero pixels, np.packbits (cutout sets)
    re: np.ndarray | None = None  # (N,) true semi-major half-light radius (total), arcsec; NaN for stars (cutout sets)

    def mask_share(self, outputs: torch.Tensor, task: Task) -> np.ndarray | None:
        """(N,) :func:`~galsurvey.nets.conditions.centred_mask_share` of each stamp at the radius the network
        predicts from ``outputs`` (None for a set without masks)."""
        if self.unusable is None:
            return None
        re_px = task.predicted_radius(outputs.numpy()) / self.attrs["instrument"]["pixel_scale_arcsec"]
        size = self.images.shape[-1]
        return np.concatenate([
            centred_mask_share(np.unpackbits(self.unusable[i:i + 1024], axis=-1, count=size).astype(bool),
                               re_px[i:i + 1024])
            for i in range(0, len(re_px), 1024)]) if len(re_px) else np.zeros(0)


@dataclass(frozen=True)
class TrainResult:
    """Where the model went and how it did on the validation set."""

    out_dir: Path
    weights: Path
    card: Path
    val_loss: float
    seconds: float


def load_training_set(store, n: int = 0, task: Task = TASKS["sersic"], class_stores=(), n_class: int = 0,
                      class_bt_range=(0.0, 1.0), psf_radii: str = PSF_RADII) -> TrainingSet:
    """Read the first ``n`` (0 = all) stamps of a stamp store with their targets.

    For a task with a class head, the first ``n_class`` stamps of each of ``class_stores``
    join them, labelled by their stores' model and without regression targets.

    Parameters
    ----------
    store : path-like
        A stamp store of the task's ``stamp_model``.
    n : int
        Stamps to read from ``store`` (0 = all).
    task : Task
        What the network learns (default: the single-Sérsic task).
    class_stores : sequence of path-like
        Star or sersic stamp stores for the class head only (same pixel scale and zero point).
    n_class : int
        Stamps to read from each class store (0 = all).
    class_bt_range : (float, float)
        A cutout set's bulge + disks label the class head only where B/T lies in this range
        (``training.class_bt_range``); the others are :data:`UNLABELLED`.
    psf_radii : {"apertures", "pixel_shells"}
        How a cutout set's condition vectors measure the PSFs' radii
        (:func:`~galsurvey.nets.conditions.psf_table`; an older model's card may name the other).

    Returns
    -------
    TrainingSet

    Raises
    ------
    InputError
        If a store holds the wrong model, or a class store a different pixel scale or zero point.
    """
    stamps = open_stamps(store)
    if task.parts:
        return _load_cutout_set(stamps, store, n, task, class_bt_range, psf_radii)
    if stamps.attrs.get("model") != task.stamp_model:
        raise InputError(f"{store} holds {stamps.attrs.get('model')} stamps; the {task.name} CNN trains on "
                         f"{task.stamp_model} stamps")
    count = len(stamps) if n == 0 else min(n, len(stamps))
    truth = stamps.truth().iloc[:count]
    parts_images = [preprocess(stamps.images[:count])]
    parts_targets = [torch.from_numpy(task.encode(truth))]
    parts_pa = [torch.from_numpy(truth[task.pa_key].to_numpy(np.float32))]
    parts_labels = [torch.full((count,), CLASS_OF_STAMP_MODEL[task.stamp_model] if task.classes else -1)]
    class_info, conditions = [], [_conditions(stamps)]
    for extra in class_stores:
        other = open_stamps(extra)
        model = other.attrs.get("model")
        if model not in CLASS_OF_STAMP_MODEL or model == task.stamp_model:
            raise InputError(f"{extra} holds {model} stamps; class stores hold star or sersic stamps")
        _check_compatible(stamps.attrs, other.attrs)
        k = len(other) if n_class == 0 else min(n_class, len(other))
        parts_images.append(preprocess(other.images[:k]))
        parts_targets.append(torch.full((k, task.n_targets), float("nan")))
        parts_pa.append(torch.full((k,), float("nan")))
        parts_labels.append(torch.full((k,), CLASS_OF_STAMP_MODEL[model]))
        class_info.append({"model": model, "seed": other.attrs["seed"], "n": k})
        conditions.append(_conditions(other))
    targets = torch.cat(parts_targets)
    return TrainingSet(torch.cat(parts_images), targets, ~torch.isnan(targets[:, 0]), torch.cat(parts_labels).long(),
                       torch.cat(parts_pa), stamps.attrs, class_info, conditions)


def join_training_sets(sets) -> TrainingSet:
    """One set of the stamps of several (of the same instrument, e.g. validation cutout sets of several seeds):
    its arrays joined in order, the first set's ``attrs``.

    Raises
    ------
    InputError
        If the sets differ in pixel scale or zero point, or only some of them carry a field.
    """
    first = sets[0]
    for other in sets[1:]:
        _check_compatible(first.attrs, other.attrs)
    joined = {}
    for f in dataclasses.fields(TrainingSet):
        values = [getattr(s, f.name) for s in sets]
        if f.name == "attrs":
            joined[f.name] = first.attrs
        elif isinstance(values[0], list):
            joined[f.name] = [v for value in values for v in value]
        elif all(v is None for v in values):
            joined[f.name] = None
        elif any(v is None for v in values):
            raise InputError(f"only some of the sets have {f.name}: join sets of one kind")
        else:
            joined[f.name] = torch.cat(values) if isinstance(values[0], torch.Tensor) else np.concatenate(values)
    return TrainingSet(**joined)


def _load_cutout_set(stamps, store, n: int, task: Task, class_bt_range, psf_radii: str) -> TrainingSet:
    """A cutout set (``simulate cutouts``) for the one-pass task: every stamp trains its model's regression
    head and (bulge + disks only where B/T lies in ``class_bt_range``) the class head, and comes with its
    condition vector."""
    if stamps.attrs.get("model") != task.stamp_model:
        raise InputError(f"{store} holds {stamps.attrs.get('model')} stamps; the {task.name} model trains on "
                         f"cutout sets (galsurvey simulate cutouts)")
    count = len(stamps) if n == 0 else min(n, len(stamps))
    truth = stamps.truth().iloc[:count]
    targets = torch.from_numpy(task.encode(truth))
    labels = torch.tensor([CLASS_OF_STAMP_MODEL[m] for m in truth["model"]], dtype=torch.long)
    bt = truth["bt"].to_numpy(float)  # NaN but for bulge + disks
    lo, hi = class_bt_range
    one_component = (truth["model"] == "bulge-disk").to_numpy() & ~((bt >= lo) & (bt <= hi))
    labels[torch.from_numpy(one_component)] = UNLABELLED
    scale = stamps.pixel_scale_arcsec
    rms = truth["background_rms"].to_numpy(float)
    psf_index = truth["psf_index"].to_numpy(np.int64)
    vectors = condition_vectors(rms, stamps.psf, scale, psf_index, psf_radii)
    has = torch.isfinite(targets).any(dim=1)
    unusable = None if stamps.masks is None else np.concatenate(
        [np.packbits(np.asarray(stamps.masks[i:min(i + 1024, count)]) != 0, axis=-1) for i in range(0, count, 1024)])
    return TrainingSet(preprocess(stamps.images[:count]), targets, has, labels,
                       torch.from_numpy(truth["pa"].to_numpy(np.float32)), stamps.attrs, [], [],
                       torch.from_numpy(vectors), rms, truth["psf_fwhm_arcsec"].to_numpy(float),
                       truth["mag"].to_numpy(float), bt, unusable, re=truth["re"].to_numpy(float))


def _conditions(stamps) -> dict:
    """The noise and PSF a stamp store was made with (for the model card's training domain)."""
    scale = stamps.attrs["instrument"]["pixel_scale_arcsec"]
    return {"background_rms": float(stamps.attrs["noise"]["background_rms"]),
            "psf_fwhm_arcsec": psf_fwhm_arcsec(stamps.psf, scale), "pixel_scale_arcsec": scale}


def gaussian_nll(output: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean Gaussian negative log-likelihood (without the constant) of (N, 2T) outputs (means, log-variances).

    Parameters
    ----------
    output : (N, 2T) float tensor
        Network outputs: means, then log-variances (clamped to [-12, 6]); further columns are ignored.
    targets : (N, T) float tensor
        Normalized targets (:func:`~galsurvey.nets.targets.encode`), all finite.

    Returns
    -------
    0-d float32 tensor
        The mean over stamps and targets.
    """
    t = targets.shape[1]
    mean = output[:, :t].float()
    log_var = output[:, t:2 * t].float().clamp(*_LOG_VAR_RANGE)
    return 0.5 * (log_var + (targets - mean) ** 2 * torch.exp(-log_var)).mean()


def task_loss(output: torch.Tensor, targets: torch.Tensor, has_targets: torch.Tensor, labels: torch.Tensor,
              task: Task, class_weights: torch.Tensor | None = None, class_loss_weight: float = 1.0) -> torch.Tensor:
    """Gaussian NLL over the stamps with targets, plus the weighted cross-entropy of the class head.

    Parameters
    ----------
    output : (N, n_outputs) float tensor
        Network outputs: means, log-variances and class logits.
    targets : (N, T) float tensor
        Normalized targets (NaN for class-only stamps).
    has_targets : (N,) bool tensor
        Stamps with regression targets.
    labels : (N,) int64 tensor
        Class indices of the stamps (used only for a task with classes).
    task : Task
        Gives T and whether there is a class head.
    class_weights : (K,) float tensor, optional
        Per-class weights of the cross-entropy (None: equal).
    class_loss_weight : float
        Weight of the cross-entropy beside the Gaussian NLL.

    Returns
    -------
    0-d float32 tensor
    """
    loss = output.new_zeros((), dtype=torch.float32)
    for part, t0, o0 in task.regression_parts:
        rows = has_targets & torch.isfinite(targets[:, t0]) if task.parts else has_targets
        if rows.any():
            loss = loss + gaussian_nll(output[rows, o0:o0 + 2 * part.n_targets],
                                       targets[rows, t0:t0 + part.n_targets])
    if task.classes:
        logits = output[:, task.class_offset:].float()
        loss = loss + class_loss_weight * torch.nn.functional.cross_entropy(logits, labels, weight=class_weights)
    return loss


def _class_weights(labels: torch.Tensor, n_classes: int) -> torch.Tensor:
    """Weights that make every class count equally in the cross-entropy (equal priors)."""
    counts = torch.bincount(labels[labels >= 0], minlength=n_classes).float().clamp(min=1.0)
    return counts.sum() / (n_classes * counts)


def _augment(images, targets, pa, task: Task, generator):
    n = len(images)
    flips = torch.rand(3, n, generator=generator) < 0.5
    images, pa = dihedral(images, pa, flips[0], flips[1], flips[2])
    targets = targets.clone()
    two_pa = torch.deg2rad(2.0 * pa)
    for part, t0, _ in task.regression_parts:
        i_cos, i_sin = (t0 + i for i in part.pa_targets)
        rows = torch.isfinite(targets[:, i_cos])  # rows of another head keep their NaN
        targets[rows, i_cos], targets[rows, i_sin] = torch.cos(two_pa[rows]), torch.sin(two_pa[rows])
    return images, targets


def _architecture_kwargs(config: TrainingConfig, task: Task) -> dict:
    galnets = ("galnet", "conditioned_galnet")
    kwargs = {"width": config.width, "stem_stride": config.stem_stride} if config.architecture in galnets else {}
    if task.name != "sersic":  # the shipped single-Sérsic card predates n_outputs; its default is right
        kwargs["n_outputs"] = task.n_outputs
    return kwargs


def _network(config: TrainingConfig, task: Task):
    return build_network(config.architecture, **_architecture_kwargs(config, task))


def _optimizer(config: TrainingConfig, net, steps_total: int):
    if config.optimizer == "sgd":
        opt = torch.optim.SGD(net.parameters(), lr=config.learning_rate, momentum=0.9, nesterov=True,
                              weight_decay=config.weight_decay)
    else:
        opt = torch.optim.AdamW(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.learning_rate, total_steps=steps_total,
                                                pct_start=0.15)
    return opt, sched


def _batchnorms(net) -> list:
    return [m for m in net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]


@torch.no_grad()
def recompute_batchnorm(net, data: TrainingSet, bf16: bool, batch_size: int = 256) -> None:
    """Set every BatchNorm layer's running statistics to the average over ``data``'s batches (not the
    exponential average of the last batches of training), as ``training.freeze_batchnorm`` holds them."""
    layers = _batchnorms(net)
    momenta = [m.momentum for m in layers]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    net.train()
    for i in range(0, len(data.images), batch_size):
        conditions = None if data.condition_vectors is None else data.condition_vectors[i:i + batch_size]
        with autocast(bf16):
            forward(net, data.images[i:i + batch_size], conditions)
    for m, momentum in zip(layers, momenta, strict=True):
        m.momentum = momentum
    net.eval()


def forward(net, images: torch.Tensor, conditions: torch.Tensor | None):
    """The network's outputs for a batch, with its condition vectors if it takes them.

    Parameters
    ----------
    net : torch.nn.Module
    images : (N, 1, S, S) float32 tensor
        Preprocessed stamps.
    conditions : (N, N_CONDITIONS) float32 tensor or None
        Their condition vectors (for a conditioned network).
    """
    images = images.contiguous(memory_format=torch.channels_last)
    return net(images, conditions) if is_conditioned(net) else net(images)


@torch.inference_mode()
def evaluate_outputs(net, images: torch.Tensor, bf16: bool, batch: int = 512,
                     conditions: torch.Tensor | None = None) -> torch.Tensor:
    """Network outputs (N, n_outputs) float32 for preprocessed images, in eval mode."""
    net.eval()
    outs = []
    for i in range(0, len(images), batch):
        with autocast(bf16):
            outs.append(forward(net, images[i:i + batch],
                                None if conditions is None else conditions[i:i + batch]).float())
    return torch.cat(outs)


def _metric_name(task: Task, part: Task, p: str) -> str:
    """A validation metric's parameter name: ``mag``, or ``bulge_disk.mag`` for a one-pass task's heads."""
    return f"{part.name}.{p}" if task.parts else p


def _errors_and_sigmas(outputs: torch.Tensor, data: TrainingSet, task: Task, sigma_scale: dict | None = None,
                       rows_of: np.ndarray | None = None):
    """Per parameter of each head: its name, errors and (scaled) sigmas over the stamps with its targets (and
    in ``rows_of``, a boolean mask of stamps, when given). ``sigma_scale`` maps names to factors or arrays."""
    for part, t0, o0 in task.regression_parts:
        t = part.n_targets
        has = data.has_targets.numpy() & np.isfinite(data.targets[:, t0].numpy())
        if rows_of is not None:
            has &= rows_of
        if not has.any():
            continue
        out = outputs[has].numpy()
        scale = None
        if sigma_scale:  # a factor per parameter, or per stamp: keep the rows of this head
            names = {p: _metric_name(task, part, p) for p in part.parameters}
            scale = {p: np.asarray(sigma_scale[k])[has] if np.ndim(sigma_scale[k]) else sigma_scale[k]
                     for p, k in names.items() if k in sigma_scale}
        pred = part.decode(out[:, o0:o0 + t], np.clip(out[:, o0 + t:o0 + 2 * t], *_LOG_VAR_RANGE),
                           sigma_scale=scale)
        targets = data.targets[has, t0:t0 + t].numpy()
        truth = part.decode(targets, np.zeros_like(targets))
        for p in part.parameters:
            yield (_metric_name(task, part, p), parameter_errors(pred[p], truth[p], p),
                   scaled_sigma(pred[f"{p}_err"], truth[p], p))


def calibrate_sigmas(outputs: torch.Tensor, data: TrainingSet, task: Task, rows_of: np.ndarray | None = None
                     ) -> dict:
    """Per-parameter factors that make the ±1σ intervals hold 68.27% of the (validation) truths (of the
    stamps in ``rows_of``, when given)."""
    return {p: float(np.quantile(np.abs(err) / sigma, 0.6827))
            for p, err, sigma in _errors_and_sigmas(outputs, data, task, rows_of=rows_of)}


def _factors_per_bin(outputs, data: TrainingSet, task: Task, sigma_scale: dict, index: np.ndarray, n_bins: int,
                     fallback: dict) -> dict:
    """Per parameter, the further factor of each bin of ``index`` that makes ±1σ (already scaled by
    ``sigma_scale``) hold 68.27% of the truths there; a bin with fewer than :data:`MIN_CALIBRATION_STAMPS`
    stamps of a head takes ``fallback``."""
    factors = {p: np.array([float(fallback[p])] * n_bins) for p in fallback}
    for k in range(n_bins):
        for p, err, sigma in _errors_and_sigmas(outputs, data, task, sigma_scale, rows_of=index == k):
            if len(err) >= MIN_CALIBRATION_STAMPS:
                factors[p][k] = np.quantile(np.abs(err) / sigma, 0.6827)
    return factors


def calibrate_sigmas_per_condition(outputs: torch.Tensor, data: TrainingSet, task: Task, overall: dict) -> dict:
    """The error factors per cell of background rms and PSF FWHM, along the signal and by masking: the model
    card's ``sigma_scale_cells``.

    The cells split the (validation) stamps into :data:`CALIBRATION_NOISE_BINS` equal-count ranges of rms
    and :data:`CALIBRATION_FWHM_BINS` of FWHM; the signal axis into :data:`CALIBRATION_SIGNAL_BINS`
    equal-count ranges of :func:`~galsurvey.nets.conditions.signal_magnitude` of the predicted magnitude (so
    that bright galaxies do not carry the faint ones' wider factors); and for a cutout set, within each
    signal bin, into the groups of :data:`~galsurvey.io.cutouts.SHARE_GROUPS` of the share of masked pixels
    near the galaxy (:func:`~galsurvey.nets.conditions.centred_mask_share` at the predicted radius: a masked
    neighbour's light beyond its segment widens the errors of a bright galaxy, hardly those of a faint one,
    and a clean stamp's are narrower). A stamp's factor is the product of its cell's, its signal bin's and
    its masking group's in that bin, fitted in turn (:data:`CALIBRATION_ROUNDS`); a stamp whose masking is
    not known takes its signal bin's factor over all the masking groups (``mask_unknown_scales``). A cell with
    fewer than
    :data:`MIN_CALIBRATION_STAMPS` stamps of a head takes that head's overall factors (``overall``), a
    signal bin or a masking group 1."""
    rms_edges = np.quantile(data.background_rms, np.linspace(0, 1, CALIBRATION_NOISE_BINS + 1))
    fwhm_edges = np.quantile(data.psf_fwhm_arcsec, np.linspace(0, 1, CALIBRATION_FWHM_BINS + 1))
    i_rms, i_fwhm = condition_cells(data.background_rms, data.psf_fwhm_arcsec, rms_edges, fwhm_edges)
    n_fwhm = len(fwhm_edges) - 1
    signal = signal_magnitude(task.predicted_magnitude(outputs.numpy()), data.background_rms)
    signal_edges = np.quantile(signal, np.linspace(0, 1, CALIBRATION_SIGNAL_BINS + 1))
    i_signal = bin_index(signal, signal_edges)
    ones = dict.fromkeys(overall, 1.0)
    # Each axis: the stamps' bin, the number of bins and the factors of a bin with too few stamps.
    axes = {"cell": (i_rms * n_fwhm + i_fwhm, (len(rms_edges) - 1) * n_fwhm, overall),
            "signal": (i_signal, CALIBRATION_SIGNAL_BINS, ones)}
    share = data.mask_share(outputs, task)
    if share is not None:  # per signal bin: a masked neighbour matters where the noise does not hide it
        n_groups = len(SHARE_GROUPS)
        axes["mask"] = (i_signal * n_groups + mask_share_group(share), CALIBRATION_SIGNAL_BINS * n_groups, ones)
    factors = {axis: {p: np.ones(n) for p in overall} for axis, (_, n, _) in axes.items()}
    for _ in range(CALIBRATION_ROUNDS):
        for axis, (index, n, fallback) in axes.items():
            others = {p: np.prod([factors[a][p][axes[a][0]] for a in axes if a != axis], axis=0) for p in overall}
            factors[axis] = _factors_per_bin(outputs, data, task, others, index, n, fallback)
    cells = {"background_rms_edges": rms_edges.tolist(), "psf_fwhm_arcsec_edges": fwhm_edges.tolist(),
             "scales": {p: f.reshape(-1, n_fwhm).tolist() for p, f in factors["cell"].items()},
             "signal_edges": signal_edges.tolist(),
             "signal_scales": {p: f.tolist() for p, f in factors["signal"].items()}}
    if "mask" in factors:
        cells["mask_share_groups"] = list(SHARE_GROUPS)
        cells["mask_scales"] = {p: f.reshape(CALIBRATION_SIGNAL_BINS, -1).tolist() for p, f in factors["mask"].items()}
        # Stamps whose masking is not known (no masks given) take the masking groups' mix of each signal bin.
        without_mask = {p: factors["cell"][p][axes["cell"][0]] * factors["signal"][p][i_signal] for p in overall}
        unknown = _factors_per_bin(outputs, data, task, without_mask, i_signal, CALIBRATION_SIGNAL_BINS, ones)
        cells["mask_unknown_scales"] = {p: f.tolist() for p, f in unknown.items()}
    return cells


def calibrate_temperature(outputs: torch.Tensor, data: TrainingSet, task: Task) -> float:
    """The temperature that minimizes the class-balanced cross-entropy of the validation set."""
    labelled = data.labels.numpy() >= 0
    logits = outputs[:, task.class_offset:].numpy()[labelled]
    labels = data.labels.numpy()[labelled]
    weights = _class_weights(data.labels, len(task.classes)).numpy()[labels]
    grid = np.exp(np.linspace(np.log(0.25), np.log(4.0), 121))
    nll = [-(weights * np.log(class_probabilities(logits, t)[np.arange(len(labels)), labels] + 1e-12)).sum()
           for t in grid]
    return float(grid[int(np.argmin(nll))])


def calibrate_class_prior(outputs: torch.Tensor, data: TrainingSet, task: Task, temperature: float
                          ) -> dict | None:
    """The class log-priors (the card's ``class_log_prior``) under which the (validation) single Sérsics and
    two-component bulge + disks of the targets' magnitudes are each called their class as often as can be.

    The class head trains with every class weighted equally, and the galaxies that neither model describes
    better than the other (a faint bulge, two components of one size, too little signal) then fall to either
    side as the training set's mix has it. The sersic log-prior (star's and bulge_disk's stay 0) is the one
    that maximizes the smaller of two recalls, over the cutouts of ``MAG_BINS``' range (18-23 mag): single
    Sérsics called sersic, and bulge + disks with ``COMPONENT_MIN_FRACTION <= B/T <= 1 -
    COMPONENT_MIN_FRACTION`` called bulge_disk (the galaxies that ``benchmarks/conditions_sweep.py`` scores).

    Returns
    -------
    dict or None
        ``{class: log-prior}``; None for a set without true magnitudes (stamp stores) or a task without the
        sersic and bulge_disk classes.
    """
    if data.mag is None or not {"sersic", "bulge_disk"} <= set(task.classes):
        return None
    s, b = task.classes.index("sersic"), task.classes.index("bulge_disk")
    sersic, two_components = scored_galaxies(data, task)
    if not (sersic.any() and two_components.any()):
        return None
    z = outputs[:, task.class_offset:].numpy().astype(np.float64) / temperature
    offset = balanced_sersic_offset(z, sersic, two_components, s, b)
    return {c: (offset if k == s else 0.0) for k, c in enumerate(task.classes)}


def scored_galaxies(data: TrainingSet, task: Task) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool masks of the galaxies of a cutout set (with true magnitudes) whose classes
    :func:`calibrate_class_prior` balances: single Sérsics of ``MAG_BINS``' range, and bulge + disks of that
    range with ``COMPONENT_MIN_FRACTION <= B/T <= 1 - COMPONENT_MIN_FRACTION``."""
    scored = (data.mag >= MAG_BINS[0]) & (data.mag <= MAG_BINS[-1])
    sersic = scored & (data.labels.numpy() == task.classes.index("sersic"))
    return sersic, scored & (data.bt >= COMPONENT_MIN_FRACTION) & (data.bt <= 1.0 - COMPONENT_MIN_FRACTION)


def balanced_sersic_offset(z: np.ndarray, sersic: np.ndarray, two_components: np.ndarray, s: int, b: int) -> float:
    """The sersic log-prior of :func:`calibrate_class_prior`'s grid that maximizes the smaller of the two recalls
    (rows ``sersic`` called class ``s``, rows ``two_components`` called class ``b``) of the tempered logits ``z``;
    of equal ones, the smallest shift."""
    worst = []
    for offset in _CLASS_PRIOR_GRID:
        chosen = (z + offset * (np.arange(z.shape[1]) == s)).argmax(axis=1)
        worst.append(min(np.mean(chosen[sersic] == s), np.mean(chosen[two_components] == b)))
    worst = np.array(worst)
    best = np.flatnonzero(worst == worst.max())
    return float(_CLASS_PRIOR_GRID[best[np.argmin(np.abs(_CLASS_PRIOR_GRID[best]))]])


def validation_metrics(outputs: torch.Tensor, data: TrainingSet, task: Task, sigma_scale: dict | None = None,
                       temperature: float = 1.0, log_prior: dict | None = None) -> dict:
    """Loss; per parameter the bias, dispersion (68th percentile of |err - median|) and ±1σ coverage;
    for a class head the class-balanced accuracy and each class's recall."""
    weights = _class_weights(data.labels, len(task.classes)) if task.classes else None
    metrics = {"loss": float(task_loss(outputs, data.targets, data.has_targets, data.labels, task, weights))}
    for p, err, sigma in _errors_and_sigmas(outputs, data, task, sigma_scale):
        metrics[f"{p}_bias"] = float(np.median(err))
        metrics[f"{p}_dispersion"] = float(dispersion(err))
        metrics[f"{p}_coverage_1sigma"] = float(np.mean(np.abs(err) <= sigma))
    if task.classes:
        chosen = class_probabilities(outputs[:, task.class_offset:].numpy(), temperature, log_prior,
                                     classes=task.classes).argmax(axis=1)
        labels = data.labels.numpy()
        recalls = [float(np.mean(chosen[labels == k] == k)) for k in range(len(task.classes))]
        metrics["balanced_accuracy"] = float(np.mean(recalls))
        metrics.update({f"recall_{name}": r for name, r in zip(task.classes, recalls, strict=True)})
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

    Parameters
    ----------
    config : TrainingConfig
        Task, stores, architecture, optimizer, epochs and seed.
    out_dir : path-like
        Directory for ``checkpoint.pt``, ``model.pt`` and ``model_card.json`` (created if missing).
    base_dir : path-like
        Directory that the config's store paths are relative to.
    resume : bool
        Continue from ``out_dir/checkpoint.pt`` if there is one (made with the same config).
    progress : bool
        Show a progress bar per epoch and print each epoch's validation metrics.
    epochs_this_run : int, optional
        Stop after this many epochs of this call (None: train to ``config.epochs``).

    Returns
    -------
    TrainResult or None
        None when stopped by ``epochs_this_run`` before the last epoch.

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
        raise OutputExistsError(f"{out_dir} already holds a model or checkpoint; pass resume or choose another out_dir",
                                arguments=("resume", "out_dir"))
    set_threads(config.threads)
    bf16 = use_bf16(config.bf16)
    torch.manual_seed(config.seed)
    task = TASKS[config.task]
    psf_radii = config.psf_radii or (_card_psf_radii(base_dir / config.init_from) if config.init_from else PSF_RADII)
    train_set = load_training_set(base_dir / config.train_store, config.n_train, task,
                                  [base_dir / s for s in config.class_train_stores], config.n_class_train,
                                  config.class_bt_range, psf_radii)
    val_set = load_training_set(base_dir / config.val_store, config.n_val, task,
                                [base_dir / s for s in config.class_val_stores], config.n_class_val,
                                config.class_bt_range, psf_radii)
    _check_compatible(train_set.attrs, val_set.attrs)
    class_weights = _class_weights(train_set.labels, len(task.classes)) if task.classes else None

    net = _network(config, task).to(memory_format=torch.channels_last)
    if config.init_from and not (resume and checkpoint_path.exists()):
        _load_initial_weights(net, base_dir / config.init_from, config, task)
    if config.freeze_batchnorm and not (resume and checkpoint_path.exists()):
        recompute_batchnorm(net, train_set, bf16)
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
        if config.freeze_batchnorm:
            for module in _batchnorms(net):
                module.eval()
        running = 0.0
        # The per-step bar only on a terminal; a batch log gets the line per epoch below.
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{config.epochs}", leave=False,
                   disable=not (progress and sys.stderr.isatty()))
        for step in bar:
            idx = order[step * config.batch_size:(step + 1) * config.batch_size]
            images, targets = train_set.images[idx], train_set.targets[idx]
            if config.augment:
                images, targets = _augment(images, targets, train_set.pa[idx], task, generator)
            conditions = None if train_set.condition_vectors is None else train_set.condition_vectors[idx]
            with autocast(bf16):
                output = forward(net, images, conditions)
            loss = task_loss(output, targets, train_set.has_targets[idx], train_set.labels[idx], task,
                             class_weights, config.class_loss_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            sched.step()
            running += loss.detach().item()
            bar.set_postfix(loss=f"{running / (step + 1):.3f}")
        metrics = validation_metrics(evaluate_outputs(net, val_set.images, bf16,
                                                      conditions=val_set.condition_vectors), val_set, task)
        elapsed += time.perf_counter() - t0
        history.append({"epoch": epoch + 1, "train_loss": running / steps_per_epoch, **metrics,
                        "seconds": round(elapsed, 1)})
        if progress:
            names = [_metric_name(task, part, p) for part, _, _ in task.regression_parts for p in part.parameters]
            shown = "  ".join(f"{p} disp {metrics[f'{p}_dispersion']:.3f}" for p in names[:5])
            if task.classes:
                shown += f"  class acc {metrics['balanced_accuracy']:.3f}"
            print(f"epoch {epoch + 1}: train loss {running / steps_per_epoch:.3f}  val loss {metrics['loss']:.3f}  "
                  f"{shown}  ({elapsed:.0f} s)", flush=True)
        _save_atomic({"model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                      "epoch": epoch + 1, "history": history, "seconds": elapsed,
                      "config": dataclasses.asdict(config), "torch_rng": torch.get_rng_state()}, checkpoint_path)
    if last_epoch < config.epochs:
        return None

    init_sha256 = sha256_file(base_dir / config.init_from / WEIGHTS) if config.init_from else None
    return _export(net, config, task, history, train_set, val_set, out_dir, elapsed, bf16, init_sha256, psf_radii)


def _card_psf_radii(model_dir: Path) -> str:
    """How the network of ``model_dir`` (``training.init_from``) was told the PSF's radii
    (:func:`~galsurvey.nets.conditions.card_psf_radii`; a directory without a card is refused by
    :func:`_load_initial_weights`)."""
    card_path = model_dir / CARD
    return card_psf_radii(json.loads(card_path.read_text())) if card_path.is_file() else PSF_RADII


def _load_initial_weights(net, model_dir: Path, config: TrainingConfig, task: Task) -> None:
    """Start ``net`` from the weights of ``model_dir`` (``training.init_from``), which must be a model of the
    same task and architecture."""
    card_path, weights = model_dir / CARD, model_dir / WEIGHTS
    if not (card_path.is_file() and weights.is_file()):
        raise InputError(f"training.init_from: {model_dir} holds no {WEIGHTS} and {CARD}; give a model directory "
                         f"made by galsurvey train")
    card = json.loads(card_path.read_text())
    if card.get("task") != task.name or card.get("architecture_kwargs") != _architecture_kwargs(config, task):
        raise InputError(f"training.init_from: {model_dir} is a {card.get('task')} model of another architecture; "
                         f"start from a {task.name} {config.architecture} of the same width and stem_stride")
    state = torch.load(weights, weights_only=True)
    net.load_state_dict(float32_state(state))


def _check_compatible(a: dict, b: dict) -> None:
    for key in ("pixel_scale_arcsec", "zero_point_ab"):
        if a["instrument"][key] != b["instrument"][key]:
            raise InputError(f"training and validation stores differ in {key}")


def _export(net, config, task: Task, history, train_set, val_set, out_dir: Path, elapsed: float,
            bf16: bool, init_sha256: str | None = None, psf_radii: str = PSF_RADII) -> TrainResult:
    weights = out_dir / WEIGHTS
    state = {k: v.to(torch.bfloat16) if v.is_floating_point() else v for k, v in net.state_dict().items()}
    _save_atomic(state, weights)
    # The card's validation metrics are those of the shipped (bf16-rounded) weights, with
    # the predicted sigmas scaled so that ±1σ holds 68.27% of the validation truths.
    net.load_state_dict(float32_state(state))
    outputs = evaluate_outputs(net, val_set.images, bf16, conditions=val_set.condition_vectors)
    sigma_scale = calibrate_sigmas(outputs, val_set, task)
    temperature = calibrate_temperature(outputs, val_set, task) if task.classes else None
    log_prior = calibrate_class_prior(outputs, val_set, task, temperature) if task.classes else None
    cells, per_stamp_scale = None, sigma_scale
    if task.parts:  # calibrated per condition: each stamp's factors are its cell's, signal bin's and masking's
        cells = calibrate_sigmas_per_condition(outputs, val_set, task, sigma_scale)
        per_stamp_scale = cell_sigma_scale(cells, val_set.background_rms, val_set.psf_fwhm_arcsec,
                                           task.predicted_magnitude(outputs.numpy()),
                                           val_set.mask_share(outputs, task))
    shipped_metrics = validation_metrics(outputs, val_set, task, per_stamp_scale, temperature or 1.0, log_prior)
    inst = train_set.attrs["instrument"]
    galaxies = None  # the galaxies' magnitudes and sizes: known per stamp for cutout sets
    if task.parts:  # per stamp; the extreme 0.5% (edge cutouts, blends) do not widen the domain
        domain_rms = np.quantile(train_set.background_rms, [0.005, 0.995])
        domain_fwhm = [train_set.psf_fwhm_arcsec.min(), train_set.psf_fwhm_arcsec.max()]
        galaxy = np.isfinite(train_set.re)
        galaxies = galaxy_ranges(train_set.mag[galaxy], train_set.re[galaxy], train_set.background_rms[galaxy],
                                 inst["zero_point_ab"])
    else:
        domain_rms = [c["background_rms"] for c in train_set.conditions]
        domain_fwhm = [c["psf_fwhm_arcsec"] for c in train_set.conditions]
    card = {
        "name": f"{task.name}-{config.architecture}",
        "galsurvey_version": __version__,
        "task": task.name,
        "description": _DESCRIPTION[task.name],
        "parameters": {part.name: list(part.parameters) for part, _, _ in task.parts} if task.parts
        else list(task.parameters),
        "classes": list(task.classes),
        "architecture": config.architecture,
        "architecture_kwargs": _architecture_kwargs(config, task),
        "weights": WEIGHTS,
        "weights_dtype": "bfloat16",
        "sha256": sha256_file(weights),
        "stamp_size": train_set.images.shape[-1],
        **({"psf_radii": psf_radii} if is_conditioned(net) else {}),
        "pixel_scale_arcsec": inst["pixel_scale_arcsec"],
        "zero_point_ab": inst["zero_point_ab"],
        "instrument": inst,
        "noise": train_set.attrs["noise"],
        "training_config": dataclasses.asdict(config),
        **({"init_from_sha256": init_sha256} if init_sha256 else {}),
        "data": {"train": {"seed": train_set.attrs["seed"], "n": int(train_set.has_targets.sum())},
                 "val": {"seed": val_set.attrs["seed"], "n": int(val_set.has_targets.sum())},
                 "class_train": train_set.class_stores, "class_val": val_set.class_stores},
        "domain": TrainingDomain.from_training_set(background_rms=domain_rms, psf_fwhm_arcsec=domain_fwhm,
                                                   pixel_scale_arcsec=inst["pixel_scale_arcsec"],
                                                   galaxies=galaxies).to_dict(),
        "training_seconds": round(elapsed, 1),
        "sigma_scale": sigma_scale,
        "sigma_scale_cells": cells,
        "class_temperature": temperature,
        "class_log_prior": log_prior,
        "validation": shipped_metrics,
        "history": history,
        "torch_version": torch.__version__,
    }
    card_path = out_dir / CARD
    tmp = card_path.with_name(f".{CARD}.partial")
    tmp.write_text(json.dumps(card, indent=2) + "\n")
    os.replace(tmp, card_path)
    return TrainResult(out_dir, weights, card_path, shipped_metrics["loss"], elapsed)
