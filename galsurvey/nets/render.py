"""A batched, vectorized Sérsic renderer in torch, for the CNN's model-consistency check.

``render_sersic`` draws PSF-convolved Sérsic models of many stamps at once, about the nearest
pixel centre, in two parts:

- the **core**, elliptical radius ``a <= a_core`` (``a_core`` = 3 px / q, at most 8 px): the
  light between :data:`CORE_SHELLS` elliptical shells is computed exactly from the Sérsic
  enclosed-flux function (the regularized incomplete gamma function) and placed on
  :data:`CORE_ANGLES` points of the shell's flux-median ellipse (each shell turned by the
  golden angle), which fall into the pixels that hold them. A cusp of any n and a core
  smaller than a pixel keep their exact flux, with no sample on the singular centre;
- the **rest**, ``a > a_core``: the profile at pixel centres, and over a box that holds the
  core's edge the mean of 4×4 sub-samples per pixel.

The FFT that convolves with the PSF (its own pixel response taken out to second order) also
moves the model by the sub-pixel remainder of its centre (phase ramp). Its agreement
with GalSim on bright, compact, high-n galaxies, where the old renderer (nested sub-pixel grids
and no exact core) lost up to 3% of the flux, is measured by
``benchmarks/bench_renderer.py`` (docs/benchmarks.md). ``chi2nu`` compares models with stamps.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import gamma, gammainc, gammaincinv

from ..psf_image import remove_pixel_response

__all__ = ["CORE_ANGLES", "CORE_SHELLS", "chi2nu", "render_sersic"]

#: Elliptical shells of the core and points per shell.
CORE_SHELLS, CORE_ANGLES = 64, 256
#: The core's elliptical radius is CORE_MINOR_PX / q pixels (its minor axis CORE_MINOR_PX), at most CORE_MAX_PX.
CORE_MINOR_PX, CORE_MAX_PX = 3.0, 8.0
#: The light within this elliptical radius (pixels) is a point at the centre convolved with the effective
#: (pixel-convolved) PSF, as a source much smaller than a pixel is.
POINT_PX = 0.5
#: Sub-samples per pixel side beyond the core within the refined box.
_SUB = 4
_GOLDEN_TURN = (np.sqrt(5.0) - 1.0) / 2.0  # of a full turn


def _grid(size: int, sub: int, start: float = 0.0) -> torch.Tensor:
    """Sub-pixel centre coordinates of ``size`` pixels starting at pixel ``start``, shape (size*sub,)."""
    return start + torch.arange(size * sub, dtype=torch.float32) / sub + (0.5 / sub - 0.5)


def _surface_brightness(x, y, params):
    """Sérsic surface brightness (flux per pixel²) at (B, Ny, Nx) positions, 0 within the core."""
    dx = x - params["x"][:, None, None]
    dy = y - params["y"][:, None, None]
    t = torch.deg2rad(params["pa"])[:, None, None]
    major = -dx * torch.sin(t) + dy * torch.cos(t)  # along the PA (from +y, counter-clockwise)
    minor = dx * torch.cos(t) + dy * torch.sin(t)
    r = torch.sqrt(major**2 + (minor / params["q"][:, None, None]) ** 2 + 1e-12)
    n = params["n"][:, None, None]
    b = params["b"][:, None, None]
    value = params["i_e"][:, None, None] * torch.exp(-b * ((r / params["re"][:, None, None]) ** (1.0 / n) - 1.0))
    return torch.where(r > params["core"][:, None, None], value, torch.zeros(()))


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


def _core_points(x, y, flux, re, n, q, pa_deg, b, core):
    """The core's light as points: (B, K·M) x, y (0-based pixels) and flux of each point."""
    k = np.arange(CORE_SHELLS + 1) / CORE_SHELLS
    edges = POINT_PX + (core[:, None] - POINT_PX) * k[None, :] ** 2  # denser towards the centre
    enclosed = gammainc(2 * n[:, None], b[:, None] * (edges / re[:, None]) ** (1 / n[:, None]))
    shell_flux = flux[:, None] * np.diff(enclosed, axis=1)  # exact, (B, K)
    middle = np.clip((enclosed[:, :-1] + enclosed[:, 1:]) / 2, 1e-300, None)
    with np.errstate(over="ignore", invalid="ignore"):  # shells beyond all the light: no flux, any radius
        a = re[:, None] * (gammaincinv(2 * n[:, None], middle) / b[:, None]) ** n[:, None]  # flux-median radius
    a = np.where(np.isfinite(a), np.clip(a, edges[:, :-1], edges[:, 1:]), edges[:, :-1])
    turn = (np.arange(CORE_ANGLES)[None, :] + 0.5) / CORE_ANGLES + _GOLDEN_TURN * np.arange(CORE_SHELLS)[:, None]
    theta = 2 * np.pi * turn  # (K, M): the parametric angle, in which a shell's light is uniform
    major = a[:, :, None] * np.cos(theta)[None]
    minor = q[:, None, None] * a[:, :, None] * np.sin(theta)[None]
    t = np.radians(pa_deg)[:, None, None]
    px = x[:, None, None] - major * np.sin(t) + minor * np.cos(t)  # PA from +y, counter-clockwise
    py = y[:, None, None] + major * np.cos(t) + minor * np.sin(t)
    w = np.broadcast_to((shell_flux / CORE_ANGLES)[:, :, None], px.shape)
    return px.reshape(len(x), -1), py.reshape(len(x), -1), w.reshape(len(x), -1)


def _add_points(model: torch.Tensor, px, py, w) -> None:
    """Add each point's flux to the pixel that holds it (pixel i spans [i - 0.5, i + 0.5)), in place."""
    batch, size = model.shape[0], model.shape[-1]
    ix, iy = np.floor(px + 0.5).astype(np.int64), np.floor(py + 0.5).astype(np.int64)
    inside = (ix >= 0) & (ix < size) & (iy >= 0) & (iy < size)
    flat = (np.arange(batch)[:, None] * size * size + iy * size + ix)[inside]
    model.view(-1).index_add_(0, torch.from_numpy(flat), torch.from_numpy(w[inside].astype(np.float32)))


def render_sersic(*, x, y, flux, re_px, n, q, pa_deg, psf: np.ndarray, size: int = 128) -> torch.Tensor:
    """PSF-convolved Sérsic models, (B, size, size) float32 in the units of ``flux`` per pixel.

    Parameters are 1-D arrays of length B in our conventions: centre ``x, y`` (0-based
    pixels), total ``flux``, semi-major ``re_px`` (pixels), ``n``, ``q``, ``pa_deg`` (from +y).
    """
    n_np = np.clip(np.asarray(n, dtype=np.float64), 0.2, 10.0)
    q_np = np.clip(np.asarray(q, dtype=np.float64), 0.02, 1.0)
    re_np = np.clip(np.asarray(re_px, dtype=np.float64), 0.05, 1e4)
    flux_np = np.asarray(flux, dtype=np.float64)
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    pa_np = np.asarray(pa_deg, dtype=np.float64)
    b = gammaincinv(2.0 * n_np, 0.5)
    i_e = flux_np / (2 * np.pi * q_np * re_np**2 * n_np * np.exp(b) * b ** (-2 * n_np) * gamma(2 * n_np))
    core = np.minimum(CORE_MINOR_PX / q_np, CORE_MAX_PX)
    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731
    # Render about the nearest pixel centre (a galaxy smaller than a pixel keeps its light symmetric about
    # the pixel grid), then move by the sub-pixel remainder with a phase ramp in the FFT of the PSF convolution.
    x_int, y_int = np.round(x), np.round(y)
    params = {"x": as_t(x_int), "y": as_t(y_int), "re": as_t(re_np), "n": as_t(n_np), "q": as_t(q_np),
              "pa": as_t(pa_np), "b": as_t(b), "i_e": as_t(i_e), "core": as_t(core)}

    g = _grid(size, 1)
    model = _surface_brightness(g[None, None, :], g[None, :, None], params)
    box = min(size, 2 * int(np.ceil(CORE_MAX_PX)) + 3)  # holds every core's edge, sub-sampled
    _refine(model, params, box, _SUB, size)
    _add_points(model, *_core_points(x_int, y_int, flux_np, re_np, n_np, q_np, pa_np, b, core))
    point = np.zeros((len(x), size, size), np.float32)
    inside = (x_int >= 0) & (x_int < size) & (y_int >= 0) & (y_int < size)
    rows = np.flatnonzero(inside)
    point[rows, y_int[rows].astype(int), x_int[rows].astype(int)] = (
        flux_np * gammainc(2 * n_np, b * (POINT_PX / re_np) ** (1 / n_np)))[rows]
    psf_opt = torch.as_tensor(remove_pixel_response(psf).astype(np.float32))
    psf_eff = torch.as_tensor((np.asarray(psf, np.float64) / np.sum(psf)).astype(np.float32))
    return _convolve([(model, psf_opt), (torch.from_numpy(point), psf_eff)], shift=(as_t(x - x_int), as_t(y - y_int)))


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


def _convolve(pairs, shift=None) -> torch.Tensor:
    """'same' convolution by FFT (zero padding): the sum of each (B, S, S) image convolved with its (P, P) odd
    kernel, for ``pairs`` of (images, kernel) with kernels of one size, optionally shifted by (dx, dy) pixels
    per image (each a (B,) tensor). The spectra are summed, so one inverse FFT serves all pairs."""
    size, p = pairs[0][0].shape[-1], pairs[0][1].shape[-1]
    length = _fft_length(size + p - 1)
    spectrum = sum(torch.fft.rfft2(images, s=(length, length)) * torch.fft.rfft2(psf, s=(length, length))
                   for images, psf in pairs)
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
