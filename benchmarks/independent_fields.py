"""``galsurvey run`` on mosaics that galsurvey's simulator did not make: neighbours, detection and centring too.

    python benchmarks/independent_fields.py make DATA [--size 2048]    # a field per PSF (Moffat, Airy, core + halo)
    python benchmarks/independent_fields.py run DATA                   # galsurvey run, the defaults, no noise map
    python benchmarks/independent_fields.py report DATA -o docs/results/independent

Each field is a FITS mosaic in e-/s with a TAN WCS of 0.06'' pixels, ``PHOTZP`` and ``EXPTIME`` (no weight or rms
map: the pipeline measures the noise), a PSF image and a truth table in galsurvey's conventions (``x, y`` 0-based
mosaic pixels). Its galaxies and noise are those of ``independent_stamps.py`` (astropy ``Sersic2D`` on a 5x grid,
the same three PSFs, [1/4, 1/2, 1/4]-smoothed white noise at the CANDELS-Wide rms and the sources' Poisson
noise), at uniformly random positions: 40 single Sérsics per arcmin² of 18-23 mag from the training priors, 20
fainter ones (23-25.5 mag, re 0.03-0.6'', n 0.5-4) and 6 stars (18-24 mag) per arcmin². Each galaxy is drawn on
a square holding 98% of its light (at most 512 px: the largest high-n ones lose some wing, as a finite stamp
does). ``report`` matches the catalog to the truth (``galsurvey.evaluate.mosaic_accuracy``: isolated galaxies of
18-23 mag) and gives the CNN's and the refined fits' bias, σ68 and ±1σ coverage, the share flagged outside the
training domain, and the classes. Not a test.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from independent_stamps import (
    EXPTIME,
    GALSURVEY,
    MARGIN,
    OVER,
    PIXEL_SCALE,
    PSFS,
    WIDE_RMS,
    ZERO_POINT,
    _Blur,
    correlated_noise,
    draw_truth,
    galaxy_model,
    psf_fine,
    psf_pixels,
    stat_cells,
)

DENSITY = {"main": 40.0, "faint": 20.0, "star": 6.0}  # per arcmin²
MAX_WIDTH = 512


def _field_truth(size: int, rng: np.random.Generator) -> pd.DataFrame:
    area = (size * PIXEL_SCALE / 60.0) ** 2
    n_main, n_faint, n_star = (rng.poisson(DENSITY[k] * area) for k in ("main", "faint", "star"))
    main = draw_truth(n_main, rng).assign(type="sersic", population="main")
    faint = pd.DataFrame({"mag": rng.uniform(23.0, 25.5, n_faint),
                          "re": np.exp(rng.uniform(np.log(0.03), np.log(0.6), n_faint)),
                          "n": rng.uniform(0.5, 4.0, n_faint), "q": rng.uniform(0.2, 0.8, n_faint),
                          "pa": rng.uniform(0.0, 180.0, n_faint), "type": "sersic", "population": "faint"})
    stars = pd.DataFrame({"mag": rng.uniform(18.0, 24.0, n_star), "type": "star", "population": "star"})
    truth = pd.concat([main.drop(columns=["stamp_index", "model", "x", "y"]), faint, stars], ignore_index=True)
    truth["flux"] = 10 ** (-0.4 * (truth.mag - ZERO_POINT))
    truth["x"], truth["y"] = rng.uniform(0, size, len(truth)), rng.uniform(0, size, len(truth))
    return truth


def _width(row: dict) -> int:
    """Side of the square that holds 98% of a galaxy's light (even; 128 to MAX_WIDTH px, margin included)."""
    from scipy.special import gammaincinv

    n, re_px = row["n"], row["re"] / PIXEL_SCALE
    r98 = re_px * (gammaincinv(2 * n, 0.98) / gammaincinv(2 * n, 0.5)) ** n
    return int(np.clip(2 * np.ceil(r98) + 2 * MARGIN, 128, MAX_WIDTH))


def _render_part(args) -> np.ndarray:
    """The noiseless sources of some truth rows, added into a mosaic of ``size``."""
    rows, psf_kind, size = args
    blur = _Blur(psf_kind)
    image = np.zeros((size, size))
    for row in rows:
        ix, iy = int(np.floor(row["x"] + 0.5)), int(np.floor(row["y"] + 0.5))
        if row["type"] == "star":
            width = 64
            fine = np.zeros((width * OVER, width * OVER))
            fx, fy = (width // 2 + row["x"] - ix + 0.5) * OVER - 0.5, (width // 2 + row["y"] - iy + 0.5) * OVER - 0.5
            jx, jy = int(np.floor(fx)), int(np.floor(fy))
            fine[jy:jy + 2, jx:jx + 2] = row["flux"] * np.outer([1 - (fy - jy), fy - jy], [1 - (fx - jx), fx - jx])
            model = blur.pixels(fine)
        else:
            width = _width(row)
            model = galaxy_model(row, blur, width, width // 2 + row["x"] - ix, width // 2 + row["y"] - iy)
        x0, y0 = ix - width // 2, iy - width // 2
        sx, sy = slice(max(x0, 0), min(x0 + width, size)), slice(max(y0, 0), min(y0 + width, size))
        image[sy, sx] += model[sy.start - y0:sy.stop - y0, sx.start - x0:sx.stop - x0]
    return image


def make(data: Path, size: int, seed: int, workers: int) -> None:
    """Write ``DATA/field_<psf>/``: ``mosaic.fits``, ``psf.fits``, ``truth.parquet``."""
    from astropy.io import fits
    from astropy.wcs import WCS

    for k, psf in enumerate(PSFS):
        out = data / f"field_{psf}"
        if (out / "mosaic.fits").exists():
            continue
        out.mkdir(parents=True, exist_ok=True)
        rng = np.random.default_rng(seed + k)
        truth = _field_truth(size, rng)
        rows = truth.to_dict("records")
        parts = [(rows[i::workers * 4], psf, size) for i in range(workers * 4)]
        with ProcessPoolExecutor(workers) as pool:
            model = sum(pool.map(_render_part, parts))
        image = model + correlated_noise(model.shape, WIDE_RMS, rng)
        image += rng.normal(size=model.shape) * np.sqrt(np.clip(model, 0, None) / EXPTIME)
        wcs = WCS(naxis=2)
        wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
        wcs.wcs.crval = [150.1, 2.2]
        wcs.wcs.crpix = [size / 2 + 0.5, size / 2 + 0.5]
        wcs.wcs.cd = np.diag([-PIXEL_SCALE / 3600, PIXEL_SCALE / 3600])
        header = wcs.to_header()
        header.update({"PHOTZP": ZERO_POINT, "EXPTIME": EXPTIME, "BUNIT": "ELECTRONS/S"})
        fits.PrimaryHDU(psf_pixels(psf_fine(psf)).astype(np.float32)).writeto(out / "psf.fits", overwrite=True)
        truth.to_parquet(out / "truth.parquet", index=False)
        fits.PrimaryHDU(image.astype(np.float32), header=header).writeto(out / "mosaic.fits", overwrite=True)
        print(f"{out}: {size}² px, {(truth.population == 'main').sum()} galaxies of 18-23 mag, "
              f"{(truth.population == 'faint').sum()} fainter, {(truth.type == 'star').sum()} stars", flush=True)


def run(data: Path, options: list[str]) -> None:
    """``galsurvey run`` of every field into ``DATA/field_<psf>/run``."""
    for psf in PSFS:
        field = data / f"field_{psf}"
        if (field / "run" / "catalog.parquet").exists() or not (field / "mosaic.fits").exists():
            continue
        cmd = [*GALSURVEY, "run", str(field / "mosaic.fits"), "--psf", str(field / "psf.fits"), "-o",
               str(field / "run"), "--quiet", *options]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)


def report(data: Path, out: Path) -> None:
    """``fields.json`` and ``fields.md``: per field, the catalog against the truth."""
    from astropy.io import fits
    from conditions_sweep import parameter_stats

    from galsurvey.config import PipelineConfig
    from galsurvey.evaluate import isolated_galaxies, match_catalog, mosaic_accuracy, spurious_detections
    from galsurvey.evaluate.metrics import SERSIC_EVALUATED
    from galsurvey.io.catalog import CatalogFlag

    result = {}
    for psf in PSFS:
        field = data / f"field_{psf}"
        if not (field / "run" / "catalog.parquet").exists():
            continue
        catalog = pd.read_parquet(field / "run" / "catalog.parquet")
        truth = pd.read_parquet(field / "truth.parquet")
        ny, nx = fits.getdata(field / "mosaic.fits").shape
        accuracy = mosaic_accuracy(catalog, truth, nx, ny, pixel_scale_arcsec=PIXEL_SCALE)
        sample = match_catalog(catalog, truth[isolated_galaxies(truth, nx, ny, pixel_scale_arcsec=PIXEL_SCALE)])
        found = sample[sample.matched]
        det = found.filter(like="_det").rename(columns=lambda c: c[:-4])
        merged = pd.concat([found[["mag", "re", "n", "q", "pa"]], det.drop(columns=["mag", "re", "n", "q", "pa"],
                                                                            errors="ignore")], axis=1)
        spurious = spurious_detections(catalog, truth, nx, ny, pixel_scale_arcsec=PIXEL_SCALE,
                                       mag_range=PipelineConfig().sersic.mag_range)
        stars = match_catalog(catalog, truth[truth.type == "star"])
        stars = stars[stars.matched]
        run_doc = json.loads((field / "run" / "run.json").read_text())
        result[psf] = {
            "objects": int(len(catalog)), "isolated": accuracy["n_isolated"], "completeness": accuracy["completeness"],
            "position_offset_p99_px": accuracy["position_offset_p99_px"],
            "domain_flagged": float(np.mean((catalog["flags"] & int(CatalogFlag.DOMAIN)) != 0)),
            "cnn": parameter_stats(merged, SERSIC_EVALUATED, method="cnn"),
            "ref": parameter_stats(merged, SERSIC_EVALUATED, method="ref"),
            "isolated_called_sersic": float(np.mean(found["class_det"] == "sersic")),
            "isolated_called_sersic_by_ref_class": float(np.mean(found["ref_class_det"] == "sersic")),
            "stars_called_star": float(np.mean(stars["class_det"] == "star")) if len(stars) else np.nan,
            "stars": int(len(stars)), "spurious": spurious,
            "smoothed_noise_ratio": run_doc["detection"]["smoothed_noise_ratio"],
            "noise_correlation_warned": run_doc["noise_correlation"]["warning"] is not None}
    out.mkdir(parents=True, exist_ok=True)
    (out / "fields.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "fields.md").write_text(markdown(result))
    print(f"wrote {out / 'fields.json'} and {out / 'fields.md'}")


def _spurious_cell(spurious: dict | None) -> str:
    if spurious is None:
        return ""
    return (f"{spurious['per_arcmin2']:.1f} ({spurious['n_in_range']}; {spurious['near_bright_galaxy']:.2f}, "
            f"{spurious['near_bright_galaxy_by_chance']:.2f})")


def _ratio_cell(e: dict) -> str:
    return f"{e['smoothed_noise_ratio']:.3f}" + (" (warned)" if e["noise_correlation_warned"] else "")


def markdown(result: dict) -> str:
    header = ("field", "smoothed noise / rms", "objects", "spurious / arcmin² (in range; wings, by chance)",
              "isolated 18-23 (found)", "flagged", "method", "bias mag / re / n / q", "σ68", "coverage",
              "single Sérsics called sersic", "stars called star")
    lines = ["# `galsurvey run` on mosaics not made by galsurvey's simulator", "",
             "`benchmarks/independent_fields.py` (its docstring says how the fields are made). Isolated single",
             "Sérsics of 18-23 mag matched within 2 px; re and n errors relative; `flagged`: the share of all",
             "catalog objects with `flags` 512 (outside the CNN's training domain); `spurious`: detections with no",
             "true object within 15 px (`galsurvey.evaluate.spurious_detections`), and how many of them lie in",
             "the measurement range, the share of them within 10 half-light radii of a true galaxy brighter than",
             "22 mag (fragments of its wings) and the share of the field's area so near one; `smoothed noise /",
             "rms`: the detection threshold's unit as the run measured it (`galsurvey.detect.noise`), and whether",
             "the run warned that the noise is correlated unlike the models' training noise.", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for psf, e in result.items():
        for method in ("cnn", "ref"):
            s = e[method]
            called = e["isolated_called_sersic" if method == "cnn" else "isolated_called_sersic_by_ref_class"]
            spurious = e.get("spurious")
            cells = [psf, _ratio_cell(e) if method == "cnn" else "", str(e["objects"]),
                     _spurious_cell(spurious) if method == "cnn" else "",
                     f"{e['isolated']} ({e['completeness']:.2f})", f"{e['domain_flagged']:.2f}",
                     method, *stat_cells(s), f"{called:.2f}",
                     f"{e['stars_called_star']:.2f} of {e['stars']}" if method == "cnn" else ""]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("make")
    p.add_argument("data", type=Path)
    p.add_argument("--size", type=int, default=2048)
    p.add_argument("--seed", type=int, default=1400)
    p.add_argument("--workers", type=int, default=2)
    p = sub.add_parser("run")
    p.add_argument("data", type=Path)
    p = sub.add_parser("report")
    p.add_argument("data", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True)
    args, rest = parser.parse_known_args(argv)
    if args.command == "make":
        make(args.data, args.size, args.seed, args.workers)
    elif args.command == "run":
        run(args.data, rest)
    else:
        report(args.data, args.out)


if __name__ == "__main__":
    main()
