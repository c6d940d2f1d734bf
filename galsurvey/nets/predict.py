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
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from .architectures import build_network, is_conditioned
from .cards import (
    SHIPPED_BULGE_DISK_MODEL,
    SHIPPED_MODEL,
    SHIPPED_MODELS,
    ModelCards,
    check_stamps,
    read_card,
    shipped_model_dir,
    task_name,
)
from .conditions import (
    PSF_RADII,
    card_psf_radii,
    cell_sigma_scale,
    centred_mask_share,
    psf_fwhms,
    psf_table,
    stamp_vectors,
)
from .device import autocast, bf16_available, float32_state
from .domain import TrainingDomain
from .targets import TASKS, Task, class_probabilities, preprocess

__all__ = ["SHIPPED_BULGE_DISK_MODEL", "SHIPPED_MODEL", "SHIPPED_MODELS", "Conditions", "ModelSet", "Predictor",
           "shipped_model_dir"]

#: A forward pass takes a multiple of this many stamps (the last of a batch padded with blank ones). oneDNN keeps
#: the kernels it built for every input shape it has seen, and the last passes of a worker's tiles come in every
#: size from 1 to 63: passes of all 64 sizes left a process 34 MiB larger (2 MiB in multiples of 16), and
#: without the padding each worker of a four-field run peaked 0.05-0.1 GiB higher (docs/benchmarks.md). In
#: multiples of 16 a worker sees four sizes, for at most 15 blank stamps a batch.
PASS_MULTIPLE = 16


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
        return TASKS[task_name(self.card)]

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
        return cls._from_card(*read_card(model_dir), bf16=bf16)

    @classmethod
    def _from_card(cls, model_dir: Path, card: dict, *, bf16: bool | None) -> Predictor:
        """The network of a model card already read and checked (:func:`~galsurvey.nets.cards.read_card`)."""
        net = build_network(card["architecture"], **card.get("architecture_kwargs", {}))
        state = torch.load(model_dir / card["weights"], weights_only=True)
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

    @property
    def psf_radii(self) -> str:
        """How the network's condition vectors measure the PSF's r50 and r90 (the card's ``psf_radii``)."""
        return card_psf_radii(self.card)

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
        check_stamps(self.card, shape, pixel_scale_arcsec)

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
        conditions, nonfinite = _with_nonfinite(conditions, images)
        result = self.predict_preprocessed(preprocess(images), batch_size=batch_size, conditions=conditions)
        result["nan_fraction"] = nonfinite.mean(axis=(1, 2))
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
        vectors = None if conditions is None else torch.from_numpy(
            conditions.vectors(self.pixel_scale_arcsec, self.psf_radii))
        outs = []
        for i in range(0, len(x), batch_size):
            inputs = [x[i:i + batch_size]] + ([vectors[i:i + batch_size]] if self.conditioned else [])
            n = len(inputs[0])
            if n % PASS_MULTIPLE:
                inputs = [torch.cat([a, a.new_zeros((-n % PASS_MULTIPLE, *a.shape[1:]))]) for a in inputs]
            inputs[0] = inputs[0].contiguous(memory_format=torch.channels_last)
            with autocast(self.bf16):
                outs.append(self.net(*inputs)[:n].float())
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
            probs = class_probabilities(out[:, task.class_offset:], self.card.get("class_temperature") or 1.0,
                                        self.card.get("class_log_prior"), classes=task.classes)  # None: equal priors
            result.update({f"p_{name}": probs[:, k] for k, name in enumerate(task.classes)})
        return result

    def _sigma_scales(self, conditions: Conditions | None, out: np.ndarray) -> dict:
        """The error factors of each head: the card's, per stamp from its calibration cell (and signal bin,
        from the predicted magnitude in ``out``) where it has cells."""
        task, card = self.task, self.card
        if not task.parts:
            return {task.name: card.get("sigma_scale")}
        flat = dict(card.get("sigma_scale") or {})
        cells = card.get("sigma_scale_cells")
        if cells and conditions is not None:
            share = None
            if "mask_scales" in cells and conditions.unusable is not None:
                share = centred_mask_share(conditions.unusable, task.predicted_radius(out) / self.pixel_scale_arcsec)
            flat.update(cell_sigma_scale(cells, conditions.background_rms,
                                         conditions.psf_fwhm_arcsec(self.pixel_scale_arcsec),
                                         task.predicted_magnitude(out), share))
        return {part.name: {k.split(".", 1)[1]: v for k, v in flat.items() if k.startswith(f"{part.name}.")}
                for part, _, _ in task.parts}


def _with_nonfinite(conditions: Conditions | None, images: np.ndarray) -> tuple[Conditions | None, np.ndarray]:
    """``conditions`` with the non-finite pixels of ``images`` added to its unusable ones (where those are known:
    the stamps came with masks), and those (N, S, S) pixels."""
    nonfinite = ~np.isfinite(images)
    if conditions is not None and conditions.unusable is not None and nonfinite.any():
        conditions = conditions.with_unusable(nonfinite)
    return conditions, nonfinite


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
    unusable : (N, S, S) bool array or None
        Each stamp's masked or non-finite pixels, for the calibration's masking axis (None: not known, the
        stamps came without masks).
    """

    background_rms: np.ndarray
    psf: np.ndarray
    psf_index: np.ndarray | None = None
    unusable: np.ndarray | None = None
    _fwhms: dict = field(default_factory=dict, compare=False, repr=False)  # scale -> the PSFs' FWHMs
    _features: dict = field(default_factory=dict, compare=False, repr=False)  # (scale, radii) -> psf_table features

    def _fwhm(self, pixel_scale_arcsec: float) -> np.ndarray:
        if pixel_scale_arcsec not in self._fwhms:
            self._fwhms[pixel_scale_arcsec] = psf_fwhms(self.psf, pixel_scale_arcsec)
        return self._fwhms[pixel_scale_arcsec]

    def vectors(self, pixel_scale_arcsec: float, psf_radii: str = PSF_RADII) -> np.ndarray:
        """(N, N_CONDITIONS) float32: :func:`~galsurvey.nets.conditions.condition_vectors`, the PSF's radii
        measured as ``psf_radii`` says (a model card's)."""
        key = pixel_scale_arcsec, psf_radii
        if key not in self._features:
            self._features[key] = psf_table(self.psf, pixel_scale_arcsec, psf_radii, self._fwhm(pixel_scale_arcsec))[1]
        return stamp_vectors(self.background_rms, self._features[key], self.psf_index)

    def psf_fwhm_arcsec(self, pixel_scale_arcsec: float) -> np.ndarray:
        """(N,) FWHM of each stamp's PSF, arcsec."""
        fwhm = self._fwhm(pixel_scale_arcsec)
        return fwhm[np.zeros(len(self.background_rms), np.int64) if self.psf_index is None
                    else np.asarray(self.psf_index, dtype=np.int64)]

    def __getitem__(self, rows) -> Conditions:
        return Conditions(np.asarray(self.background_rms)[rows], self.psf,
                          None if self.psf_index is None else np.asarray(self.psf_index)[rows],
                          None if self.unusable is None else self.unusable[rows], self._fwhms, self._features)

    def with_unusable(self, unusable: np.ndarray | None) -> Conditions:
        """The same conditions with these (N, S, S) unusable pixels added to any already given."""
        if unusable is None:
            return self
        unusable = np.asarray(unusable, bool)
        return Conditions(self.background_rms, self.psf, self.psf_index,
                          unusable if self.unusable is None else self.unusable | unusable, self._fwhms,
                          self._features)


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
        sersic_dir, bulge_disk_dir : path-like, optional
            The models, as :meth:`ModelCards.load <galsurvey.nets.cards.ModelCards.load>` takes them (which
            checks that they go together).
        bf16 : bool, optional
            Run under bf16 autocast (default: where the CPU has bf16 matrix units).

        Raises
        ------
        InputError
            If a directory holds no model, the wrong task, or damaged weights.
        """
        cards = ModelCards.load(sersic_dir, bulge_disk_dir)  # (each weights file hashed once, here)
        return cls(*(Predictor._from_card(d, c, bf16=bf16) for d, c in zip(cards.dirs, cards.all, strict=True)))

    @property
    def predictors(self) -> tuple[Predictor, ...]:
        """The networks of the set (one for a one-pass model set)."""
        return (self.sersic,) if self.bulge_disk is None else (self.sersic, self.bulge_disk)

    @functools.cached_property
    def model_cards(self) -> ModelCards:
        """The set's cards, and the checks they make (:class:`~galsurvey.nets.cards.ModelCards`)."""
        return ModelCards(*(p.card for p in self.predictors))

    def provenance(self) -> dict:
        """Names and sha256 of the networks, as catalogs and measure tables record them
        (:meth:`ModelCards.provenance <galsurvey.nets.cards.ModelCards.provenance>`)."""
        return self.model_cards.provenance()

    @property
    def cards(self) -> dict:
        """The model cards, by task name."""
        return {p.task.name: p.card for p in self.predictors}

    @property
    def domain(self) -> TrainingDomain:
        """Where the models were trained: the intersection of their cards' domains."""
        return self.model_cards.domain

    def check_domain(self, psf, pixel_scale_arcsec: float, background_rms=(), *, force: bool = False) -> None:
        """Refuse an input wholly outside the models' training domain, unless ``force``
        (:meth:`ModelCards.check_domain <galsurvey.nets.cards.ModelCards.check_domain>`)."""
        self.model_cards.check_domain(psf, pixel_scale_arcsec, background_rms, force=force)

    def check_stamps(self, shape, pixel_scale_arcsec) -> None:
        """Refuse stamps the models were not trained for
        (:meth:`ModelCards.check_stamps <galsurvey.nets.cards.ModelCards.check_stamps>`)."""
        self.model_cards.check_stamps(shape, pixel_scale_arcsec)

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
        conditions, nonfinite = _with_nonfinite(conditions, images)
        result = self.sersic.predict_preprocessed(x, batch_size=batch_size, conditions=conditions)
        if self.bulge_disk is not None:
            bd = self.bulge_disk.predict_preprocessed(x, batch_size=batch_size)
            for key, value in bd.items():
                result[f"bd_{key}" if key in result else key] = value
        classes = self.predictors[-1].task.classes
        probs = np.stack([result[f"p_{c}"] for c in classes], axis=1)
        result["class"] = np.array(classes, dtype=object)[probs.argmax(axis=1)] if len(x) else np.zeros(0, object)
        result["nan_fraction"] = nonfinite.mean(axis=(1, 2))
        return result
