"""The models on stamps that galsurvey's simulator did not make (issue 12: judged on data not our own).

    python benchmarks/independent_stamps.py make DATA [--n 500]          # 12 sets: 4 depths x 3 PSFs
    python benchmarks/independent_stamps.py measure DATA survey           # galsurvey measure, the default models
    python benchmarks/independent_stamps.py measure DATA two-model --model sersic --no-refine --force-domain
    python benchmarks/independent_stamps.py measure DATA survey-norefine --no-refine  # the PSF judged on a sample
    python benchmarks/independent_stamps.py report DATA survey survey:ref two-model -o docs/results/independent

Each set is what a user with other software would hand to ``galsurvey measure``: a plain FITS cube of 128 x 128
stamps in e-/s (``PIXSCALE``, ``PHOTZP``, ``EXPTIME`` in the header, no noise map: galsurvey estimates each
stamp's noise from its source-free pixels), a PSF FITS image and a truth table in galsurvey's conventions.
Nothing of galsurvey's simulator is used: the galaxies are astropy's ``Sersic2D`` (``r_eff`` semi-major,
``ellip`` = 1 - q, ``theta`` from +x), evaluated on a grid 5 times finer than the pixels (25 times in the
central pixels), convolved there with the PSF and summed into pixels; the PSFs are analytic shapes that are not
galsurvey's optical model (a Moffat of beta = 2.5 at 0.16'', an Airy disk of a 2.4 m mirror at 1.6 um blurred
by a Gaussian, a core + halo pair of Gaussians at 0.22''); the noise is white noise smoothed by a
[1/4, 1/2, 1/4] kernel along each axis (correlated like a drizzled image, not with galsurvey's kernel) scaled to
0.5, 1, 2 and 3 x the CANDELS-Wide rms, plus the galaxy's own Poisson noise at EXPTIME. Sources sit uniformly
within +-0.5 px of the stamp's centre pixel (64, 64). The priors are those of the training (mag 18-23, re
0.03-1.9'' log-uniform, n 0.3-6.2, q 0.2-0.8, any PA), so that issue 12's targets apply to every cell.
Not a test.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

GALSURVEY = (sys.executable, "-m", "galsurvey.cli")
NOISE = (0.5, 1.0, 2.0, 3.0)
PSFS = ("moffat", "airy", "halo")
SIZE = 128
CENTRE = SIZE // 2
OVER = 5  # odd: the central sub-pixel of a pixel lies on its centre
CORE_OVER = 25  # the central pixels, where a compact cusp changes faster than the 5x grid
CUSP_PX = 0.3  # elliptical radius (pixels) within which the analytic flux replaces the grid
MARGIN = 24  # rendered beyond the stamp, so that the PSF brings the light from outside in
PSF_SIZE = 41
PIXEL_SCALE = 0.06
ZERO_POINT = 25.9463  # F160W, AB
EXPTIME = 3000.0
WIDE_RMS = 0.004642  # e-/s per pixel, CANDELS-Wide (galsurvey's default noise)


def _set_name(noise: float, psf: str) -> str:
    return f"noise{noise:g}_{psf}"


# --- PSFs ------------------------------------------------------------------------------------------------

def psf_fine(kind: str) -> np.ndarray:
    """The PSF on the fine grid (``OVER`` sub-pixels per pixel, odd size, centred), sum 1."""
    from astropy.convolution import Gaussian2DKernel, convolve_fft
    from astropy.modeling import models

    half = PSF_SIZE * OVER // 2
    y, x = np.mgrid[-half:half + 1, -half:half + 1] / OVER * PIXEL_SCALE  # arcsec from the centre
    if kind == "moffat":  # beta 2.5 (training's Moffats have beta 3), FWHM 0.145'' before the pixel
        beta, fwhm = 2.5, 0.145
        gamma = fwhm / (2 * np.sqrt(2 ** (1 / beta) - 1))
        img = models.Moffat2D(1, 0, 0, gamma, beta)(x, y)
    elif kind == "airy":  # a 2.4 m mirror at 1.6 um (first dark ring 1.22 lambda/D), blurred by 0.1'' jitter
        radius = 1.22 * 1.6e-6 / 2.4 * 206265
        img = models.AiryDisk2D(1, 0, 0, radius)(x, y)
        img = convolve_fft(img, Gaussian2DKernel(0.1 / 2.3548 / PIXEL_SCALE * OVER), normalize_kernel=True)
    elif kind == "halo":  # a core of FWHM 0.21'' and 25% of the light in a halo of 0.5''
        core, halo = (models.Gaussian2D(1, 0, 0, s, s)(x, y) for s in (0.21 / 2.3548, 0.5 / 2.3548))
        img = 0.75 * core / core.sum() + 0.25 * halo / halo.sum()
    else:
        raise ValueError(kind)
    return img / img.sum()


def psf_pixels(fine: np.ndarray) -> np.ndarray:
    """The effective PSF image galsurvey takes: the fine PSF summed into pixels (pixel-convolved), sum 1."""
    return _bin(fine) / fine.sum()


def _bin(fine: np.ndarray) -> np.ndarray:
    n = fine.shape[0] // OVER
    return fine.reshape(n, OVER, n, OVER).sum(axis=(1, 3))


# --- galaxies --------------------------------------------------------------------------------------------

def sersic_fine(flux: float, re_px: float, n: float, q: float, theta: float, x0: float, y0: float,
                width: int) -> np.ndarray:
    """A Sérsic profile of total (untruncated) ``flux`` on the fine grid of a ``width`` x ``width``-pixel square:
    each sub-pixel holds its flux. ``re_px`` semi-major, ``theta`` radians counter-clockwise from +x,
    ``(x0, y0)`` 0-based pixels of the square, within half a pixel of its centre pixel ``width // 2``.

    A sub-pixel's flux is its surface brightness at its centre times its area, over the central 3 x 3 pixels
    the sum of CORE_OVER² such points per pixel; within the elliptical radius ``CUSP_PX`` of the centre, where
    a compact high-n cusp defeats any grid, the analytic flux of that ellipse is put on the sub-pixels around
    the centre instead (split bilinearly)."""
    from astropy.modeling import models
    from scipy.special import gamma, gammainc, gammaincinv

    b = gammaincinv(2 * n, 0.5)
    surface = flux / (2 * np.pi * q * re_px**2 * n * np.exp(b) * gamma(2 * n) / b ** (2 * n))  # at r_eff
    profile = models.Sersic2D(surface, re_px, n, x0, y0, 1 - q, theta)

    def sampled(x, y):  # the profile at points, 0 within the cusp's ellipse
        u = (x - x0) * np.cos(theta) + (y - y0) * np.sin(theta)
        v = (y - y0) * np.cos(theta) - (x - x0) * np.sin(theta)
        return np.where(np.hypot(u, v / q) < CUSP_PX, 0.0, profile(x, y))

    c = (np.arange(width * OVER) + 0.5) / OVER - 0.5  # sub-pixel centres, pixels
    img = profile(*np.meshgrid(c, c)) / OVER**2
    sub, centre = CORE_OVER // OVER, width // 2
    lo = (centre - 1) * OVER
    f = (np.arange(3 * CORE_OVER) + 0.5) / CORE_OVER - 0.5 + centre - 1
    core = sampled(*np.meshgrid(f, f)) / CORE_OVER**2
    img[lo:lo + 3 * OVER, lo:lo + 3 * OVER] = core.reshape(3 * OVER, sub, 3 * OVER, sub).sum(axis=(1, 3))
    cusp = flux * gammainc(2 * n, b * (CUSP_PX / re_px) ** (1 / n))
    fx, fy = (x0 + 0.5) * OVER - 0.5, (y0 + 0.5) * OVER - 0.5  # fine-grid index of the centre
    ix, iy = int(np.floor(fx)), int(np.floor(fy))
    wx, wy = fx - ix, fy - iy
    img[iy:iy + 2, ix:ix + 2] += cusp * np.outer([1 - wy, wy], [1 - wx, wx])
    return img


class _Blur:
    """Convolution with one fine-grid PSF, its transform kept per grid size."""

    def __init__(self, psf_kind: str):
        self.psf = psf_fine(psf_kind)
        self._transforms = {}

    def pixels(self, fine: np.ndarray) -> np.ndarray:
        """The fine image convolved with the PSF and summed into pixels."""
        from scipy import fft

        width, k = fine.shape[0], self.psf.shape[0]
        if width not in self._transforms:
            shape = (fft.next_fast_len(width + k - 1),) * 2
            self._transforms[width] = shape, fft.rfft2(self.psf, shape)
        shape, psf_ft = self._transforms[width]
        crop = slice(k // 2, k // 2 + width)  # the "same" part of the full convolution
        return _bin(fft.irfft2(fft.rfft2(fine, shape) * psf_ft, shape)[crop, crop])


def galaxy_model(row: dict, blur: _Blur, width: int, x0: float, y0: float) -> np.ndarray:
    """The PSF-convolved galaxy of a truth row on a ``width``-pixel square, centred at ``(x0, y0)`` of it."""
    fine = sersic_fine(row["flux"], row["re"] / PIXEL_SCALE, row["n"], row["q"], np.deg2rad(row["pa"] + 90.0),
                       x0, y0, width)
    return blur.pixels(fine)


def correlated_noise(shape: tuple[int, int], rms: float, rng: np.random.Generator) -> np.ndarray:
    """White noise smoothed by [1/4, 1/2, 1/4] along each axis, scaled to ``rms`` per pixel."""
    kernel = np.array([0.25, 0.5, 0.25])
    white = rng.normal(size=(shape[0] + 2, shape[1] + 2))
    smooth = kernel[0] * white[:-2] + kernel[1] * white[1:-1] + kernel[2] * white[2:]
    smooth = kernel[0] * smooth[:, :-2] + kernel[1] * smooth[:, 1:-1] + kernel[2] * smooth[:, 2:]
    return rms * smooth / np.sqrt(np.sum(np.outer(kernel, kernel) ** 2))


def single_sersic(row: dict) -> list[dict]:
    """The components of a single-Sérsic truth row: itself."""
    return [row]


def _render_chunk(args) -> np.ndarray:
    """The noisy stamps of one chunk of a set's truth rows, each the sum of its ``components`` (centred on the
    row's ``x, y``)."""
    rows, psf_kind, noise_factor, seed, components = args
    rng = np.random.default_rng(seed)
    blur = _Blur(psf_kind)
    stamps = np.empty((len(rows), SIZE, SIZE), np.float32)
    inner = slice(MARGIN, MARGIN + SIZE)
    for i, row in enumerate(rows):
        model = sum(galaxy_model(c, blur, SIZE + 2 * MARGIN, row["x"] + MARGIN, row["y"] + MARGIN)
                    for c in components(row))[inner, inner]
        background = correlated_noise(model.shape, noise_factor * WIDE_RMS, rng)
        stamps[i] = model + background + rng.normal(size=model.shape) * np.sqrt(np.clip(model, 0, None) / EXPTIME)
    return stamps


def write_set(out: Path, truth: pd.DataFrame, psf: str, noise: float, seed: int, workers: int,
              components=single_sersic) -> np.ndarray:
    """Render a set's stamps (chunks of 50 in ``workers`` processes, chunk c seeded ``seed + c``) and write
    ``OUT/stamps.fits``, ``psf.fits`` and ``truth.parquet``; returns the PSF image."""
    from astropy.io import fits

    out.mkdir(parents=True, exist_ok=True)
    rows = truth.to_dict("records")
    chunks = [(rows[i:i + 50], psf, noise, seed + i // 50, components) for i in range(0, len(rows), 50)]
    with ProcessPoolExecutor(workers) as pool:
        stamps = np.concatenate(list(pool.map(_render_chunk, chunks)))
    psf_image = psf_pixels(psf_fine(psf))
    header = fits.Header({"PIXSCALE": PIXEL_SCALE, "PHOTZP": ZERO_POINT, "EXPTIME": EXPTIME, "BUNIT": "ELECTRONS/S"})
    fits.PrimaryHDU(psf_image.astype(np.float32)).writeto(out / "psf.fits", overwrite=True)
    truth.to_parquet(out / "truth.parquet", index=False)
    fits.PrimaryHDU(stamps, header=header).writeto(out / "stamps.fits", overwrite=True)
    return psf_image


def draw_truth(n: int, rng: np.random.Generator) -> pd.DataFrame:
    """Single Sérsics drawn from the training priors, in galsurvey's conventions (docs/conventions.md)."""
    mag = rng.uniform(18.0, 23.0, n)
    return pd.DataFrame({
        "stamp_index": np.arange(n), "model": "sersic", "mag": mag, "flux": 10 ** (-0.4 * (mag - ZERO_POINT)),
        "re": np.exp(rng.uniform(np.log(0.03), np.log(1.9), n)), "n": rng.uniform(0.3, 6.2, n),
        "q": rng.uniform(0.2, 0.8, n), "pa": rng.uniform(0.0, 180.0, n),
        "x": CENTRE + rng.uniform(-0.5, 0.5, n), "y": CENTRE + rng.uniform(-0.5, 0.5, n)})


def make(data: Path, n: int, seed: int, workers: int) -> None:
    """Write every set: ``DATA/<set>/stamps.fits``, ``psf.fits`` and ``truth.parquet``."""
    from galsurvey.psf_image import psf_fwhm_arcsec

    for k, (noise, psf) in enumerate((f, p) for p in PSFS for f in NOISE):
        out = data / _set_name(noise, psf)
        if (out / "stamps.fits").exists():
            continue
        truth = draw_truth(n, np.random.default_rng(seed + k))
        truth["background_rms"] = noise * WIDE_RMS
        psf_image = write_set(out, truth, psf, noise, seed * 1000 + k * 100, workers)
        print(f"{out}: {n} stamps, PSF FWHM {psf_fwhm_arcsec(psf_image, PIXEL_SCALE):.3f}'' (galsurvey's "
              f"measure of it), noise {noise:g} x Wide", flush=True)


def flux_check(re_arcsec: float, n: float, radius_px: float = 60.0) -> float:
    """The fine grid's flux within ``radius_px`` of a round galaxy's centre over the analytic flux there."""
    from scipy.special import gammainc, gammaincinv

    width = SIZE + 2 * MARGIN
    fine = sersic_fine(1.0, re_arcsec / PIXEL_SCALE, n, 1.0, 0.0, width // 2, width // 2, width)
    c = (np.arange(fine.shape[0]) + 0.5) / OVER - 0.5 - width // 2
    inside = np.hypot(*np.meshgrid(c, c)) < radius_px
    b = gammaincinv(2 * n, 0.5)
    return float(fine[inside].sum() / gammainc(2 * n, b * (radius_px * PIXEL_SCALE / re_arcsec) ** (1 / n)))


# --- measure and report ----------------------------------------------------------------------------------

def measure(data: Path, label: str, options: list[str], names=None) -> None:
    """``galsurvey measure`` of every set (or those ``names``) with ``options``, into
    ``DATA/<set>.<label>.parquet``."""
    for name in names or [_set_name(f, p) for p in PSFS for f in NOISE]:
        out = data / f"{name}.{label}.parquet"
        if out.exists() or not (data / name / "stamps.fits").exists():
            continue
        cmd = [*GALSURVEY, "measure", str(data / name / "stamps.fits"), "--psf", str(data / name / "psf.fits"),
               "-o", str(out), "--quiet", *options]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)


def report(data: Path, labels: list[str], out: Path) -> None:
    """Per label and set: bias, σ68, outliers and ±1σ coverage per magnitude bin (``conditions_sweep``'s
    statistics), and the noise galsurvey estimated against the truth; ``independent.json`` and ``.md``."""
    from conditions_sweep import parameter_stats

    from galsurvey.evaluate.metrics import SERSIC_EVALUATED
    from galsurvey.io.catalog import CnnFlag

    result = {}
    for label in labels:
        stem, _, method = label.partition(":")
        result[label] = {}
        for noise, psf in ((f, p) for p in PSFS for f in NOISE):
            name = _set_name(noise, psf)
            path = data / f"{name}.{stem}.parquet"
            if not path.exists():
                continue
            merged = pd.read_parquet(path).merge(pd.read_parquet(data / name / "truth.parquet"), on="stamp_index",
                                                 suffixes=("", "_true"))
            entry = {"noise_factor": noise, "psf": psf, "n": int(len(merged)),
                     "sersic": parameter_stats(merged, SERSIC_EVALUATED, method=method or "cnn")}
            if "cnn_flags" in merged:
                entry["flagged"] = float(np.mean((merged["cnn_flags"] & int(CnnFlag.DOMAIN)) != 0))
            rms_col = next((c for c in ("background_rms", "noise_rms") if c in merged), None)
            if rms_col:
                entry["rms_estimated_over_true"] = float(np.median(merged[rms_col] / merged["background_rms_true"]))
            result[label][name] = entry
    out.mkdir(parents=True, exist_ok=True)
    (out / "independent.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "independent.md").write_text(markdown(result))
    print(f"wrote {out / 'independent.json'} and {out / 'independent.md'}")


def stat_cells(stats: dict, params=("mag", "re", "n", "q")) -> list[str]:
    """Table cells of ``conditions_sweep.parameter_stats``' 18-23 mag entries: bias, σ68 and ±1σ coverage, each
    over ``params``."""
    return [" / ".join(f"{stats[p]['all'][key]:{fmt}}" for p in params)
            for key, fmt in (("bias", "+.3f"), ("dispersion", ".3f"), ("coverage", ".2f"))]


def markdown(result: dict) -> str:
    params = ("mag", "re", "n", "q")
    header = ("set", "N", "bias mag / re / n / q", "σ68", "coverage", "worst-bin abs(bias)", "flagged",
              "rms est. / true")
    lines = ["# The models on stamps not made by galsurvey's simulator", "",
             "`benchmarks/independent_stamps.py` (its docstring says how the stamps are made). Per set, 18-23 mag:",
             "bias (median error; re and n relative), σ68 and ±1σ coverage of mag / re / n / q, the worst 1-mag bin's",
             "|bias|, the share of the stamps flagged outside the training domain (`cnn_flags` 8) and the median",
             "of the noise galsurvey estimated from each stamp over the true rms.", ""]
    for label, sets in result.items():
        lines += [f"## {label}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for name, e in sets.items():
            s = e["sersic"]
            worst = [max(abs(s[p][b]["bias"]) for b in s[p] if b != "all" and np.isfinite(s[p][b]["bias"]))
                     for p in params]
            cells = [name, str(e["n"]), *stat_cells(s), " / ".join(f"{w:.3f}" for w in worst),
                     f"{e.get('flagged', np.nan):.2f}",
                     f"{e.get('rms_estimated_over_true', np.nan):.3f}"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("make")
    p.add_argument("data", type=Path)
    p.add_argument("--n", type=int, default=500)
    p.add_argument("--seed", type=int, default=1300)
    p.add_argument("--workers", type=int, default=2)
    p = sub.add_parser("measure")
    p.add_argument("data", type=Path)
    p.add_argument("label")
    p = sub.add_parser("report")
    p.add_argument("data", type=Path)
    p.add_argument("labels", nargs="+")
    p.add_argument("-o", "--out", type=Path, required=True)
    args, rest = parser.parse_known_args(argv)
    if args.command == "make":
        for re, n in ((0.03, 6.2), (0.05, 4.0), (0.3, 1.0), (1.9, 6.2)):
            print(f"flux within 60 px, rendered / analytic, re {re}'', n {n}: {flux_check(re, n):.4f}", flush=True)
        make(args.data, args.n, args.seed, args.workers)
    elif args.command == "measure":
        measure(args.data, args.label, rest)
    else:
        report(args.data, args.labels, args.out)


if __name__ == "__main__":
    main()
