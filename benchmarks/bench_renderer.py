"""The Sérsic renderer (galsurvey.nets.render) against GalSim where it is hardest: bright, compact, high-n.

    python benchmarks/bench_renderer.py [--output docs/benchmark_renderer.json]

For a grid of galaxies of 18.5 mag (re 0.03-0.3″, n 1-6, q 0.3 and 0.9, a random PA and sub-pixel centre),
the noiseless GalSim stamp (galsurvey.sim.stamps.render_stamp: the instrument's PSF, exact pixel
integration) and render_sersic's model of the same parameters: the χ²ν the difference alone adds at the
CANDELS-Wide noise (what inflates cnn_chi2nu), the flux ratio and the largest difference over the peak,
per n and overall.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from galsurvey.config import PipelineConfig
from galsurvey.nets.render import chi2nu, render_sersic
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
    args = parser.parse_args()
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


if __name__ == "__main__":
    main()
