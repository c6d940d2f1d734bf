"""The Sérsic renderer: PSF-convolved models drawn in Fourier space, with their derivatives, in batches.

A Sérsic of semi-major half-light radius ``re``, axis ratio ``q`` and position angle ``t``
has the Fourier transform ``F · S_n(k_ell · re)``, where ``S_n`` is the transform of the
circular unit-flux profile of unit half-light radius (a function of one variable for each
n) and ``k_ell = sqrt(k_major² + q² k_minor²)`` with the wavevector's components along the
major and minor axes. :class:`SersicTransform` holds ``S_n`` tabulated from GalSim's own
Hankel transforms (the simulator's profiles, untruncated) on a grid of ``ln n`` × ``ln(k re)``
(shipped beside this module) and interpolates it with Catmull-Rom cubics, whose derivatives
are exact and cheap.

The image of a galaxy is then the inverse DFT of ``F · S_n(k_ell re) · P(k) · exp(-i k·x0)``,
``P`` the DFT of the effective (pixel-convolved) PSF image: the cusp of a high-n profile
and a core smaller than a pixel need no sub-sampling, because the transform is exact and
the PSF band-limits the product (F160W is well sampled). Against GalSim's own stamps of
bright, compact, high-n galaxies the difference adds at most 0.014 to χ²ν at the
CANDELS-Wide noise (``benchmarks/bench_renderer.py``, docs/benchmarks.md). The derivatives
with respect to all seven parameters are products in the same space — no finite
differences — which is what makes the batched fit of :mod:`galsurvey.refine` cheap.

The model lives on a periodic grid larger than the image (1.5 times by default; the refined
fit chooses 1.5 to 3 times, as the galaxy's wings require), so that light beyond the grid
wraps into the padding, not into the image. :func:`render_sersic` draws models for
``cnn_chi2nu``, :func:`model_spectra` gives the spectra and derivatives to the refined fit (built
from :func:`profile_factors`, a component's real profile and its shape derivatives, and
:func:`centred_spectra`, which applies the flux, centre and PSF: a model of several components
sharing one centre, such as a bulge + disk, combines their profiles before that product), and
:func:`chi2nu` compares models with stamps.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

__all__ = ["N_RANGE", "PARAMETERS", "TABLE_PATH", "SersicTransform", "centred_spectra", "chi2nu", "corner_images",
           "fft_length",
           "grid_length", "model_spectra", "profile_factors", "psf_spectrum", "render_sersic", "sersic_transform",
           "tabulate"]

#: Sérsic indices GalSim can transform (and the simulator draws).
N_RANGE = (0.3, 6.2)
#: Table nodes: ln n and ln(k re), k in radians per unit of re.
_N_NODES, _U_NODES = 97, 640
_U_RANGE = (np.log(1e-4), np.log(2e3))
#: Parameters of :func:`model_spectra`, in the order of the derivative axis.
PARAMETERS = ("ln_flux", "x", "y", "ln_re", "ln_n", "q", "pa")
#: b₁ of the exponential (n = 1): its half-light radius over its scale length.
_B_EXPONENTIAL = 1.6783469900166612  # scipy.special.gammaincinv(2, 0.5)


def _position(value: torch.Tensor, start: float, step: float, nodes: int):
    """Index of the node below ``value`` (leaving room for the 4-point stencil; a whole float) and the fraction
    beyond it."""
    t = (value - start).div_(step).clamp_(0.0, nodes - 1.0 - 1e-6)
    i = torch.floor(t).clamp_(1, nodes - 3)
    return i, t.sub_(i)


#: The shipped table (``python -m galsurvey.nets.render`` rewrites it from GalSim).
TABLE_PATH = Path(__file__).with_name("sersic_transform.npz")


def tabulate(ln_n: np.ndarray, ln_u: np.ndarray) -> np.ndarray:
    """``S_n(u)`` from GalSim's ``Sersic.kValue`` at the nodes ``ln_n`` × ``ln_u``: (len(ln_n), len(ln_u))."""
    import galsim

    table = np.empty((len(ln_n), len(ln_u)))
    for j, value in enumerate(ln_n):
        profile = galsim.Sersic(n=float(np.clip(np.exp(value), *N_RANGE)), half_light_radius=1.0)
        table[j] = [profile.kValue(float(k), 0.0).real for k in np.exp(ln_u)]
    return table


def table_nodes() -> tuple[np.ndarray, np.ndarray]:
    """The table's nodes: ``ln n`` and ``ln u``."""
    return np.linspace(np.log(N_RANGE[0]), np.log(N_RANGE[1]), _N_NODES), np.linspace(*_U_RANGE, _U_NODES)


class SersicTransform:
    """``S_n(u)``, the Fourier transform of the unit-flux, unit-half-light-radius circular Sérsic.

    Use :func:`sersic_transform` (one per process): the table ships with galsurvey
    (:data:`TABLE_PATH`, made by :func:`tabulate`; a test checks it against GalSim).
    """

    def __init__(self, path: Path = TABLE_PATH):
        self.ln_n, self.ln_u = table_nodes()
        with np.load(path) as stored:
            if not (np.allclose(stored["ln_n"], self.ln_n) and np.allclose(stored["ln_u"], self.ln_u)):
                raise RuntimeError(f"{path} was made for other nodes; rebuild it: python -m galsurvey.nets.render")
            self.table = torch.as_tensor(stored["table"], dtype=torch.float32)
        self._n_step = float(self.ln_n[1] - self.ln_n[0])
        self._u_step = float(self.ln_u[1] - self.ln_u[0])

    def rows(self, ln_n: torch.Tensor, derivatives: bool = True):
        """Per galaxy, the table interpolated to its n (and its derivative in ln n): (B, U) tensors."""
        i, f = _position(ln_n, float(self.ln_n[0]), self._n_step, _N_NODES)
        block = self.table[i.long()[:, None] + torch.arange(-1, 3)]  # (B, 4, U)
        row, row_df = _cubic(block.unbind(1), f[:, None], derivatives)
        return row, row_df / self._n_step if derivatives else None

    def __call__(self, ln_n: torch.Tensor, ln_u: torch.Tensor, derivatives: bool = True):
        """``S``, ``dS/d ln n`` and ``dS/d ln u`` (None without ``derivatives``) at (B, ...) points ``ln_u`` of
        galaxies with (B,) ``ln_n``."""
        row, row_dn = self.rows(ln_n, derivatives)
        i, f = _position(ln_u.reshape(len(ln_n), -1), float(self.ln_u[0]), self._u_step, _U_NODES)
        # Below the table the transform is 1 and flat (k re < 1e-4); beyond it, ~0 after any PSF.
        # Each galaxy's cubics are set up once per interval of its row, then looked up per point.
        at = (i.to(torch.int32) + _interval_offsets(len(row))).ravel()
        s, s_df = _cubic_at(_cubics(row), at, f, derivatives)
        if not derivatives:
            return s.reshape(ln_u.shape), None, None
        s_dn, _ = _cubic_at(_cubics(row_dn), at, f, False)
        return s.reshape(ln_u.shape), s_dn.reshape(ln_u.shape), (s_df / self._u_step).reshape(ln_u.shape)


def _catmull_rom(p0, p1, p2, p3):
    """The Catmull-Rom cubic through four equally spaced taps: ``p1`` and the coefficients ``a, b, c`` of
    ``p1 + f (a + f (b + f c)) / 2``."""
    return p1, p2 - p0, 2 * p0 - 5 * p1 + 4 * p2 - p3, 3 * (p1 - p2) + p3 - p0


def _cubic(taps, f, derivative: bool):
    """The Catmull-Rom cubic through four equally spaced ``taps`` at fraction ``f`` beyond the second, and its
    derivative in ``f`` (None without ``derivative``), in Horner form (no stacked weights: big grids)."""
    return _horner(*_catmull_rom(*taps), f, derivative)


def _horner(p1, a, b, c, f, derivative: bool):
    value = p1 + 0.5 * f * (a + f * (b + f * c))
    return value, (0.5 * a + f * (b + 1.5 * f * c)) if derivative else None


def _horner_into(p1, a, b, c, f, derivative: bool):
    """:func:`_horner` (the same operations, so the same numbers) computed in ``c``, which it overwrites: fewer big
    temporaries. In place, the value keeps ``c``'s dtype: for cubics of ``f``'s dtype (:func:`_cubic_at`'s, when
    ``ln_n`` and ``ln_u`` share one), not for the float32 table's taps that :func:`_horner` promotes to a float64
    ``f``."""
    slope = (0.5 * a + f * (b + 1.5 * f * c)) if derivative else None
    value = c.mul_(f).add_(b).mul_(f).add_(a).mul_(0.5 * f).add_(p1)
    return value, slope


def _cubics(rows: torch.Tensor) -> list[torch.Tensor]:
    """The cubics of the intervals of (B, U) ``rows`` starting at nodes 1 … U - 3: four flat (B (U - 3),) tensors
    (``p1, a, b, c`` of :func:`_catmull_rom`), interval ``j`` of galaxy ``g`` at ``g (U - 3) + j - 1``."""
    return [v.reshape(-1) for v in _catmull_rom(rows[:, :-3], rows[:, 1:-2], rows[:, 2:-1], rows[:, 3:])]


def _cubic_at(cubics: list[torch.Tensor], at: torch.Tensor, f: torch.Tensor, derivative: bool):
    """:func:`_cubic` at fractions ``f`` of the intervals ``at`` (flat indices into :func:`_cubics`): the same
    arithmetic on the same numbers, the taps' combinations made once per interval instead of once per point."""
    p1, a, b, c = (torch.index_select(v, 0, at).reshape(f.shape) for v in cubics)
    return _horner_into(p1, a, b, c, f, derivative)


@lru_cache(maxsize=8)
def _interval_offsets(count: int) -> torch.Tensor:
    """(count, 1) int32: added to a node index ``i`` of galaxy ``g``, its interval's place in :func:`_cubics`."""
    return (torch.arange(count, dtype=torch.int32) * (_U_NODES - 3) - 1)[:, None]


@lru_cache(maxsize=1)
def sersic_transform() -> SersicTransform:
    """The process's table (built on first use)."""
    return SersicTransform()


def psf_spectrum(psf: np.ndarray, length: int) -> torch.Tensor:
    """The rfft2 (length, length//2 + 1) of an odd (P, P) effective PSF image centred on the grid's origin, sum 1."""
    psf = np.asarray(psf, dtype=np.float64)
    psf = psf / psf.sum()
    c = psf.shape[-1] // 2
    grid = np.zeros((length, length))
    grid[:psf.shape[0], :psf.shape[1]] = psf
    grid = np.roll(grid, (-c, -c), axis=(0, 1))
    return torch.as_tensor(np.fft.rfft2(grid).astype(np.complex64))


@lru_cache(maxsize=8)
def _wavenumbers(length: int):
    """Angular wavenumbers (radians per pixel) of the rfft2 grid: kx (1, 1, L//2 + 1), ky (1, L, 1)."""
    kx = 2 * np.pi * torch.fft.rfftfreq(length)
    return kx[None, None, :], (2 * np.pi * torch.fft.fftfreq(length))[None, :, None]


def grid_length(size: int) -> int:
    """The periodic grid for stamps of ``size`` pixels: at least 1.5 × the stamp, a fast FFT length."""
    return fft_length(int(np.ceil(1.5 * size)))


def profile_factors(ln_re: torch.Tensor, ln_n: torch.Tensor | None, q: torch.Tensor, pa: torch.Tensor, length: int,
                    derivatives: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The Fourier-space profiles of unit-flux Sérsics on the grid, real, and their derivatives.

    Parameters
    ----------
    ln_re, q, pa : (B,) float tensors
        ``ln re`` (semi-major, pixels), axis ratio, PA (radians from +y, counter-clockwise).
    ln_n : (B,) float tensor or None
        ``ln n``; None for exponentials (n = 1, whose transform ``(1 + (k re / b₁)²)^(-3/2)`` is drawn
        analytically and has no n to derive by).
    length : int
        The grid ``L``.
    derivatives : bool

    Returns
    -------
    s : (B, L, L//2 + 1) tensor
        ``S_n(k_ell re)``: 1 at k = 0.
    ds : (B, 4, L, L//2 + 1) tensor (3 for exponentials) or None
        Its derivatives with respect to ``ln re``, ``ln n`` (not for exponentials), ``q`` and ``pa``.
    """
    ln_re, q, pa = (v[:, None, None] for v in (ln_re, q, pa))
    kx, ky = _wavenumbers(length)
    sin, cos = torch.sin(pa), torch.cos(pa)
    k_major = -kx * sin + ky * cos
    k_minor = kx * cos + ky * sin
    k2 = torch.square(k_major).add_((q * k_minor).square_())  # k_major² + (q k_minor)², fewer temporaries
    if ln_n is None:
        t = k2 * torch.exp(2 * ln_re) / _B_EXPONENTIAL**2  # (k_ell re / b1)^2
        s = (1 + t) ** -1.5
        s_du = -3 * t * s / (1 + t) if derivatives else None  # d S / d ln(k_ell re)
        s_dn = None
    else:
        ln_u = torch.clamp(k2, min=1e-30).log_().mul_(0.5).add_(ln_re)  # ln(k_ell re)
        s, s_dn, s_du = sersic_transform()(ln_n, ln_u, derivatives)
    if not derivatives:
        return s, None
    inv_k2 = torch.where(k2 > 0, 1.0 / torch.clamp(k2, min=1e-30), torch.zeros(()))
    shape = [s_du * (q * k_minor**2 * inv_k2), s_du * (-(1 - q**2) * k_major * k_minor * inv_k2)]
    return s, torch.stack([s_du, *([] if s_dn is None else [s_dn]), *shape], dim=1)


def centred_spectra(ln_flux: torch.Tensor, x: torch.Tensor, y: torch.Tensor, factors: torch.Tensor,
                    psf_hat: torch.Tensor, length: int, derivatives: bool = True) -> torch.Tensor:
    """Spectra of PSF-convolved models of total flux ``exp(ln_flux)`` centred at ``x, y``, from their real profiles.

    Parameters
    ----------
    ln_flux, x, y : (B,) float tensors
        ``ln flux`` and the centre (0-based pixels of the grid).
    factors : (B, C, L, L//2 + 1) real tensor
        The unit-flux profile (index 0, as :func:`profile_factors`' ``s``, or a sum of several) and any number of
        its derivatives.
    psf_hat, length
        As for :func:`model_spectra`.
    derivatives : bool
        Also the derivatives with respect to the centre.

    Returns
    -------
    (B, C + 2, L, L//2 + 1) complex tensor (``derivatives``) or (B, C, ...)
        The model, its derivatives with respect to ``x`` and ``y``, then ``factors[:, 1:]`` in the same units
        (their products with the centred, PSF-convolved flux); without ``derivatives``, ``factors`` products.
    """
    kx, ky = _wavenumbers(length)
    # exp(-i k·x0) as the product of two 1-D ramps, the flux folded into one of them.
    phase = torch.polar(torch.exp(ln_flux)[:, None, None], -kx * x[:, None, None]) * \
        torch.polar(torch.ones_like(y)[:, None, None], -ky * y[:, None, None])
    base = torch.view_as_real(phase * psf_hat)  # (B, L, K, 2): complex x real products in real arithmetic
    if not derivatives:
        return torch.view_as_complex((base[:, None] * factors[..., None]).contiguous())
    count, channels = factors.shape[:2]
    out = torch.empty((count, channels + 2, *base.shape[1:]), dtype=base.dtype)
    torch.mul(base, factors[:, 0, ..., None], out=out[:, 0])
    torch.mul(base[:, None], factors[:, 1:, ..., None], out=out[:, 3:])
    # d/dx0 = -i kx · model: (a + ib)(-i kx) = kx b - i kx a; likewise for y.
    re, im = out[:, 0, ..., 0], out[:, 0, ..., 1]
    for axis, k in ((1, kx[0]), (2, ky[0])):
        torch.mul(im, k, out=out[:, axis, ..., 0])
        torch.mul(re, -k, out=out[:, axis, ..., 1])
    return torch.view_as_complex(out)


def model_spectra(params: torch.Tensor, psf_hat: torch.Tensor, length: int, derivatives: bool = True
                  ) -> torch.Tensor:
    """Spectra of PSF-convolved Sérsic models and of their derivatives.

    Parameters
    ----------
    params : (B, 7) float tensor
        :data:`PARAMETERS`: ``ln flux`` (flux in the image's units), centre ``x, y`` (0-based pixels of the
        grid), ``ln re`` (semi-major, pixels), ``ln n``, ``q``, ``pa`` (radians from +y, counter-clockwise).
    psf_hat : (L, L//2 + 1) complex tensor
        From :func:`psf_spectrum`.
    length : int
        The grid ``L``.
    derivatives : bool
        Also the derivative spectra.

    Returns
    -------
    (B, 7, L, L//2 + 1) complex tensor (``derivatives``) or (B, 1, L, L//2 + 1)
        The model, then its derivatives with respect to ``x, y, ln re, ln n, q, pa`` (that with respect to
        ``ln flux`` is the model itself).
    """
    ln_flux, x, y, ln_re, ln_n, q, pa = params.unbind(1)
    s, ds = profile_factors(ln_re, ln_n, q, pa, length, derivatives)
    factors = s[:, None] if ds is None else torch.cat([s[:, None], ds], 1)
    return centred_spectra(ln_flux, x, y, factors, psf_hat, length, derivatives)


def render_sersic(*, x, y, flux, re_px, n, q, pa_deg, psf: np.ndarray, size: int = 128, length: int | None = None
                  ) -> torch.Tensor:
    """PSF-convolved Sérsic models, (B, size, size) float32 in the units of ``flux`` per pixel.

    Parameters are 1-D arrays of length B in our conventions: centre ``x, y`` (0-based
    pixels), total ``flux``, semi-major ``re_px`` (pixels, at least 0.05), ``n`` (clipped to
    :data:`N_RANGE`), ``q`` (clipped to 0.02-1), ``pa_deg`` (from +y); ``psf`` the effective PSF
    image; ``length`` the periodic grid (default :func:`grid_length` of ``size``).
    """
    length = length or grid_length(size)
    re_px = np.clip(np.asarray(re_px, float), 0.05, None)
    q = np.clip(np.asarray(q, float), 0.02, 1.0)
    theta = torch.as_tensor(np.stack([np.log(np.asarray(flux, float)), x, y, np.log(re_px),
                                      np.log(np.clip(n, *N_RANGE)), q, np.radians(pa_deg)], axis=1),
                            dtype=torch.float32)
    spectra = model_spectra(theta, psf_spectrum(psf, length), length, derivatives=False)[:, 0]
    return corner_images(spectra, length, size)


def corner_images(spectra: torch.Tensor, length: int, size: int) -> torch.Tensor:
    """Real (…, size, size) images of (…, L, L//2 + 1) spectra on the periodic grid: its corner that holds the
    stamp or window. irfft2's two passes, the second over those rows only: irfft2's numbers, less work."""
    rows = torch.fft.ifft(spectra, dim=-2)[..., :size, :]
    return torch.fft.irfft(rows, n=length, dim=-1)[..., :size]


@lru_cache(maxsize=256)
def fft_length(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (a fast FFT size; remembered, for it is asked per stamp)."""
    best = 1 << int(np.ceil(np.log2(n)))
    for a in range(int(np.log2(best)) + 1):
        for b in range(8):
            for c in range(6):
                m = 2**a * 3**b * 5**c
                if n <= m < best:
                    best = m
    return best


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
    exposure_time_s : float or (N,) float array, optional
        Effective exposure time for the source Poisson variance, s, one for all stamps or one per stamp (None:
        background only).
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
    var = _per_stamp(background_rms, len(images))[:, None, None] ** 2
    if exposure_time_s is not None:
        var = var + torch.clamp(models, min=0.0) / _per_stamp(exposure_time_s, len(images))[:, None, None]
    good = torch.isfinite(images)
    if mask is not None:
        good &= ~torch.as_tensor(np.asarray(mask, dtype=bool))
    resid = torch.where(good, (torch.nan_to_num(images) - models) ** 2 / var, torch.zeros(()))
    dof = torch.clamp(good.sum(dim=(1, 2)) - n_params, min=1)
    return (resid.sum(dim=(1, 2)) / dof).numpy().astype(np.float64)


def _per_stamp(value, n: int) -> torch.Tensor:
    """(n,) float32 tensor of a scalar or per-stamp array."""
    return torch.as_tensor(np.broadcast_to(np.asarray(value, dtype=np.float32), (n,)).copy())


if __name__ == "__main__":  # python -m galsurvey.nets.render: rebuild the shipped table (about 10 s)
    ln_n, ln_u = table_nodes()
    np.savez_compressed(TABLE_PATH, ln_n=ln_n, ln_u=ln_u, table=tabulate(ln_n, ln_u).astype(np.float32))
    print(f"wrote {TABLE_PATH}")
