"""The classical fits' FFT size: Imfit's model evaluation and whole fits with the PSF as given and with the zeros
around it that make the FFT size fast (``galsurvey.fit.imfit.fft_friendly_psf``), in alternation in one run.

    python benchmarks/bench_imfit_fft.py STAMPS [--n 24] [--model sersic|bulge_disk] [--repeat 3] [-o OUT.json]

1. Model evaluations: for each even region side of 48-128 px, one Sérsic drawn with the store's PSF (its pixel
   response removed, as the fits use it) and its chi² against a noise image, timed as the median of
   ``--repeat`` alternating rounds of each PSF; the chi²'s relative difference between the two.
2. Whole fits: the first ``--n`` stamps of ``STAMPS`` fitted from their moments (``fit_sersic`` or
   ``fit_bulge_disk``, one core, the store's exposure time), each with ``fft_max_pad`` 0 (the PSF as given) and
   the default, in alternation; the total times and how many fits' parameters differ by more than 1e-6
   (relative).

Prints a table and writes the numbers, with the machine, to ``OUT.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from common import machine

from galsurvey.fit.bulge_disk import BulgeDiskFitSettings, fit_bulge_disk
from galsurvey.fit.imfit import fft_friendly_psf
from galsurvey.fit.sersic import FitSettings, fit_sersic
from galsurvey.io.stamp_inputs import read_stamp_input
from galsurvey.psf_image import remove_pixel_response

PARAMETERS = {"sersic": ("mag", "re", "n", "q", "pa"),
              "bulge_disk": ("mag", "bt", "bulge_re", "disk_re", "bulge_n")}


def _evaluation_ms(region: int, psf: np.ndarray, repeat_s: float = 0.3) -> tuple[float, float]:
    """Milliseconds per chi² of one Sérsic in a ``region`` square convolved with ``psf``, and the chi²."""
    import pyimfit

    model = pyimfit.SimpleModelDescription()
    c = region / 2
    model.x0.setValue(c, [c - 4, c + 4])
    model.y0.setValue(c, [c - 4, c + 4])
    sersic = pyimfit.make_imfit_function("Sersic")
    for name, value, bounds in (("PA", 30, [0, 180]), ("ell", 0.3, [0, 0.95]), ("n", 2.0, [0.2, 8]),
                                ("I_e", 0.1, [0, 10]), ("r_e", 5.0, [0.2, 400])):
        getattr(sersic, name).setValue(value, bounds)
    model.addFunction(sersic)
    fitter = pyimfit.Imfit(model, psf=psf, maxThreads=1)
    image = np.random.default_rng(region).normal(0.0, 0.005, (region, region))
    fitter.loadData(image, error=np.full(image.shape, 0.005))
    x = np.array([c, c, 30.0, 0.3, 2.0, 0.1, 5.0])
    chi2 = fitter.computeFitStatistic(x)
    count, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < repeat_s:
        fitter.computeFitStatistic(x)
        count += 1
    return (time.perf_counter() - t0) / count * 1e3, float(chi2)


def evaluations(psf: np.ndarray, repeat: int) -> list[dict]:
    rows = []
    for region in range(48, 129, 2):
        padded = fft_friendly_psf(psf, region)
        times, chi2 = {"given": [], "padded": []}, {}
        for _ in range(repeat):
            for name, p in (("given", psf), ("padded", padded)):
                ms, chi2[name] = _evaluation_ms(region, p)
                times[name].append(ms)
        rows.append({"region_px": region, "fft_size_given": region + 3 * psf.shape[0] - 1,
                     "fft_size_padded": region + 3 * padded.shape[0] - 1,
                     "ms_given": float(np.median(times["given"])), "ms_padded": float(np.median(times["padded"])),
                     "chi2_rel_diff": abs(chi2["given"] - chi2["padded"]) / chi2["given"]})
        r = rows[-1]
        print(f"region {region:3d}: FFT {r['fft_size_given']} -> {r['fft_size_padded']}, "
              f"{r['ms_given']:.1f} -> {r['ms_padded']:.1f} ms per evaluation, chi2 diff {r['chi2_rel_diff']:.1e}",
              flush=True)
    return rows


def fits(stamps, n: int, model: str) -> dict:
    fit, settings = ((fit_sersic, FitSettings()) if model == "sersic"
                     else (fit_bulge_disk, BulgeDiskFitSettings()))
    given = dataclasses.replace(settings, fft_max_pad=0)
    times, differ, regions = {"given": 0.0, "padded": 0.0}, 0, []
    for i in range(min(n, len(stamps.background_rms))):
        image = np.asarray(stamps.images[i])
        exposure = stamps.exposure_times(slice(i, i + 1))
        exposure = None if exposure is None else float(np.ravel(exposure)[0])
        results = {}
        for name, s in (("given", given), ("padded", settings)):
            t0 = time.perf_counter()
            results[name] = fit(image, psf=stamps.psf, background_rms=float(stamps.background_rms[i]),
                                zero_point=stamps.zero_point, pixel_scale_arcsec=stamps.pixel_scale_arcsec,
                                exposure_time_s=exposure, settings=s)
            times[name] += time.perf_counter() - t0
        a, b = results["given"], results["padded"]
        regions.append(a["region_px"])
        if any(abs(a[p] - b[p]) > 1e-6 * max(abs(a[p]), 1e-9) for p in PARAMETERS[model]
               if np.isfinite(a[p]) or np.isfinite(b[p])):
            differ += 1
        print(f"fit {i + 1}/{n}: region {a['region_px']} px, {a['time_s']:.2f} s as given, "
              f"{b['time_s']:.2f} s padded", flush=True)
    return {"model": model, "n": len(regions), "s_given": times["given"], "s_padded": times["padded"],
            "ratio": times["given"] / times["padded"], "fits_differing": differ, "regions_px": regions}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stamps", type=Path)
    parser.add_argument("--n", type=int, default=24)
    parser.add_argument("--model", choices=tuple(PARAMETERS), default="sersic")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("-o", "--output", type=Path)
    args = parser.parse_args()
    stamps = read_stamp_input(args.stamps)
    if stamps.psf.ndim != 2:
        parser.error(f"{args.stamps} has a PSF per field: give a stamp store of one PSF")
    out = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "stamps": str(args.stamps),
           "evaluations": evaluations(remove_pixel_response(stamps.psf), args.repeat),
           "fits": fits(stamps, args.n, args.model)}
    f = out["fits"]
    print(f"{f['n']} {args.model} fits: {f['s_given']:.1f} s as given, {f['s_padded']:.1f} s padded "
          f"({f['ratio']:.2f} x); {f['fits_differing']} differ by more than 1e-6")
    if args.output:
        args.output.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
