"""Transforms between Sérsic parameters and the CNN's normalized targets.

The network predicts, for each stamp, the mean and log-variance of six normalized
targets::

    0  (mag - 20.5) / 1.5
    1  (log10 re[arcsec] + 0.6) / 0.6
    2  (log10 n - 0.2) / 0.35
    3  (q - 0.5) / 0.18
    4  cos 2 pa        PA through the double angle: no wrap-around at 0/180
    5  sin 2 pa

and turns them back into ``mag, re, n, q, pa`` with 1-sigma errors. The image input is
``asinh(image / ASINH_SCALE)``, an invertible stretch that keeps faint wings and bright
cores in one range.
"""

from __future__ import annotations

import numpy as np
import torch

from ..conventions import SERSIC_PARAMETERS

__all__ = ["ASINH_SCALE", "PARAMETERS", "N_TARGETS", "decode", "encode", "preprocess"]

#: Softening of the input stretch, e-/s per pixel (about twice the CANDELS-Wide rms).
ASINH_SCALE = 0.01

PARAMETERS = SERSIC_PARAMETERS
N_TARGETS = 6

_MAG = (20.5, 1.5)
_LOGRE = (-0.6, 0.6)
_LOGN = (0.2, 0.35)
_Q = (0.5, 0.18)


def preprocess(images) -> torch.Tensor:
    """(N, H, W) images in e-/s -> (N, 1, H, W) float32 network input; NaN become 0."""
    x = torch.as_tensor(np.asarray(images, dtype=np.float32))
    x = torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    return torch.asinh(x / ASINH_SCALE).unsqueeze(1)


def encode(mag, re, n, q, pa) -> np.ndarray:
    """(N, 6) float32 normalized targets of parameters in our conventions."""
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
