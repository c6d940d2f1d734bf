"""Transforms between galaxy parameters and the CNN's normalized targets, per task.

A :class:`Task` says what a network predicts. Its outputs are laid out as
``[means (T), log-variances (T), class logits (K)]``: T normalized regression targets and,
for a task with a class head, K logits. Two tasks are shipped:

``sersic`` (T = 6, no class head): the mean and log-variance of six normalized targets::

    0  (mag - 20.5) / 1.5
    1  (log10 re[arcsec] + 0.6) / 0.6
    2  (log10 n - 0.2) / 0.35
    3  (q - 0.5) / 0.18
    4  cos 2 pa        PA through the double angle: no wrap-around at 0/180
    5  sin 2 pa

and turns them back into ``mag, re, n, q, pa`` with 1-sigma errors.

``bulge_disk`` (T = 10, K = 3): the bulge + disk parameters (see :func:`encode_bulge_disk`)
and the logits of the classes ``star, sersic, bulge_disk``. The *bulge* is by definition
the component with the larger Sérsic index (n >= 2; the disk is exponential), so the
labels are never swapped. Component magnitudes are not predicted directly: they follow
from the total magnitude and B/T, which stay finite when one component vanishes.

The image input is
``asinh(image / ASINH_SCALE)``, an invertible stretch that keeps faint wings and bright
cores in one range.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..conventions import ASINH_SCALE, CLASSES, SERSIC_PARAMETERS

__all__ = ["ASINH_SCALE", "CLASSES", "PARAMETERS", "N_TARGETS", "TASKS", "Task", "class_probabilities", "decode",
           "decode_bulge_disk", "encode", "encode_bulge_disk", "encode_sersic", "preprocess"]

PARAMETERS = SERSIC_PARAMETERS
N_TARGETS = 6

_MAG = (20.5, 1.5)
_LOGRE = (-0.6, 0.6)
_LOGN = (0.2, 0.35)
_Q = (0.5, 0.18)


def preprocess(images) -> torch.Tensor:
    """(N, H, W) images in e-/s -> (N, 1, H, W) float32 network input; NaN become 0.

    Parameters
    ----------
    images : (N, H, W) float array, e-/s
        Stamps; non-finite pixels are set to 0 before the ``asinh(image / ASINH_SCALE)`` stretch.

    Returns
    -------
    (N, 1, H, W) float32 tensor
    """
    x = torch.as_tensor(np.asarray(images, dtype=np.float32))
    x = torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    return _asinh(x / ASINH_SCALE).unsqueeze(1)


def _asinh(x: torch.Tensor) -> torch.Tensor:
    """``asinh(x)`` as ``sign(x) log1p(|x| + x² / (1 + sqrt(1 + x²)))``: vectorized where ``torch.asinh`` is a
    scalar loop on some CPUs (5× faster on an AVX2 EPYC), as accurate for 1e-30 ≤ |x| ≤ 1e30 (within 1.2e-7
    relative of the float64 value, torch's own 1.3e-7; ``tests/nets/test_targets.py``), which holds every stamp."""
    a = x.abs()
    a += a * (a / torch.hypot(a, torch.ones(())).add_(1))  # x² / (1 + sqrt(1 + x²)) without overflowing x²
    return torch.copysign(a.log1p_(), x)


def encode(mag, re, n, q, pa) -> np.ndarray:
    """(N, 6) float32 normalized targets of parameters in our conventions.

    Parameters
    ----------
    mag : (N,) float array
        Total AB magnitude.
    re : (N,) float array, arcsec
        Semi-major half-light radius (> 0).
    n : (N,) float array
        Sérsic index (> 0).
    q : (N,) float array
        Axis ratio b/a.
    pa : (N,) float array, degrees
        Position angle, counter-clockwise from +y.
    """
    two_pa = np.deg2rad(2.0 * np.asarray(pa, dtype=float))
    return np.stack([
        (np.asarray(mag) - _MAG[0]) / _MAG[1],
        (np.log10(re) - _LOGRE[0]) / _LOGRE[1],
        (np.log10(n) - _LOGN[0]) / _LOGN[1],
        (np.asarray(q) - _Q[0]) / _Q[1],
        np.cos(two_pa),
        np.sin(two_pa),
    ], axis=1).astype(np.float32)


def decode(mean: np.ndarray, log_var: np.ndarray, sigma_scale: dict | None = None) -> dict[str, np.ndarray]:
    """Parameters and 1-sigma errors from the network's (N, 6) means and log-variances.

    Errors propagate the predicted sigmas to first order; ``pa_err`` is the sigma of the
    double-angle vector divided by twice its length. ``sigma_scale`` (per parameter, from
    the model card) multiplies the errors: the calibration made on the validation set.
    """
    mean = np.asarray(mean, dtype=np.float64)
    sigma = np.exp(0.5 * np.asarray(log_var, dtype=np.float64))
    out = {}
    out["mag"] = mean[:, 0] * _MAG[1] + _MAG[0]
    out["mag_err"] = sigma[:, 0] * _MAG[1]
    log_re = mean[:, 1] * _LOGRE[1] + _LOGRE[0]
    out["re"] = 10.0**log_re
    out["re_err"] = out["re"] * np.log(10.0) * sigma[:, 1] * _LOGRE[1]
    log_n = mean[:, 2] * _LOGN[1] + _LOGN[0]
    out["n"] = 10.0**log_n
    out["n_err"] = out["n"] * np.log(10.0) * sigma[:, 2] * _LOGN[1]
    out["q"] = mean[:, 3] * _Q[1] + _Q[0]
    out["q_err"] = sigma[:, 3] * _Q[1]
    length = np.hypot(mean[:, 4], mean[:, 5])
    out["pa"] = np.mod(np.degrees(0.5 * np.arctan2(mean[:, 5], mean[:, 4])), 180.0)
    pa_sigma = 0.5 * np.sqrt(0.5 * (sigma[:, 4] ** 2 + sigma[:, 5] ** 2)) / np.maximum(length, 0.05)
    out["pa_err"] = np.minimum(np.degrees(pa_sigma), 90.0)
    for p, factor in (sigma_scale or {}).items():
        out[f"{p}_err"] = out[f"{p}_err"] * factor
    return out


def class_probabilities(logits, temperature: float = 1.0, log_prior: dict | None = None, *,
                        classes=None) -> np.ndarray:
    """Softmax of (N, K) class logits divided by the calibration temperature, plus the log-prior offsets.

    The class heads train with every class weighted equally (equal priors); ``log_prior`` moves the
    probabilities to the priors under which the card's classes are recovered as its ``class_log_prior``
    says (:func:`galsurvey.nets.train.calibrate_class_prior`).

    Parameters
    ----------
    logits : (N, K) float array
        The class head's outputs, in the order of the task's ``classes``.
    temperature : float
        Calibration temperature (the model card's ``class_temperature``); 1 leaves the logits as they are.
    log_prior : dict, optional
        Class name -> offset added to the tempered logits (the card's ``class_log_prior``); None adds 0.
    classes : sequence of str
        The class of each of the K logits (the task's ``classes``); required with ``log_prior``.

    Returns
    -------
    (N, K) float64 array
        Class probabilities; each row sums to 1.
    """
    z = np.asarray(logits, dtype=np.float64) / temperature
    if log_prior is not None:
        if classes is None or len(classes) != z.shape[1] or set(log_prior) != set(classes):
            raise ValueError(f"a class prior for {sorted(log_prior)} needs the class of each of the "
                             f"{z.shape[1]} logits (classes=...), the same names; got {classes}")
        z = z + np.array([log_prior[c] for c in classes], dtype=np.float64)
    z = np.exp(z - z.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


#: The stamp-store model (``simulate stamps --model``) of each class.
CLASS_OF_STAMP_MODEL = {"star": 0, "sersic": 1, "bulge-disk": 2}

_BT = (0.5, 0.29)
_BULGE_LOGRE = (-0.8, 0.45)
_BULGE_LOGN = (0.55, 0.14)
_BULGE_Q = (0.725, 0.13)
_DISK_LOGRE = (-0.27, 0.32)
_DISK_Q = (0.5, 0.17)
_TOTAL_LOGRE = (-0.4, 0.35)
_MAG_PER_LN = 2.5 / np.log(10.0)


def encode_sersic(truth) -> np.ndarray:
    """:func:`encode` of the columns of a single-Sérsic truth table.

    Parameters
    ----------
    truth : DataFrame or dict of (N,) arrays
        Columns ``mag, re, n, q, pa`` in our conventions (:func:`~galsurvey.sim.stamps.truth_schema`).

    Returns
    -------
    (N, 6) float32 array
    """
    return encode(truth["mag"], truth["re"], truth["n"], truth["q"], truth["pa"])


def encode_bulge_disk(truth) -> np.ndarray:
    """(N, 10) float32 normalized bulge + disk targets from a truth table (columns as simulated)::

        0  (mag - 20.5) / 1.5                total magnitude
        1  (bt - 0.5) / 0.29                 B/T
        2  (log10 bulge_re + 0.8) / 0.45
        3  (log10 bulge_n - 0.55) / 0.14
        4  (bulge_q - 0.725) / 0.13
        5  (log10 disk_re + 0.27) / 0.32
        6  (disk_q - 0.5) / 0.17
        7  (log10 total_re + 0.4) / 0.35
        8  cos 2 disk_pa
        9  sin 2 disk_pa

    The disk n is fixed by the priors (1) and not predicted.

    Parameters
    ----------
    truth : DataFrame or dict of (N,) arrays
        Columns ``mag, bt, bulge_re, bulge_n, bulge_q, disk_re, disk_q, total_re, disk_pa`` (radii semi-major,
        arcsec; PA degrees from +y), as in :func:`~galsurvey.sim.stamps.truth_schema` of ``bulge-disk``.
    """
    two_pa = np.deg2rad(2.0 * np.asarray(truth["disk_pa"], dtype=float))
    col = {k: np.asarray(truth[k], dtype=float) for k in
           ("mag", "bt", "bulge_re", "bulge_n", "bulge_q", "disk_re", "disk_q", "total_re")}
    return np.stack([
        (col["mag"] - _MAG[0]) / _MAG[1],
        (col["bt"] - _BT[0]) / _BT[1],
        (np.log10(col["bulge_re"]) - _BULGE_LOGRE[0]) / _BULGE_LOGRE[1],
        (np.log10(col["bulge_n"]) - _BULGE_LOGN[0]) / _BULGE_LOGN[1],
        (col["bulge_q"] - _BULGE_Q[0]) / _BULGE_Q[1],
        (np.log10(col["disk_re"]) - _DISK_LOGRE[0]) / _DISK_LOGRE[1],
        (col["disk_q"] - _DISK_Q[0]) / _DISK_Q[1],
        (np.log10(col["total_re"]) - _TOTAL_LOGRE[0]) / _TOTAL_LOGRE[1],
        np.cos(two_pa),
        np.sin(two_pa),
    ], axis=1).astype(np.float32)


def _log10_param(mean, sigma, loc_scale):
    value = 10.0 ** (mean * loc_scale[1] + loc_scale[0])
    return value, value * np.log(10.0) * sigma * loc_scale[1]


def decode_bulge_disk(mean: np.ndarray, log_var: np.ndarray, sigma_scale: dict | None = None) -> dict[str, np.ndarray]:
    """Bulge + disk parameters and 1-sigma errors from (N, 10) means and log-variances.

    B/T is clipped to [0, 1]; ``bulge_mag = mag - 2.5 log10(bt)`` (inf for B/T = 0) and
    ``disk_mag = mag - 2.5 log10(1 - bt)``, their errors propagated from those of mag and
    B/T (as independent). q values are clipped to [0.05, 1]. ``sigma_scale`` multiplies
    the errors, as for :func:`decode`.

    Parameters
    ----------
    mean : (N, 10) float array
        Predicted normalized targets (layout of :func:`encode_bulge_disk`).
    log_var : (N, 10) float array
        Their predicted log-variances.
    sigma_scale : dict of str to float, optional
        Error factor per parameter of ``BULGE_DISK_PREDICTED`` (the model card's ``sigma_scale``); others ignored.

    Returns
    -------
    dict of (N,) float64 arrays
        ``mag, bt, bulge_re, bulge_n, bulge_q, disk_re, disk_q, total_re, disk_pa, bulge_mag, disk_mag`` (AB mag,
        semi-major arcsec, degrees from +y), each with its ``_err``.
    """
    mean = np.asarray(mean, dtype=np.float64)
    sigma = np.exp(0.5 * np.asarray(log_var, dtype=np.float64))
    out = {"mag": mean[:, 0] * _MAG[1] + _MAG[0], "mag_err": sigma[:, 0] * _MAG[1]}
    out["bt"] = np.clip(mean[:, 1] * _BT[1] + _BT[0], 0.0, 1.0)
    out["bt_err"] = sigma[:, 1] * _BT[1]
    out["bulge_re"], out["bulge_re_err"] = _log10_param(mean[:, 2], sigma[:, 2], _BULGE_LOGRE)
    out["bulge_n"], out["bulge_n_err"] = _log10_param(mean[:, 3], sigma[:, 3], _BULGE_LOGN)
    out["bulge_q"] = np.clip(mean[:, 4] * _BULGE_Q[1] + _BULGE_Q[0], 0.05, 1.0)
    out["bulge_q_err"] = sigma[:, 4] * _BULGE_Q[1]
    out["disk_re"], out["disk_re_err"] = _log10_param(mean[:, 5], sigma[:, 5], _DISK_LOGRE)
    out["disk_q"] = np.clip(mean[:, 6] * _DISK_Q[1] + _DISK_Q[0], 0.05, 1.0)
    out["disk_q_err"] = sigma[:, 6] * _DISK_Q[1]
    out["total_re"], out["total_re_err"] = _log10_param(mean[:, 7], sigma[:, 7], _TOTAL_LOGRE)
    length = np.hypot(mean[:, 8], mean[:, 9])
    out["disk_pa"] = np.mod(np.degrees(0.5 * np.arctan2(mean[:, 9], mean[:, 8])), 180.0)
    pa_sigma = 0.5 * np.sqrt(0.5 * (sigma[:, 8] ** 2 + sigma[:, 9] ** 2)) / np.maximum(length, 0.05)
    out["disk_pa_err"] = np.minimum(np.degrees(pa_sigma), 90.0)
    for p, factor in (sigma_scale or {}).items():
        if p in BULGE_DISK_PREDICTED:
            out[f"{p}_err"] = out[f"{p}_err"] * factor
    out.update(component_magnitudes(out["mag"], out["mag_err"], out["bt"], out["bt_err"]))
    return out


def component_magnitudes(mag, mag_err, bt, bt_err) -> dict[str, np.ndarray]:
    """``bulge_mag, disk_mag`` and their errors from a total magnitude and B/T (independent errors)."""
    bt = np.asarray(bt, dtype=float)
    out = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        for name, fraction in (("bulge", bt), ("disk", 1.0 - bt)):
            out[f"{name}_mag"] = np.asarray(mag) - 2.5 * np.log10(fraction)
            out[f"{name}_mag_err"] = np.hypot(mag_err, _MAG_PER_LN * np.asarray(bt_err) / fraction)
    return out


#: Parameters the bulge + disk network predicts directly (each with a calibrated error).
BULGE_DISK_PREDICTED = ("mag", "bt", "bulge_re", "bulge_n", "bulge_q", "disk_re", "disk_q", "total_re", "disk_pa")


@dataclass(frozen=True)
class Task:
    """What a network predicts: its regression targets, their transforms, and its classes.

    Attributes
    ----------
    name : str
        ``sersic`` or ``bulge_disk``; the model card's ``task``.
    stamp_model : str
        The stamp-store model whose truth the regression targets come from.
    parameters : tuple of str
        Decoded parameters with calibrated errors (the validation metrics).
    n_targets : int
        T, the number of normalized regression targets.
    pa_key : str
        Truth column of the PA that augmentation transforms.
    pa_targets : (int, int)
        Indices of the target's (cos 2 PA, sin 2 PA).
    classes : tuple of str
        Names of the classifier head's logits (empty: no head).
    """

    name: str
    stamp_model: str
    parameters: tuple[str, ...]
    n_targets: int
    pa_key: str
    pa_targets: tuple[int, int]
    encode: Callable
    decode: Callable
    classes: tuple[str, ...] = ()
    parts: tuple = ()
    """For a one-pass task: its regression tasks, each ``(task, target offset, output offset)``."""

    @property
    def n_outputs(self) -> int:
        return 2 * self.n_targets + len(self.classes)

    @property
    def regression_parts(self) -> tuple:
        """``(task, target offset, output offset)`` of each regression head: the task itself for a one-head
        task. A head's means are ``output[:, o:o + T]`` and its log-variances ``output[:, o + T:o + 2T]``."""
        return self.parts or ((self, 0, 0),)

    @property
    def class_offset(self) -> int:
        """Index of the first class logit in the outputs."""
        return sum(2 * part.n_targets for part, _, _ in self.regression_parts)

    def predicted_magnitude(self, outputs: np.ndarray) -> np.ndarray:
        """(N,) the magnitude that the first regression head (the single Sérsic's, for a one-pass task)
        predicts from the raw ``outputs`` (N, n_outputs)."""
        return self._first_head(outputs)["mag"]

    def predicted_radius(self, outputs: np.ndarray) -> np.ndarray:
        """(N,) the semi-major half-light radius (arcsec) that the first regression head predicts from the raw
        ``outputs``: ``re`` of a single Sérsic, ``total_re`` of a bulge + disk."""
        means = self._first_head(outputs)
        return means["re"] if "re" in means else means["total_re"]

    def _first_head(self, outputs: np.ndarray) -> dict:
        """The first regression head's decoded means."""
        part, _, o0 = self.regression_parts[0]
        t = part.n_targets
        means = np.asarray(outputs[:, o0:o0 + t], np.float32)
        return part.decode(means, np.zeros_like(means))


def encode_survey(truth) -> np.ndarray:
    """(N, 16) normalized targets of a cutout set: the single-Sérsic targets (columns 0-5) of its sersic
    stamps and the bulge + disk targets (6-15) of its bulge-disk stamps, NaN elsewhere (and for stars).

    Parameters
    ----------
    truth : DataFrame
        A cutout set's truth table (``model`` and the parameter columns).
    """
    model = np.asarray(truth["model"])
    out = np.full((len(model), 16), np.nan, np.float32)
    for name, cols, encoder in (("sersic", slice(0, 6), encode_sersic), ("bulge-disk", slice(6, 16),
                                                                          encode_bulge_disk)):
        rows = np.flatnonzero(model == name)
        if len(rows):
            out[rows, cols] = encoder(truth.iloc[rows])
    return out


def _no_decode(mean, log_var, sigma_scale=None):
    raise TypeError("a one-pass task is decoded head by head (Task.regression_parts)")


_SERSIC_TASK = Task("sersic", "sersic", PARAMETERS, N_TARGETS, "pa", (4, 5), encode_sersic, decode)
_BULGE_DISK_HEAD = Task("bulge_disk", "bulge-disk", BULGE_DISK_PREDICTED, 10, "disk_pa", (8, 9), encode_bulge_disk,
                        decode_bulge_disk)

TASKS = {
    "sersic": _SERSIC_TASK,
    "bulge_disk": Task("bulge_disk", "bulge-disk", BULGE_DISK_PREDICTED, 10, "disk_pa", (8, 9),
                       encode_bulge_disk, decode_bulge_disk, CLASSES),
    # One network, three heads: single Sérsic, bulge + disk and the class, trained on cutout sets.
    "survey": Task("survey", "cutouts", PARAMETERS, 16, "pa", (4, 5), encode_survey, _no_decode, CLASSES,
                   parts=((_SERSIC_TASK, 0, 0), (_BULGE_DISK_HEAD, 6, 12))),
}
