"""The Sérsic renderer (galsurvey.nets.render) against GalSim where it is hardest: bright, compact, high-n.

    python benchmarks/bench_renderer.py [--output docs/benchmark_renderer.json]

For a grid of galaxies of 18.5 mag (re 0.03-0.3″, n 1-6, q 0.3 and 0.9, a random PA and sub-pixel centre),
the noiseless GalSim stamp (galsurvey.sim.stamps.render_stamp: the instrument's PSF, exact pixel
integration) and render_sersic's model of the same parameters: the χ²ν the difference alone adds at the
CANDELS-Wide noise (what inflates cnn_chi2nu), the flux ratio and the largest difference over the peak,
per n and overall.

    python benchmarks/bench_renderer.py --timing [--repeat 30]

instead times the renderer on one core as the pipeline calls it: ``render_sersic`` of a pass of 64 stamps (the
consistency check, ``galsurvey.infer.FORWARD_BATCH``) and ``model_spectra`` with its derivatives for 64 galaxies
(one step of the refined fit), galaxies drawn from the simulator's ranges; the median of ``--repeat`` calls.
Run a frozen copy of another tree with ``PYTHONPATH=TREE`` to compare the two in one session.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from galsurvey.config import PipelineConfig
from galsurvey.nets.render import chi2nu, grid_length, model_spectra, psf_spectrum, render_sersic
from galsurvey.sim.noise import background_rms
from galsurvey.sim.psf import build_psf
from galsurvey.sim.stamps import render_stamp

RE_ARCSEC = (0.03, 0.05, 0.08, 0.12, 0.2, 0.3)
N = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
Q = (0.3, 0.9)
MAG = 18.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path)
    parser.add_argument("--timing", action="store_true", help="time the renderer instead (see above)")
    parser.add_argument("--repeat", type=int, default=30)
    args = parser.parse_args()
    if args.timing:
        return timing(args.repeat)
    config = PipelineConfig()
    scale, zp = config.instrument.pixel_scale_arcsec, config.instrument.zero_point
    psf = build_psf(config.instrument).image
    rms = background_rms(config.noise, config.instrument)
    rng = np.random.default_rng(0)
    rows = []
    for n in N:
        for re in RE_ARCSEC:
            for q in Q:
                pa, dx, dy = rng.uniform(0, 180), *rng.uniform(-0.5, 0.5, 2)
                g = render_stamp("sersic", {"mag": MAG, "re": re, "n": n, "q": q, "pa": pa, "dx": dx, "dy": dy},
                                 config, None)
                flux = 10 ** (-0.4 * (MAG - zp))
                m = render_sersic(x=[64 + dx], y=[64 + dy], flux=[flux], re_px=[re / scale], n=[n], q=[q],
                                  pa_deg=[pa], psf=psf)[0].numpy()
                rows.append({"n": n, "re": re, "q": q, "chi2nu_added": float(chi2nu(g[None], m[None],
                                                                                     background_rms=rms)[0]),
                             "flux_ratio": float(m.sum() / g.sum()),
                             "max_diff_over_peak": float(np.abs(m - g).max() / g.max())})
    chi2 = np.array([r["chi2nu_added"] for r in rows])
    out = {"mag": MAG, "n_galaxies": len(rows), "chi2nu_added_median": float(np.median(chi2)),
           "chi2nu_added_max": float(chi2.max()),
           "flux_ratio_worst": float(max((r["flux_ratio"] for r in rows), key=lambda v: abs(v - 1))),
           "per_n": {f"{n:g}": {"chi2nu_added_max": max(r["chi2nu_added"] for r in rows if r["n"] == n),
                                "max_diff_over_peak_max": max(r["max_diff_over_peak"] for r in rows if r["n"] == n)}
                     for n in N},
           "galaxies": rows}
    summary = {k: v for k, v in out.items() if k != "galaxies"}
    print(json.dumps(summary, indent=2))
    if args.output:
        args.output.write_text(json.dumps(out, indent=2) + "\n")


def timing(repeat: int) -> None:
    """Median seconds of the consistency check's render and of one refined-fit evaluation, 64 galaxies each."""
    import time

    import torch
    from common import machine

    import galsurvey.nets.render

    torch.set_num_threads(1)  # as each of two workers on two cores
    config = PipelineConfig()
    scale, psf = config.instrument.pixel_scale_arcsec, build_psf(config.instrument).image
    rng = np.random.default_rng(1)
    count = 64
    galaxies = {"x": 64 + rng.uniform(-0.5, 0.5, count), "y": 64 + rng.uniform(-0.5, 0.5, count),
                "flux": rng.uniform(5.0, 500.0, count), "re_px": np.exp(rng.uniform(np.log(0.05), np.log(1.5), count))
                / scale, "n": rng.uniform(0.5, 6.0, count), "q": rng.uniform(0.1, 1.0, count),
                "pa_deg": rng.uniform(0.0, 180.0, count)}
    length = grid_length(128)
    theta = torch.as_tensor(np.stack([np.log(galaxies["flux"]), galaxies["x"], galaxies["y"], np.log(galaxies["re_px"]),
                                      np.log(galaxies["n"]), galaxies["q"], np.radians(galaxies["pa_deg"])], axis=1),
                            dtype=torch.float32)
    psf_hat = psf_spectrum(psf, length)
    calls = {"render_sersic (64 stamps)": lambda: render_sersic(**galaxies, psf=psf),
             "model_spectra with derivatives (64 galaxies)": lambda: model_spectra(theta, psf_hat, length)}
    out = {"machine": machine(), "module": galsurvey.nets.render.__file__, "repeat": repeat}
    for name, call in calls.items():
        call()
        seconds = []
        for _ in range(repeat):
            start = time.perf_counter()
            call()
            seconds.append(time.perf_counter() - start)
        out[name] = f"{1e3 * np.median(seconds):.1f} ms"
    print(json.dumps(out))


if __name__ == "__main__":
    main()
