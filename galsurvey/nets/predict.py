"""Batched CNN inference with a shipped or trained model, checked against its model card.

``Predictor.load()`` loads the shipped single-Sérsic model (package data); ``predict``
takes stamps in e-/s and returns parameters with 1-sigma errors in our conventions.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from .architectures import build_network
from .device import autocast, bf16_available
from .targets import N_TARGETS, decode, preprocess

__all__ = ["SHIPPED_MODEL", "Predictor", "shipped_model_dir"]

#: Name of the shipped single-Sérsic model (a directory under galsurvey/nets/weights/).
SHIPPED_MODEL = "sersic"


def shipped_model_dir(name: str = SHIPPED_MODEL) -> Path:
    """Directory of a model shipped with the package."""
    return Path(str(resources.files("galsurvey.nets") / "weights" / name))


@dataclass
class Predictor:
    """A loaded network and its model card.

    Attributes
    ----------
    net : torch.nn.Module
    card : dict
        The model card (``model_card.json``): instrument, pixel scale, stamp size, metrics.
    bf16 : bool
        Run under bf16 autocast (default where the CPU has bf16 matrix units).
    """

    net: torch.nn.Module
    card: dict
    bf16: bool

    @classmethod
    def load(cls, model_dir: str | os.PathLike | None = None, *, bf16: bool | None = None) -> Predictor:
        """Load a model directory (``model.pt`` + ``model_card.json``); default: the shipped model.

        Raises
        ------
        InputError
            If the directory holds no model, or its weights do not match the card's sha256.
        """
        from ..io.outputs import sha256_file

        model_dir = Path(model_dir) if model_dir is not None else shipped_model_dir()
        card_path = model_dir / "model_card.json"
        if not card_path.exists():
            raise InputError(f"{model_dir} holds no model_card.json; give a directory made by 'galsurvey train'")
        card = json.loads(card_path.read_text())
        weights = model_dir / card["weights"]
        if sha256_file(weights) != card["sha256"]:
            raise InputError(f"{weights} does not match the sha256 of its model card; the file is damaged")
        net = build_network(card["architecture"], **card.get("architecture_kwargs", {}))
        state = torch.load(weights, weights_only=True)
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
        net.eval()
        net = net.to(memory_format=torch.channels_last)
        return cls(net, card, bf16_available() if bf16 is None else bf16)

    @property
    def pixel_scale_arcsec(self) -> float:
        return float(self.card["pixel_scale_arcsec"])

    @property
    def stamp_size(self) -> int:
        return int(self.card["stamp_size"])

    def check_stamps(self, shape: tuple[int, ...], pixel_scale_arcsec: float | None) -> None:
        """Refuse stamps whose size or pixel scale differ from the model card's.

        Raises
        ------
        InputError
        """
        s = self.stamp_size
        if len(shape) != 3 or shape[1:] != (s, s):
            raise InputError(f"stamps of shape {tuple(shape[1:]) if len(shape) == 3 else tuple(shape)} do not match "
                             f"the model's {s}x{s}; cut {s}x{s} stamps centred on the sources")
        if pixel_scale_arcsec is not None and not np.isclose(pixel_scale_arcsec, self.pixel_scale_arcsec,
                                                             rtol=1e-3):
            raise InputError(f"pixel scale {pixel_scale_arcsec:.4g}″ does not match the model's "
                             f"{self.pixel_scale_arcsec}″; resample the images or train a model for this scale")

    @torch.inference_mode()
    def predict(self, images, *, pixel_scale_arcsec: float | None = None, batch_size: int = 512) -> dict:
        """Parameters of (N, S, S) stamps in e-/s: ``mag, re, n, q, pa`` and their ``*_err``.

        Stamps with NaN pixels are predicted with those pixels set to 0 and reported in
        ``nan_fraction`` (fraction of non-finite pixels per stamp).
        """
        images = np.asarray(images, dtype=np.float32)
        self.check_stamps(images.shape, pixel_scale_arcsec)
        outs = []
        for i in range(0, len(images), batch_size):
            x = preprocess(images[i:i + batch_size]).contiguous(memory_format=torch.channels_last)
            with autocast(self.bf16):
                outs.append(self.net(x).float())
        out = torch.cat(outs).numpy() if outs else np.zeros((0, 2 * N_TARGETS), np.float32)
        result = decode(out[:, :N_TARGETS], np.clip(out[:, N_TARGETS:], -12.0, 6.0),
                        sigma_scale=self.card.get("sigma_scale"))
        result["nan_fraction"] = (~np.isfinite(images)).mean(axis=(1, 2))
        return result
