"""Batched CNN inference with shipped or trained models, checked against their model cards.

``Predictor.load()`` loads the shipped single-Sérsic model (package data), ``Predictor.load(
shipped_model_dir("bulge_disk"))`` the bulge + disk model with its class head; ``predict``
takes stamps in e-/s and returns parameters with 1-sigma errors in our conventions (and
class probabilities). :class:`ModelSet` runs both on the same stamps, as ``measure`` and
``run`` do.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from ..psf_image import psf_fwhm_arcsec
from .architectures import build_network
from .device import autocast, bf16_available
from .domain import TrainingDomain
from .targets import TASKS, Task, class_probabilities, preprocess

__all__ = ["SHIPPED_BULGE_DISK_MODEL", "SHIPPED_MODEL", "ModelSet", "Predictor", "shipped_model_dir"]

#: Name of the shipped single-Sérsic model (a directory under galsurvey/nets/weights/).
SHIPPED_MODEL = "sersic"
#: Name of the shipped bulge + disk model with the star / sersic / bulge_disk class head.
SHIPPED_BULGE_DISK_MODEL = "bulge_disk"


def shipped_model_dir(name: str = SHIPPED_MODEL) -> Path:
    """Directory of a model shipped with the package.

    Parameters
    ----------
    name : str
        The model: :data:`SHIPPED_MODEL` (``"sersic"``) or :data:`SHIPPED_BULGE_DISK_MODEL` (``"bulge_disk"``).
    """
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

    @property
    def task(self) -> Task:
        """The card's task; cards of galsurvey 0.1 describe the single-Sérsic task in prose."""
        return TASKS.get(self.card.get("task"), TASKS["sersic"])

    @classmethod
    def load(cls, model_dir: str | os.PathLike | None = None, *, bf16: bool | None = None) -> Predictor:
        """Load a model directory (``model.pt`` + ``model_card.json``); default: the shipped model.

        Parameters
        ----------
        model_dir : path-like, optional
            A directory made by ``galsurvey train`` (default: the shipped single-Sérsic model).
        bf16 : bool, optional
            Run under bf16 autocast (default: where the CPU has bf16 matrix units).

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

        Parameters
        ----------
        shape : tuple of int
            Shape of the stamps array, which must be (N, S, S) with the card's ``stamp_size`` S.
        pixel_scale_arcsec : float or None
            Pixel scale of the stamps, arcsec/pixel; must match the card's to 0.1% (None: not checked).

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
        """Parameters of (N, S, S) stamps in e-/s with their ``*_err``: ``mag, re, n, q, pa`` for the
        single-Sérsic task, ``mag, bt, bulge_*, disk_*, total_re`` and ``p_<class>`` for the bulge + disk one.

        Stamps with NaN pixels are predicted with those pixels set to 0 and reported in
        ``nan_fraction`` (fraction of non-finite pixels per stamp).
        """
        images = np.asarray(images, dtype=np.float32)
        self.check_stamps(images.shape, pixel_scale_arcsec)
        result = self.predict_preprocessed(preprocess(images), batch_size=batch_size)
        result["nan_fraction"] = (~np.isfinite(images)).mean(axis=(1, 2))
        return result

    @torch.inference_mode()
    def predict_preprocessed(self, x: torch.Tensor, *, batch_size: int = 512) -> dict:
        """:meth:`predict` of stamps already through :func:`~galsurvey.nets.targets.preprocess`.

        Parameters
        ----------
        x : (N, 1, S, S) float32 tensor
            Stretched stamps (asinh of e-/s), NaN already set to 0; not checked against the card.
        batch_size : int
            Stamps per forward pass.

        Returns
        -------
        dict of (N,) arrays
            The keys of :meth:`predict` without ``nan_fraction``.
        """
        task = self.task
        outs = []
        for i in range(0, len(x), batch_size):
            with autocast(self.bf16):
                outs.append(self.net(x[i:i + batch_size].contiguous(memory_format=torch.channels_last)).float())
        out = torch.cat(outs).numpy() if outs else np.zeros((0, task.n_outputs), np.float32)
        t = task.n_targets
        result = task.decode(out[:, :t], np.clip(out[:, t:2 * t], -12.0, 6.0), sigma_scale=self.card.get("sigma_scale"))
        if task.classes:
            probs = class_probabilities(out[:, 2 * t:], self.card.get("class_temperature") or 1.0)
            result.update({f"p_{name}": probs[:, k] for k, name in enumerate(task.classes)})
        return result


@dataclass
class ModelSet:
    """The single-Sérsic model and the bulge + disk model with its class head, run on the same stamps."""

    sersic: Predictor
    bulge_disk: Predictor

    @classmethod
    def load(cls, sersic_dir=None, bulge_disk_dir=None, *, bf16: bool | None = None) -> ModelSet:
        """Load two model directories (default: the shipped models); see :meth:`Predictor.load`.

        Parameters
        ----------
        sersic_dir : path-like, optional
            A single-Sérsic model directory (default: the shipped one).
        bulge_disk_dir : path-like, optional
            A bulge + disk model directory with its class head (default: the shipped one).
        bf16 : bool, optional
            Run both under bf16 autocast (default: where the CPU has bf16 matrix units).

        Raises
        ------
        InputError
            If a directory holds no model, the wrong task, or damaged weights.
        """
        sersic = Predictor.load(sersic_dir, bf16=bf16)
        bulge_disk = Predictor.load(bulge_disk_dir if bulge_disk_dir is not None
                                    else shipped_model_dir(SHIPPED_BULGE_DISK_MODEL), bf16=bf16)
        for predictor, name, argument in ((sersic, "sersic", "sersic_dir"),
                                          (bulge_disk, "bulge_disk", "bulge_disk_dir")):
            if predictor.task.name != name:
                raise InputError(f"the model given with {argument} is a {predictor.task.name} model; "
                                 f"give a {name} model", arguments=(argument,))
        if not np.isclose(sersic.pixel_scale_arcsec, bulge_disk.pixel_scale_arcsec) or \
                sersic.stamp_size != bulge_disk.stamp_size:
            raise InputError("the single-Sérsic and bulge + disk models were trained for different stamps; "
                             "give models trained on the same instrument")
        return cls(sersic, bulge_disk)

    @property
    def cards(self) -> dict:
        """The model cards, by task name."""
        return {"sersic": self.sersic.card, "bulge_disk": self.bulge_disk.card}

    @functools.cached_property
    def domain(self) -> TrainingDomain:
        """Where both models were trained: the intersection of their cards' domains."""
        return TrainingDomain.from_card(self.sersic.card).intersection(TrainingDomain.from_card(self.bulge_disk.card))

    def check_domain(self, psf, pixel_scale_arcsec: float, background_rms=(), *, force: bool = False) -> None:
        """Refuse an input wholly outside the models' training domain (its PSF, or the typical noise of its
        stamps, far from what they were trained on), unless ``force``.

        Parameters
        ----------
        psf : (P, P) float array
            The PSF in force.
        pixel_scale_arcsec : float
        background_rms : (N,) float array, optional
            The stamps' background rms per pixel, e-/s, where known.
        force : bool
            Measure anyway (every stamp is then flagged out of the domain).

        Raises
        ------
        InputError
            Saying what lies outside, and what to do.
        """
        reason = self.domain.refusal(background_rms, psf_fwhm_arcsec(psf, pixel_scale_arcsec))
        if reason is not None and not force:
            raise InputError(f"{reason}; train models for these data (galsurvey train) or pass force_domain to "
                             f"measure anyway, every object flagged", arguments=("force_domain",))

    def check_stamps(self, shape, pixel_scale_arcsec) -> None:
        """Refuse stamps the models were not trained for (see :meth:`Predictor.check_stamps`).

        Parameters
        ----------
        shape : tuple of int
            Shape of the stamps array, (N, S, S).
        pixel_scale_arcsec : float or None
            Pixel scale of the stamps, arcsec/pixel (None: not checked).

        Raises
        ------
        InputError
            If the stamp size or pixel scale differ from the models'.
        """
        self.sersic.check_stamps(shape, pixel_scale_arcsec)

    @torch.inference_mode()
    def predict(self, images, *, pixel_scale_arcsec: float | None = None, batch_size: int = 512) -> dict:
        """Both models' results: the single-Sérsic keys as in :meth:`Predictor.predict`, the bulge + disk
        keys prefixed ``bd_`` where they clash (``bd_mag``), the class probabilities ``p_<class>`` and
        ``class`` (the most probable), and ``nan_fraction``.

        Parameters
        ----------
        images : (N, S, S) float array, e-/s
            Stamps centred on the sources; NaN pixels are predicted as 0 and counted in ``nan_fraction``.
        pixel_scale_arcsec : float, optional
            Pixel scale of the stamps, arcsec/pixel, checked against the model cards (None: not checked).
        batch_size : int
            Stamps per forward pass.

        Returns
        -------
        dict of (N,) arrays

        Raises
        ------
        InputError
            If the stamp size or pixel scale differ from the models'.
        """
        images = np.asarray(images, dtype=np.float32)
        self.check_stamps(images.shape, pixel_scale_arcsec)
        x = preprocess(images)
        result = self.sersic.predict_preprocessed(x, batch_size=batch_size)
        bd = self.bulge_disk.predict_preprocessed(x, batch_size=batch_size)
        for key, value in bd.items():
            result[f"bd_{key}" if key in result else key] = value
        classes = self.bulge_disk.task.classes
        probs = np.stack([result[f"p_{c}"] for c in classes], axis=1)
        result["class"] = np.array(classes, dtype=object)[probs.argmax(axis=1)] if len(x) else np.zeros(0, object)
        result["nan_fraction"] = (~np.isfinite(images)).mean(axis=(1, 2))
        return result
