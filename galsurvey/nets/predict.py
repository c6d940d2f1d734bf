"""Batched CNN inference with shipped or trained models, checked against their model cards.

``Predictor.load()`` loads the shipped single-Sérsic model (package data), ``Predictor.load("bulge_disk")``
the bulge + disk model with its class head (both trained at the CANDELS-Wide condition only), and
``Predictor.load("survey")`` the one-pass survey model: single Sérsic, bulge + disk and the class from
one network told each stamp's noise and PSF. ``predict`` takes stamps in e-/s (and, for a conditioned
model, their :class:`Conditions`) and returns parameters with 1-sigma errors in our conventions (and
class probabilities). :class:`ModelSet` is what ``measure`` and ``run`` use.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from .architectures import build_network, is_conditioned
from .conditions import cell_sigma_scale, psf_table, stamp_vectors
from .device import autocast, bf16_available, float32_state
from .domain import TrainingDomain
from .targets import TASKS, Task, class_probabilities, preprocess

__all__ = ["SHIPPED_BULGE_DISK_MODEL", "SHIPPED_MODEL", "SHIPPED_MODELS", "Conditions", "ModelSet", "Predictor",
           "shipped_model_dir"]

#: Name of the default shipped model (a directory under galsurvey/nets/weights/): the one-pass ``survey`` model,
#: told each stamp's noise and PSF and trained on pipeline cutouts across depths and PSFs (docs/results.md). The
#: older two-model set (galsurvey 0.1, one depth and PSF) is ``"sersic"`` with :data:`SHIPPED_BULGE_DISK_MODEL`.
SHIPPED_MODEL = "survey"
#: The shipped models, by the name ``Predictor.load`` and ``--model`` accept.
SHIPPED_MODELS = ("sersic", "bulge_disk", "survey")
#: Name of the shipped bulge + disk model with the star / sersic / bulge_disk class head.
SHIPPED_BULGE_DISK_MODEL = "bulge_disk"


def shipped_model_dir(name: str = SHIPPED_MODEL) -> Path:
    """Directory of a model shipped with the package.

    Parameters
    ----------
    name : str
        One of :data:`SHIPPED_MODELS`: ``"survey"`` (:data:`SHIPPED_MODEL`), ``"sersic"`` or ``"bulge_disk"``
        (:data:`SHIPPED_BULGE_DISK_MODEL`).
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
            A directory made by ``galsurvey train``, or the name of a shipped model (:data:`SHIPPED_MODELS`;
            default: :data:`SHIPPED_MODEL`).
        bf16 : bool, optional
            Run under bf16 autocast (default: where the CPU has bf16 matrix units).

        Raises
        ------
        InputError
            If the directory holds no model, or its weights do not match the card's sha256.
        """
        from ..io.outputs import sha256_file

        if model_dir is None or (str(model_dir) in SHIPPED_MODELS and not Path(model_dir).exists()):
            model_dir = shipped_model_dir(SHIPPED_MODEL if model_dir is None else str(model_dir))
        model_dir = Path(model_dir)
        card_path = model_dir / "model_card.json"
        if not card_path.exists():
            raise InputError(f"{model_dir} holds no model_card.json; give a directory made by 'galsurvey train'")
        card = json.loads(card_path.read_text())
        weights = model_dir / card["weights"]
        if sha256_file(weights) != card["sha256"]:
            raise InputError(f"{weights} does not match the sha256 of its model card; the file is damaged")
        net = build_network(card["architecture"], **card.get("architecture_kwargs", {}))
        state = torch.load(weights, weights_only=True)
        net.load_state_dict(float32_state(state))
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
    def predict(self, images, *, pixel_scale_arcsec: float | None = None, batch_size: int = 512,
                conditions: Conditions | None = None) -> dict:
        """Parameters of (N, S, S) stamps in e-/s with their ``*_err``: ``mag, re, n, q, pa`` for the
        single-Sérsic task, ``mag, bt, bulge_*, disk_*, total_re`` and ``p_<class>`` for the bulge + disk one,
        all of them for the one-pass ``survey`` model (which needs the stamps' ``conditions``).

        Stamps with NaN pixels are predicted with those pixels set to 0 and reported in
        ``nan_fraction`` (fraction of non-finite pixels per stamp).
        """
        images = np.asarray(images, dtype=np.float32)
        self.check_stamps(images.shape, pixel_scale_arcsec)
        result = self.predict_preprocessed(preprocess(images), batch_size=batch_size, conditions=conditions)
        result["nan_fraction"] = (~np.isfinite(images)).mean(axis=(1, 2))
        return result

    @property
    def conditioned(self) -> bool:
        """True for a network told each stamp's noise and PSF (it needs them to predict)."""
        return is_conditioned(self.net)

    @torch.inference_mode()
    def predict_preprocessed(self, x: torch.Tensor, *, batch_size: int = 512, conditions: Conditions | None = None
                             ) -> dict:
        """:meth:`predict` of stamps already through :func:`~galsurvey.nets.targets.preprocess`.

        Parameters
        ----------
        x : (N, 1, S, S) float32 tensor
            Stretched stamps (asinh of e-/s), NaN already set to 0; not checked against the card.
        batch_size : int
            Stamps per forward pass.
        conditions : Conditions, optional
            The stamps' noise and PSF; required by a conditioned network.

        Returns
        -------
        dict of (N,) arrays
            The keys of :meth:`predict` without ``nan_fraction``; a one-pass (``survey``) model gives the
            single-Sérsic keys, the bulge + disk keys (``bd_`` before those that clash) and ``p_<class>``.
        """
        task = self.task
        if self.conditioned and conditions is None:
            raise InputError("this model is told each stamp's noise and PSF; give them (background_rms, psf)")
        vectors = None if conditions is None else torch.from_numpy(conditions.vectors(self.pixel_scale_arcsec))
        outs = []
        for i in range(0, len(x), batch_size):
            with autocast(self.bf16):
                batch = x[i:i + batch_size].contiguous(memory_format=torch.channels_last)
                outs.append((self.net(batch, vectors[i:i + batch_size]) if self.conditioned
                             else self.net(batch)).float())
        out = torch.cat(outs).numpy() if outs else np.zeros((0, task.n_outputs), np.float32)
        scales = self._sigma_scales(conditions, out)
        result = {}
        for part, _, o0 in task.regression_parts:
            t = part.n_targets
            decoded = part.decode(out[:, o0:o0 + t], np.clip(out[:, o0 + t:o0 + 2 * t], -12.0, 6.0),
                                  sigma_scale=scales[part.name])
            for key, value in decoded.items():
                result[f"bd_{key}" if key in result else key] = value
        if task.classes:
            probs = class_probabilities(out[:, task.class_offset:], self.card.get("class_temperature") or 1.0)
            result.update({f"p_{name}": probs[:, k] for k, name in enumerate(task.classes)})
        return result

    def _sigma_scales(self, conditions: Conditions | None, out: np.ndarray) -> dict:
        """The error factors of each head: the card's, per stamp from its calibration cell (and signal bin,
        from the predicted magnitude in ``out``) where it has cells."""
        task, card = self.task, self.card
        if not task.parts:
            return {task.name: card.get("sigma_scale")}
        flat = dict(card.get("sigma_scale") or {})
        if card.get("sigma_scale_cells") and conditions is not None:
            flat.update(cell_sigma_scale(card["sigma_scale_cells"], conditions.background_rms,
                                         conditions.psf_fwhm_arcsec(self.pixel_scale_arcsec),
                                         task.predicted_magnitude(out)))
        return {part.name: {k.split(".", 1)[1]: v for k, v in flat.items() if k.startswith(f"{part.name}.")}
                for part, _, _ in task.parts}


@dataclass(frozen=True)
class Conditions:
    """The noise and PSF of N stamps, as a conditioned network and its per-condition calibration need them.

    Each PSF's FWHM and features (:func:`~galsurvey.nets.conditions.psf_table`) are computed once and
    shared by the slices (``conditions[rows]``) that batches take.

    Attributes
    ----------
    background_rms : (N,) float array, e-/s
        Each stamp's background rms per pixel.
    psf : (P, P) or (F, P, P) float array
        The PSF of all stamps, or one per field.
    psf_index : (N,) int array or None
        Each stamp's PSF along ``psf``'s first axis (with a (F, P, P) ``psf``).
    """

    background_rms: np.ndarray
    psf: np.ndarray
    psf_index: np.ndarray | None = None
    _tables: dict = field(default_factory=dict, compare=False, repr=False)  # pixel scale -> psf_table

    def _table(self, pixel_scale_arcsec: float) -> tuple[np.ndarray, np.ndarray]:
        if pixel_scale_arcsec not in self._tables:
            self._tables[pixel_scale_arcsec] = psf_table(self.psf, pixel_scale_arcsec)
        return self._tables[pixel_scale_arcsec]

    def vectors(self, pixel_scale_arcsec: float) -> np.ndarray:
        """(N, N_CONDITIONS) float32: :func:`~galsurvey.nets.conditions.condition_vectors`."""
        return stamp_vectors(self.background_rms, self._table(pixel_scale_arcsec)[1], self.psf_index)

    def psf_fwhm_arcsec(self, pixel_scale_arcsec: float) -> np.ndarray:
        """(N,) FWHM of each stamp's PSF, arcsec."""
        fwhm = self._table(pixel_scale_arcsec)[0]
        return fwhm[np.zeros(len(self.background_rms), np.int64) if self.psf_index is None
                    else np.asarray(self.psf_index, dtype=np.int64)]

    def __getitem__(self, rows) -> Conditions:
        return Conditions(np.asarray(self.background_rms)[rows], self.psf,
                          None if self.psf_index is None else np.asarray(self.psf_index)[rows], self._tables)


@dataclass
class ModelSet:
    """The networks ``measure`` and ``run`` use, run on the same stamps: the one-pass ``survey`` model (single
    Sérsic, bulge + disk and the class from one forward pass, told each stamp's noise and PSF), or the
    single-Sérsic model and the bulge + disk model with its class head.

    Attributes
    ----------
    sersic : Predictor
        The single-Sérsic model, or the one-pass model.
    bulge_disk : Predictor or None
        The bulge + disk model; None with a one-pass model.
    """

    sersic: Predictor
    bulge_disk: Predictor | None = None

    @classmethod
    def load(cls, sersic_dir=None, bulge_disk_dir=None, *, bf16: bool | None = None) -> ModelSet:
        """Load model directories (default: the shipped model set); see :meth:`Predictor.load`.

        Parameters
        ----------
        sersic_dir : path-like, optional
            A one-pass (``survey``) model, or a single-Sérsic model: a directory or a shipped model's name
            (default: :data:`SHIPPED_MODEL`; with ``bulge_disk_dir`` alone, the shipped single-Sérsic
            ``"sersic"``).
        bulge_disk_dir : path-like, optional
            With a single-Sérsic model: a bulge + disk model with its class head (default: the shipped
            :data:`SHIPPED_BULGE_DISK_MODEL`).
            Not with a one-pass model.
        bf16 : bool, optional
            Run under bf16 autocast (default: where the CPU has bf16 matrix units).

        Raises
        ------
        InputError
            If a directory holds no model, the wrong task, or damaged weights.
        """
        if sersic_dir is None and bulge_disk_dir is not None:
            sersic_dir = "sersic"  # a bulge + disk model goes with a single-Sérsic one
        first = Predictor.load(sersic_dir, bf16=bf16)
        if first.task.name == "survey":
            if bulge_disk_dir is not None:
                raise InputError("the model given with sersic_dir is a one-pass survey model that also measures "
                                 "bulge + disk and the class; drop bulge_disk_dir, or give a single-Sérsic model "
                                 "with sersic_dir", arguments=("bulge_disk_dir",))
            return cls(first)
        bulge_disk = Predictor.load(bulge_disk_dir if bulge_disk_dir is not None
                                    else shipped_model_dir(SHIPPED_BULGE_DISK_MODEL), bf16=bf16)
        for predictor, name, argument in ((first, "sersic", "sersic_dir"),
                                          (bulge_disk, "bulge_disk", "bulge_disk_dir")):
            if predictor.task.name != name:
                raise InputError(f"the model given with {argument} is a {predictor.task.name} model; "
                                 f"give a {name} model", arguments=(argument,))
        if not np.isclose(first.pixel_scale_arcsec, bulge_disk.pixel_scale_arcsec) or \
                first.stamp_size != bulge_disk.stamp_size:
            raise InputError("the single-Sérsic and bulge + disk models were trained for different stamps; "
                             "give models trained on the same instrument")
        return cls(first, bulge_disk)

    @property
    def predictors(self) -> tuple[Predictor, ...]:
        """The networks of the set (one for a one-pass model set)."""
        return (self.sersic,) if self.bulge_disk is None else (self.sersic, self.bulge_disk)

    def provenance(self) -> dict:
        """Names and sha256 of the networks, as catalogs and measure tables record them (``bd_model`` is the
        one-pass model itself when there is one)."""
        bd = self.predictors[-1].card
        return {"model": self.sersic.card["name"], "model_sha256": self.sersic.card["sha256"],
                "bd_model": bd["name"], "bd_model_sha256": bd["sha256"]}

    @property
    def cards(self) -> dict:
        """The model cards, by task name."""
        return {p.task.name: p.card for p in self.predictors}

    @functools.cached_property
    def domain(self) -> TrainingDomain:
        """Where the models were trained: the intersection of their cards' domains."""
        domains = [TrainingDomain.from_card(p.card) for p in self.predictors]
        return functools.reduce(TrainingDomain.intersection, domains)

    def check_domain(self, psf, pixel_scale_arcsec: float, background_rms=(), *, force: bool = False) -> None:
        """Refuse an input wholly outside the models' training domain (its PSF, or the typical noise of its
        stamps, far from what they were trained on), unless ``force``.

        Parameters
        ----------
        psf : (P, P) or (F, P, P) float array
            The PSF in force, or one per field (then their median FWHM is judged).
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
        fwhm = float(np.median(psf_table(psf, pixel_scale_arcsec)[0]))
        reason = self.domain.refusal(background_rms, fwhm)
        if reason is not None and not force:
            survey = "" if self.sersic.task.name == "survey" else "use the survey model (model 'survey'), "
            raise InputError(f"{reason}; {survey}train models for these data (galsurvey train) or pass "
                             f"force_domain to measure anyway, every object flagged", arguments=("force_domain",))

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
    def predict(self, images, *, pixel_scale_arcsec: float | None = None, batch_size: int = 512,
                conditions: Conditions | None = None) -> dict:
        """The set's results: the single-Sérsic keys as in :meth:`Predictor.predict`, the bulge + disk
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
        conditions : Conditions, optional
            The stamps' noise and PSF (required by a one-pass model; the two-model set ignores them).

        Returns
        -------
        dict of (N,) arrays

        Raises
        ------
        InputError
            If the stamp size or pixel scale differ from the models', or a one-pass model is not given the
            conditions.
        """
        images = np.asarray(images, dtype=np.float32)
        self.check_stamps(images.shape, pixel_scale_arcsec)
        x = preprocess(images)
        result = self.sersic.predict_preprocessed(x, batch_size=batch_size, conditions=conditions)
        if self.bulge_disk is not None:
            bd = self.bulge_disk.predict_preprocessed(x, batch_size=batch_size)
            for key, value in bd.items():
                result[f"bd_{key}" if key in result else key] = value
        classes = self.predictors[-1].task.classes
        probs = np.stack([result[f"p_{c}"] for c in classes], axis=1)
        result["class"] = np.array(classes, dtype=object)[probs.argmax(axis=1)] if len(x) else np.zeros(0, object)
        result["nan_fraction"] = (~np.isfinite(images)).mean(axis=(1, 2))
        return result
