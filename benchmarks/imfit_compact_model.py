"""How well the classical fit's model describes compact galaxies: Imfit's PSF convolution at the data's pixel
scale against GalSim's exact render, noiseless, at the CANDELS-Wide noise.

    python benchmarks/imfit_compact_model.py [--mag 19] [--stamps STAMPS --n 24] [-o OUT.json]

For each (re, n) of a grid, one noiseless 128 x 128 GalSim stamp (``galsurvey.sim.stamps.render_stamp``, the
default F160W config, q 0.6, PA 30, centre offset (0.2, -0.1) px) and four models of it at the true parameters,
each as the reduced chi² its difference alone adds over the central 48 x 48 px at the Wide rms:

- ``imfit``: Imfit's model as the classical fit makes it (``run_imfit``'s PSF: the store's effective PSF with its
  pixel response removed);
- ``imfit_oversampled``: the same with Imfit's PSF oversampling (``pyimfit.MakePsfOversampler``) over the central
  41 x 41 px, the instrument's PSF drawn without pixel at 1/3 of a pixel;
- ``imfit_oversampled_nosub_k3`` and ``_k5``: Imfit's oversampling at 3x and 5x with its pixel subsampling turned
  off (``pyimfit.Imfit(..., subsampling=False)``). Imfit's Sérsic subsampling integrates over a box of one pixel
  of the *data* wherever it is evaluated, the oversampled grid included, and the 3x3 (5x5) block average then
  integrates over that pixel a second time; without subsampling the fine grid is point-sampled instead;
- ``sampled_k1`` and ``sampled_k3``: GalSim's galaxy integrated over pixels of 1 and 1/3 of the pixel scale,
  convolved by FFT with the PSF drawn without pixel at that scale, then summed to pixels (numpy, no Imfit);

and ``fit_sersic`` started from the truth on the noiseless stamp (σ the Wide rms): its chi2nu and its errors
in mag, re and n.

With ``--stamps`` (a simulated stamp store with its truth), also the classical fit as the pipeline runs it (moment
starts, restarts, the store's exposure time) on the first ``--n`` galaxies of 18-20 mag with re < 0.06" and the
first ``--n`` with re > 0.12", two processes: the median and 68th-percentile spread of their n and re errors and
their chi2nu.

Prints a table and writes the numbers, with the machine, to ``OUT.json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from common import machine
from scipy.signal import fftconvolve

from galsurvey.config import load_config
from galsurvey.conventions import STAMP_CENTER, sersic_to_imfit
from galsurvey.fit.sersic import fit_sersic
from galsurvey.io.stamp_inputs import read_stamp_input
from galsurvey.psf_image import remove_pixel_response
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import STAMP_SIZE, _profile, render_stamp

GRID = ((0.03, 0.5), (0.03, 1.0), (0.03, 4.0), (0.06, 1.0), (0.06, 4.0), (0.12, 1.0), (0.12, 4.0), (0.3, 1.0),
        (0.3, 4.0), (0.6, 1.0))
OFFSET = (0.2, -0.1)
WINDOW = (slice(40, 88), slice(40, 88))


def _chi2nu(model: np.ndarray, exact: np.ndarray, rms: float) -> float:
    return float(np.mean(((model - exact)[WINDOW] / rms) ** 2))


def _imfit_model(params: dict, psf: np.ndarray, rms: float, oversampling=None, subsampling=True) -> np.ndarray:
    import pyimfit

    model = pyimfit.SimpleModelDescription()
    model.x0.setValue(params["X0"])
    model.y0.setValue(params["Y0"])
    sersic = pyimfit.make_imfit_function("Sersic")
    for key in ("PA", "ell", "n", "I_e", "r_e"):
        getattr(sersic, key).setValue(params[key])
    model.addFunction(sersic)
    fitter = pyimfit.Imfit(model, psf=psf, maxThreads=1, subsampling=subsampling)
    extra = {} if oversampling is None else {"psf_oversampling_list": oversampling}
    fitter.loadData(np.zeros((STAMP_SIZE, STAMP_SIZE)), error=np.full((STAMP_SIZE, STAMP_SIZE), rms), **extra)
    fitter.computeFitStatistic(np.array([params[k] for k in ("X0", "Y0", "PA", "ell", "n", "I_e", "r_e")]))
    return fitter.getModelImage()


def _sampled(galaxy, psf_profile, scale: float, k: int) -> np.ndarray:
    """The galaxy integrated over pixels of ``scale / k``, convolved with the PSF sampled there, summed to pixels."""
    side = 41 * k
    psf = psf_profile.drawImage(nx=side, ny=side, scale=scale / k, method="no_pixel").array
    offset = tuple(k * (STAMP_CENTER - (STAMP_SIZE - 1) / 2 + d) for d in OFFSET)
    fine = galaxy.drawImage(nx=STAMP_SIZE * k, ny=STAMP_SIZE * k, scale=scale / k, offset=offset).array
    image = fftconvolve(fine, psf / psf.sum(), mode="same")
    return image.reshape(STAMP_SIZE, k, STAMP_SIZE, k).sum(axis=(1, 3))


def measure(mag: float) -> list[dict]:
    import pyimfit

    config = load_config()
    inst = config.instrument
    scale, zp = inst.pixel_scale_arcsec, inst.zero_point
    rms = background_rms(config.noise, inst)
    psf = build_psf(inst)
    effective = psf.image
    imfit_psf = remove_pixel_response(effective)
    lo, hi = int(STAMP_CENTER) + 1 - 20, int(STAMP_CENTER) + 1 + 20  # Imfit's 1-based inclusive corners
    oversampling = {}
    for k in (3, 5):
        fine_psf = psf.profile.drawImage(nx=41 * k, ny=41 * k, scale=scale / k, method="no_pixel").array
        oversampling[k] = [pyimfit.MakePsfOversampler(fine_psf / fine_psf.sum(), k, (lo, hi, lo, hi))]
    x, y = STAMP_CENTER + OFFSET[0], STAMP_CENTER + OFFSET[1]
    rows = []
    for re, n in GRID:
        truth = {"mag": mag, "re": re, "n": n, "q": 0.6, "pa": 30.0}
        exact = render_stamp("sersic", {**truth, "dx": OFFSET[0], "dy": OFFSET[1]}, config, None)
        galaxy = _profile("sersic", {**truth, "dx": 0.0, "dy": 0.0}, zp)
        params = sersic_to_imfit(x=x, y=y, mag=mag, re_arcsec=re, n=n, q=0.6, pa_deg=30.0, zero_point=zp,
                                 pixel_scale_arcsec=scale)
        fit = fit_sersic(exact, psf=effective, background_rms=rms, zero_point=zp, pixel_scale_arcsec=scale,
                         start={**truth, "x": x, "y": y})
        row = {"re": re, "n": n,
               "imfit": _chi2nu(_imfit_model(params, imfit_psf, rms), exact, rms),
               "imfit_oversampled": _chi2nu(_imfit_model(params, imfit_psf, rms, oversampling[3]), exact, rms),
               **{f"imfit_oversampled_nosub_k{k}": _chi2nu(_imfit_model(params, imfit_psf, rms, oversampling[k],
                                                                        subsampling=False), exact, rms)
                  for k in (3, 5)},
               "sampled_k1": _chi2nu(_sampled(galaxy, psf.profile, scale, 1), exact, rms),
               "sampled_k3": _chi2nu(_sampled(galaxy, psf.profile, scale, 3), exact, rms),
               "fit_chi2nu": float(fit["chi2nu"]), "fit_dmag": float(fit["mag"] - mag),
               "fit_dre": float(fit["re"] / re - 1), "fit_dn": float(fit["n"] / n - 1)}
        rows.append(row)
        print(f"re {re:4.2f}\" n {n:3.1f}: chi2nu added by Imfit {row['imfit']:7.2f}, with its oversampling "
              f"{row['imfit_oversampled']:7.2f}, without subsampling at 3x {row['imfit_oversampled_nosub_k3']:7.2f} "
              f"and 5x {row['imfit_oversampled_nosub_k5']:7.2f}; sampled at 1 px {row['sampled_k1']:7.2f}, at 1/3 px "
              f"{row['sampled_k3']:6.3f}; fit from the truth: chi2nu {row['fit_chi2nu']:6.2f}, mag "
              f"{row['fit_dmag']:+.4f}, re {row['fit_dre']:+.1%}, n {row['fit_dn']:+.1%}", flush=True)
    return rows


def _fit_one(args) -> dict:
    path, i = args
    stamps = read_stamp_input(path)
    exposure = stamps.exposure_times(slice(i, i + 1))
    return fit_sersic(np.asarray(stamps.images[i]), psf=stamps.psf, background_rms=float(stamps.background_rms[i]),
                      zero_point=stamps.zero_point, pixel_scale_arcsec=stamps.pixel_scale_arcsec,
                      exposure_time_s=None if exposure is None else float(np.ravel(exposure)[0]))


def noisy_fits(path: Path, n: int) -> dict:
    """The classical fit of compact (re < 0.06") and resolved (re > 0.12") galaxies of 18-20 mag in ``path``."""
    truth = pd.read_parquet(path / "truth.parquet")
    bright = truth[(truth["mag"] >= 18) & (truth["mag"] < 20)]
    out = {}
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:  # fork hangs here
        for name, group in (("compact", bright[bright["re"] < 0.06]), ("resolved", bright[bright["re"] > 0.12])):
            group = group.iloc[:n]
            fits = list(pool.map(_fit_one, [(path, int(i)) for i in group["stamp_index"]]))
            dn = np.array([f["n"] for f in fits]) / group["n"].to_numpy() - 1
            dre = np.array([f["re"] for f in fits]) / group["re"].to_numpy() - 1
            chi2 = np.array([f["chi2nu"] for f in fits])
            out[name] = {"count": len(fits), "n_bias": float(np.nanmedian(dn)),
                         "n_spread": float(np.nanpercentile(np.abs(dn - np.nanmedian(dn)), 68)),
                         "re_bias": float(np.nanmedian(dre)),
                         "re_spread": float(np.nanpercentile(np.abs(dre - np.nanmedian(dre)), 68)),
                         "chi2nu_median": float(np.nanmedian(chi2)),
                         "hit_bound": int(sum(f["status"] == "hit_bound" for f in fits))}
            r = out[name]
            print(f"{name}: {r['count']} fits, n {r['n_bias']:+.1%} (spread {r['n_spread']:.1%}), re "
                  f"{r['re_bias']:+.1%} ({r['re_spread']:.1%}), median chi2nu {r['chi2nu_median']:.2f}, "
                  f"{r['hit_bound']} at a bound", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mag", type=float, default=19.0)
    parser.add_argument("--stamps", type=Path, help="a simulated single-Sérsic stamp store with truth.parquet")
    parser.add_argument("--n", type=int, default=24, help="galaxies fitted per group (with --stamps)")
    parser.add_argument("-o", "--output", type=Path)
    args = parser.parse_args()
    out = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "mag": args.mag, "rows": measure(args.mag)}
    if args.stamps:
        out["stamps"] = str(args.stamps)
        out["noisy_fits"] = noisy_fits(args.stamps, args.n)
    if args.output:
        args.output.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
