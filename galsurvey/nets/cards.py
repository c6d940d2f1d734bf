"""Model cards: what a model set was trained for, read and checked without loading its networks.

A model directory holds ``model_card.json`` and the weights it names. The card says the task, the
instrument, the pixel scale and stamp size and the training domain; that is all the checks of an
input need (:class:`ModelCards`), so the driver of a run checks its inputs without importing torch,
and only the tile workers load the networks (:class:`galsurvey.nets.predict.ModelSet`).
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.outputs import sha256_json
from .conditions import psf_fwhms
from .domain import TrainingDomain, noise_correlation, training_noise_ratio

__all__ = ["SHIPPED_BULGE_DISK_MODEL", "SHIPPED_MODEL", "SHIPPED_MODELS", "ModelCards", "read_card",
           "shipped_model_dir", "task_name"]

#: Name of the default shipped model (a directory under galsurvey/nets/weights/): the one-pass ``survey`` model,
#: told each stamp's noise and PSF and trained on pipeline cutouts across depths and PSFs (docs/results.md). The
#: older two-model set (galsurvey 0.1, one depth and PSF) is ``"sersic"`` with :data:`SHIPPED_BULGE_DISK_MODEL`.
SHIPPED_MODEL = "survey"
#: The shipped models, by the name ``Predictor.load`` and ``--model`` accept.
SHIPPED_MODELS = ("sersic", "bulge_disk", "survey")
#: Name of the shipped bulge + disk model with the star / sersic / bulge_disk class head.
SHIPPED_BULGE_DISK_MODEL = "bulge_disk"
#: The tasks a card may name (:data:`galsurvey.nets.targets.TASKS`); cards of galsurvey 0.1 name none.
TASK_NAMES = ("sersic", "bulge_disk", "survey")


def shipped_model_dir(name: str = SHIPPED_MODEL) -> Path:
    """Directory of a model shipped with the package.

    Parameters
    ----------
    name : str
        One of :data:`SHIPPED_MODELS`: ``"survey"`` (:data:`SHIPPED_MODEL`), ``"sersic"`` or ``"bulge_disk"``
        (:data:`SHIPPED_BULGE_DISK_MODEL`).
    """
    return Path(str(resources.files("galsurvey.nets") / "weights" / name))


def read_card(model_dir: str | os.PathLike | None = None) -> tuple[Path, dict]:
    """The directory and model card of a model, its weights checked against the card's sha256.

    Parameters
    ----------
    model_dir : path-like, optional
        A directory made by ``galsurvey train``, or the name of a shipped model (:data:`SHIPPED_MODELS`;
        default: :data:`SHIPPED_MODEL`).

    Raises
    ------
    InputError
        If the directory holds no model card, or its weights do not match the card's sha256.
    """
    from ..io.outputs import sha256_file

    if model_dir is None or (str(model_dir) in SHIPPED_MODELS and not Path(model_dir).exists()):
        model_dir = shipped_model_dir(SHIPPED_MODEL if model_dir is None else str(model_dir))
    model_dir = Path(model_dir)
    card_path = model_dir / "model_card.json"
    if not card_path.exists():
        raise InputError(f"{model_dir} holds no model_card.json; give a directory made by 'galsurvey train'")
    card = json.loads(card_path.read_text())
    if sha256_file(model_dir / card["weights"]) != card["sha256"]:
        raise InputError(f"{model_dir / card['weights']} does not match the sha256 of its model card; the file is "
                         f"damaged")
    return model_dir, card


def task_name(card: dict) -> str:
    """The card's task; cards of galsurvey 0.1 describe the single-Sérsic task in prose."""
    return card.get("task") if card.get("task") in TASK_NAMES else "sersic"


@dataclass(frozen=True)
class ModelCards:
    """The cards of the networks ``measure`` and ``run`` use together: a one-pass ``survey`` model, or a
    single-Sérsic model and a bulge + disk model with its class head.

    Attributes
    ----------
    sersic : dict
        The card of the single-Sérsic model, or of the one-pass model.
    bulge_disk : dict or None
        The card of the bulge + disk model; None with a one-pass model.
    dirs : tuple of Path
        The model directories, in the order of :attr:`all`.
    """

    sersic: dict
    bulge_disk: dict | None = None
    dirs: tuple[Path, ...] = ()

    @classmethod
    def load(cls, sersic_dir=None, bulge_disk_dir=None) -> ModelCards:
        """Read the cards of a model set (default: the shipped one) and check that the models go together.

        Parameters
        ----------
        sersic_dir : path-like, optional
            A one-pass (``survey``) model, or a single-Sérsic model: a directory or a shipped model's name
            (default: :data:`SHIPPED_MODEL`; with ``bulge_disk_dir`` alone, the shipped single-Sérsic
            ``"sersic"``).
        bulge_disk_dir : path-like, optional
            With a single-Sérsic model: a bulge + disk model with its class head (default: the shipped
            :data:`SHIPPED_BULGE_DISK_MODEL`). Not with a one-pass model.

        Raises
        ------
        InputError
            If a directory holds no model, the wrong task, or damaged weights, or the models do not go together.
        """
        if sersic_dir is None and bulge_disk_dir is not None:
            sersic_dir = "sersic"  # a bulge + disk model goes with a single-Sérsic one
        first_dir, first = read_card(sersic_dir)
        if task_name(first) == "survey":
            if bulge_disk_dir is not None:
                raise InputError("the model given with sersic_dir is a one-pass survey model that also measures "
                                 "bulge + disk and the class; drop bulge_disk_dir, or give a single-Sérsic model "
                                 "with sersic_dir", arguments=("bulge_disk_dir",))
            return cls(first, None, (first_dir,))
        bd_dir, bulge_disk = read_card(bulge_disk_dir if bulge_disk_dir is not None
                                       else shipped_model_dir(SHIPPED_BULGE_DISK_MODEL))
        for card, name, argument in ((first, "sersic", "sersic_dir"), (bulge_disk, "bulge_disk", "bulge_disk_dir")):
            if task_name(card) != name:
                raise InputError(f"the model given with {argument} is a {task_name(card)} model; "
                                 f"give a {name} model", arguments=(argument,))
        if not np.isclose(first["pixel_scale_arcsec"], bulge_disk["pixel_scale_arcsec"]) or \
                first["stamp_size"] != bulge_disk["stamp_size"]:
            raise InputError("the single-Sérsic and bulge + disk models were trained for different stamps; "
                             "give models trained on the same instrument")
        return cls(first, bulge_disk, (first_dir, bd_dir))

    @property
    def all(self) -> tuple[dict, ...]:
        """The cards of the set (one for a one-pass model set)."""
        return (self.sersic,) if self.bulge_disk is None else (self.sersic, self.bulge_disk)

    def provenance(self) -> dict:
        """Names and sha256 of the networks and of their cards, as catalogs and measure tables record them
        (``bd_model`` is the one-pass model itself when there is one). The cards' own checksums follow their
        calibration (error factors, class temperature and prior), which changes the numbers of the same weights:
        a run resumed with a recalibrated card is a different run."""
        bd = self.all[-1]
        return {"model": self.sersic["name"], "model_sha256": self.sersic["sha256"],
                "model_card_sha256": sha256_json(self.sersic),
                "bd_model": bd["name"], "bd_model_sha256": bd["sha256"], "bd_model_card_sha256": sha256_json(bd)}

    @functools.cached_property
    def domain(self) -> TrainingDomain:
        """Where the models were trained: the intersection of their cards' domains."""
        return functools.reduce(TrainingDomain.intersection, [TrainingDomain.from_card(c) for c in self.all])

    def noise_correlation(self, measured_ratio: float, kernel_fwhm_px: float) -> dict:
        """:func:`~galsurvey.nets.domain.noise_correlation` of an input's smoothed-noise ratio against the
        models' training noise (the first card's: the cards of a set are trained on the same noise)."""
        return noise_correlation(measured_ratio, training_noise_ratio(self.sersic, kernel_fwhm_px))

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
        fwhm = float(np.median(psf_fwhms(psf, pixel_scale_arcsec)))
        reason = self.domain.refusal(background_rms, fwhm)
        if reason is not None and not force:
            survey = "" if task_name(self.sersic) == "survey" else "use the survey model (model 'survey'), "
            raise InputError(f"{reason}; {survey}train models for these data (galsurvey train) or pass "
                             f"force_domain to measure anyway, every object flagged", arguments=("force_domain",))

    def check_stamps(self, shape: tuple[int, ...], pixel_scale_arcsec: float | None) -> None:
        """Refuse stamps whose size or pixel scale differ from the models' (the cards').

        Parameters
        ----------
        shape : tuple of int
            Shape of the stamps array, which must be (N, S, S) with the cards' ``stamp_size`` S.
        pixel_scale_arcsec : float or None
            Pixel scale of the stamps, arcsec/pixel; must match the cards' to 0.1% (None: not checked).

        Raises
        ------
        InputError
        """
        check_stamps(self.sersic, shape, pixel_scale_arcsec)


def check_stamps(card: dict, shape: tuple[int, ...], pixel_scale_arcsec: float | None) -> None:
    """Refuse stamps whose size or pixel scale differ from a model card's (see :meth:`ModelCards.check_stamps`)."""
    s = int(card["stamp_size"])
    if len(shape) != 3 or shape[1:] != (s, s):
        raise InputError(f"stamps of shape {tuple(shape[1:]) if len(shape) == 3 else tuple(shape)} do not match "
                         f"the model's {s}x{s}; cut {s}x{s} stamps centred on the sources")
    scale = float(card["pixel_scale_arcsec"])
    if pixel_scale_arcsec is not None and not np.isclose(pixel_scale_arcsec, scale, rtol=1e-3):
        raise InputError(f"pixel scale {pixel_scale_arcsec:.4g}″ does not match the model's "
                         f"{scale}″; resample the images or train a model for this scale")
