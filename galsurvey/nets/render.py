"""A batched, vectorized Sérsic renderer in torch, for the CNN's model-consistency check.

``render_sersic`` draws PSF-convolved Sérsic models of many stamps at once: the profile is
sampled at pixel centres and integrated on finer sub-pixel grids in nested boxes around the
centre, where it curves fastest (4×4 sub-samples in 9×9 pixels, 12×12 in 3×3 pixels,
32×32 in the central pixel; even counts, so no sample sits on the cusp), about the nearest
pixel centre; the FFT that convolves with the PSF also moves it by the sub-pixel remainder
(phase ramp), and the PSF's own pixel response is taken out to second order. Its
agreement with GalSim is measured in ``benchmarks/bench_cnn.py`` and quoted in
docs/results.md. ``chi2nu`` compares models with stamps.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import gamma, gammaincinv

from ..psf_image import remove_pixel_response

__all__ = ["chi2nu", "render_sersic"]

#: (box side in pixels, sub-samples per pixel side) of the nested refinements around the centre.
_REFINEMENTS = ((9, 4), (3, 12), (1, 32))


def _grid(size: int, sub: int, start: float = 0.0) -> torch.Tensor:
    """Sub-pixel centre coordinates of ``size`` pixels starting at pixel ``start``, shape (size*sub,)."""
    return start + torch.arange(size * sub, dtype=torch.float32) / sub + (0.5 / sub - 0.5)


def _surface_brightness(x, y, params):
    """Sérsic surface brightness (flux per pixel²) at (B, Ny, Nx) positions."""
    dx = x - params["x"][:, None, None]
    dy = y - params["y"][:, None, None]
    t = torch.deg2rad(params["pa"])[:, None, None]
    major = -dx * torch.sin(t) + dy * torch.cos(t)  # along the PA (from +y, counter-clockwise)
    minor = dx * torch.cos(t) + dy * torch.sin(t)
    r = torch.sqrt(major**2 + (minor / params["q"][:, None, None]) ** 2 + 1e-12)
    n = params["n"][:, None, None]
    b = params["b"][:, None, None]
    return params["i_e"][:, None, None] * torch.exp(-b * ((r / params["re"][:, None, None]) ** (1.0 / n) - 1.0))


def _refine(model: torch.Tensor, params: dict, box: int, sub: int, size: int) -> None:
    """Replace the box x box pixels around each centre by their sub x sub-sampled mean, in place."""
    batch = model.shape[0]
    x0 = torch.clamp(torch.round(params["x"]).long() - box // 2, 0, size - box)
    y0 = torch.clamp(torch.round(params["y"]).long() - box // 2, 0, size - box)
    fine = _grid(box, sub)
    cx = x0[:, None, None].float() + fine[None, None, :]
    cy = y0[:, None, None].float() + fine[None, :, None]
    values = torch.nn.functional.avg_pool2d(_surface_brightness(cx, cy, params)[:, None], sub)[:, 0]
    offsets = (torch.arange(box)[:, None] * size + torch.arange(box)[None, :]).flatten()
    index = (torch.arange(batch) * size * size + y0 * size + x0)[:, None] + offsets[None, :]
    model.view(-1)[index.flatten()] = values.flatten()


def render_sersic(*, x, y, flux, re_px, n, q, pa_deg, psf: np.ndarray, size: int = 128) -> torch.Tensor:
    """PSF-convolved Sérsic models, (B, size, size) float32 in the units of ``flux`` per pixel.

    Parameters are 1-D arrays of length B in our conventions: centre ``x, y`` (0-based
    pixels), total ``flux``, semi-major ``re_px`` (pixels), ``n``, ``q``, ``pa_deg`` (from +y).
    """
    n_np = np.clip(np.asarray(n, dtype=np.float64), 0.2, 10.0)
    q_np = np.clip(np.asarray(q, dtype=np.float64), 0.02, 1.0)
    re_np = np.clip(np.asarray(re_px, dtype=np.float64), 0.05, 1e4)
    b = gammaincinv(2.0 * n_np, 0.5)
    i_e = np.asarray(flux, dtype=np.float64) / (2 * np.pi * q_np * re_np**2 * n_np * np.exp(b) * b ** (-2 * n_np)
                                                 * gamma(2 * n_np))
    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731
    # Render about the nearest pixel centre (symmetric sampling of the core), then move by
    # the sub-pixel remainder with a phase ramp in the same FFT as the PSF convolution.
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    x_int, y_int = np.round(x), np.round(y)
    params = {"x": as_t(x_int), "y": as_t(y_int), "re": as_t(re_np), "n": as_t(n_np), "q": as_t(q_np),
              "pa": as_t(pa_deg), "b": as_t(b), "i_e": as_t(i_e)}

    g = _grid(size, 1)
    model = _surface_brightness(g[None, None, :], g[None, :, None], params)
    # Where the profile curves fastest, integrate over each pixel on finer sub-grids.
    for box, sub in _REFINEMENTS:
        _refine(model, params, box, sub, size)
    psf_t = torch.as_tensor(remove_pixel_response(psf).astype(np.float32))
    return _convolve(model, psf_t, shift=(as_t(x - x_int), as_t(y - y_int)))


def _fft_length(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (a fast FFT size)."""
    best = 1 << int(np.ceil(np.log2(n)))
    for a in range(int(np.log2(best)) + 1):
        for b in range(8):
            for c in range(6):
                m = 2**a * 3**b * 5**c
                if n <= m < best:
                    best = m
    return best


def _convolve(images: torch.Tensor, psf: torch.Tensor, shift=None) -> torch.Tensor:
    """'same' convolution of (B, S, S) images with a (P, P) odd kernel by FFT (zero padding),
    optionally shifted by (dx, dy) pixels per image (each a (B,) tensor)."""
    size, p = images.shape[-1], psf.shape[-1]
    length = _fft_length(size + p - 1)
    spectrum = torch.fft.rfft2(images, s=(length, length)) * torch.fft.rfft2(psf, s=(length, length))
    if shift is not None:
        ky = torch.fft.fftfreq(length)[None, :, None]
        kx = torch.fft.rfftfreq(length)[None, None, :]
        dx, dy = shift
        # exp(-2πi (kx dx + ky dy)) as the product of two 1-D ramps: cheap to build.
        spectrum = (spectrum * torch.exp(-2j * np.pi * kx * dx[:, None, None])
                    * torch.exp(-2j * np.pi * ky * dy[:, None, None]))
    full = torch.fft.irfft2(spectrum, s=(length, length))
    c = p // 2
    return full[:, c:c + size, c:c + size]


def chi2nu(images, models, *, background_rms, exposure_time_s=None, mask=None, n_params: int = 7) -> np.ndarray:
    """Reduced chi² of models against stamps, per stamp.

    The variance of a pixel is ``background_rms² + model / exposure_time_s`` (the second term
    only with an exposure time). Non-finite pixels and ``mask`` (True = ignore) are left out.
    Correlated noise leaves the expectation at 1 for a correct model (each pixel's marginal
    variance is right), though its scatter is wider than for white noise.

    Parameters
    ----------
    images : (N, S, S) float array, e-/s
        The stamps.
    models : (N, S, S) float array or tensor, e-/s
        The models to compare with (e.g. from :func:`render_sersic`).
    background_rms : float or (N,) float array, e-/s
        Per-pixel rms of the background noise, one for all stamps or one per stamp.
    exposure_time_s : float, optional
        Effective exposure time for the source Poisson variance, s (None: background only).
    mask : (N, S, S) bool array, optional
        Pixels to leave out (True = ignore).
    n_params : int
        Free parameters of the model, taken from the good-pixel count for the degrees of freedom (at least 1).

    Returns
    -------
    (N,) float64 array
    """
    images = torch.as_tensor(np.asarray(images, dtype=np.float32))
    models = torch.as_tensor(models, dtype=torch.float32)
    rms = torch.as_tensor(np.broadcast_to(np.asarray(background_rms, dtype=np.float32), (len(images),)).copy())
    var = rms[:, None, None] ** 2
    if exposure_time_s is not None:
        var = var + torch.clamp(models, min=0.0) / float(exposure_time_s)
    good = torch.isfinite(images)
    if mask is not None:
        good &= ~torch.as_tensor(np.asarray(mask, dtype=bool))
    resid = torch.where(good, (torch.nan_to_num(images) - models) ** 2 / var, torch.zeros(()))
    dof = torch.clamp(good.sum(dim=(1, 2)) - n_params, min=1)
    return (resid.sum(dim=(1, 2)) / dof).numpy().astype(np.float64)
