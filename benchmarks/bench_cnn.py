"""CNN throughput and the torch renderer's accuracy against GalSim.

    python benchmarks/bench_cnn.py --stamps data/test --output docs/benchmark_cnn.json

1. Throughput of the CNN on --n stamps (preprocessing included, batches of 1024), bf16 and
   fp32, for the shipped single-Sérsic model, the shipped bulge + disk model with its class
   head, the two together (``ModelSet``: the two-model set, one preprocessing), the one-pass
   survey model set (told the stamps' noise and PSF) and the
   paper's architecture (untrained weights: speed only); of the model-consistency check
   (torch render + chi²); and of all of it as ``galsurvey measure`` runs it.
2. Renderer accuracy: for the first --n-render stamps of the store, the noiseless GalSim
   stamp of the true parameters against ``render_sersic`` of the same parameters: peak and
   flux differences, and the chi² they add at the store's noise level.
Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from common import machine


def _rate(fn, n, repeat=3):
    fn()  # warm up
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stamps", type=Path, default=Path("data/test"))
    parser.add_argument("--n", type=int, default=4096)
    parser.add_argument("--n-render", type=int, default=300)
    parser.add_argument("--output", type=Path, default=None)
    args = parser.parse_args()

    from galsurvey.config import PipelineConfig
    from galsurvey.conventions import mag_to_flux
    from galsurvey.infer import infer
    from galsurvey.io.stamp_inputs import read_stamp_input
    from galsurvey.io.stamps import open_stamps
    from galsurvey.nets.architectures import build_network
    from galsurvey.nets.device import bf16_available, set_threads
    from galsurvey.nets.predict import Conditions, ModelSet, Predictor, shipped_model_dir
    from galsurvey.nets.render import chi2nu, render_sersic
    from galsurvey.sim.stamps import render_stamp

    threads = set_threads(0)
    stamps = open_stamps(args.stamps)
    base = np.asarray(stamps.images[:min(len(stamps), args.n)])
    images = np.concatenate([base] * (-(-args.n // len(base))))[:args.n]
    out = {"machine": machine(), "threads": threads, "bf16_available": bf16_available(), "n": args.n,
           "torch": torch.__version__}
    conditions = Conditions(np.full(len(images), float(stamps.attrs["noise"]["background_rms"])), stamps.psf)

    few = images[:1024]
    for bf16 in (True, False):
        kind = "bf16" if bf16 else "fp32"
        pred = Predictor.load(shipped_model_dir("sersic"), bf16=bf16)
        bd = Predictor.load(shipped_model_dir("bulge_disk"), bf16=bf16)
        models = ModelSet(pred, bd)
        one_pass = ModelSet.load(shipped_model_dir("survey"), bf16=bf16)
        paper = Predictor(build_network("paper").eval().to(memory_format=torch.channels_last), pred.card, bf16)
        for name, model, batch, sample in (("cnn", pred, 1024, images), ("bulge_disk", bd, 1024, images),
                                           ("model_set", models, 1024, images),
                                           ("one_pass_set", one_pass, 1024, images), ("paper", paper, 256, few)):
            given = conditions if model is one_pass else None
            out[f"{name}_{kind}_stamps_per_s"] = round(
                _rate(lambda m=model, b=batch, x=sample, c=given: m.predict(x, batch_size=b, conditions=c),
                      len(sample), repeat=3 if sample is images else 1), 1)
    pred = Predictor.load(shipped_model_dir("sersic"))
    p = pred.predict(images)
    psf = stamps.psf
    rms = stamps.attrs["noise"]["background_rms"]

    def check():
        m = render_sersic(x=np.full(len(images), 64.0), y=np.full(len(images), 64.0),
                          flux=mag_to_flux(p["mag"], 25.9463), re_px=p["re"] / 0.06, n=p["n"], q=p["q"],
                          pa_deg=p["pa"], psf=psf)
        chi2nu(images, m, background_rms=rms)

    out["chi2_check_stamps_per_s"] = round(_rate(check, args.n, repeat=1), 1)
    inp = read_stamp_input(args.stamps)
    t0 = time.perf_counter()
    infer(ModelSet.load(shipped_model_dir("sersic")), inp)
    out["measure_cnn_and_chi2_two_model_set_stamps_per_s"] = round(len(stamps) / (time.perf_counter() - t0), 1)
    t0 = time.perf_counter()
    infer(ModelSet.load(shipped_model_dir("survey")), inp)
    out["measure_cnn_and_chi2_one_pass_stamps_per_s"] = round(len(stamps) / (time.perf_counter() - t0), 1)

    config = PipelineConfig()
    truth = stamps.truth().iloc[:args.n_render]
    peak, flux, chi2 = [], [], []
    for row in truth.itertuples():
        params = {"mag": row.mag, "re": row.re, "n": row.n, "q": row.q, "pa": row.pa, "dx": row.x - 64,
                  "dy": row.y - 64}
        g = render_stamp("sersic", params, config, None)
        m = render_sersic(x=[row.x], y=[row.y], flux=[row.flux], re_px=[row.re / 0.06], n=[row.n], q=[row.q],
                          pa_deg=[row.pa], psf=psf)[0].numpy()
        peak.append(np.abs(m - g).max() / g.max())
        flux.append(m.sum() / g.sum() - 1)
        chi2.append(chi2nu(g[None], m[None], background_rms=rms)[0])
    q = lambda a, pct: float(np.percentile(np.abs(a), pct))  # noqa: E731
    out["renderer_vs_galsim"] = {
        "n": len(truth),
        "max_abs_diff_over_peak_median": q(peak, 50), "max_abs_diff_over_peak_p90": q(peak, 90),
        "flux_rel_diff_median": q(flux, 50), "flux_rel_diff_p90": q(flux, 90),
        "chi2nu_added_median": q(chi2, 50), "chi2nu_added_p90": q(chi2, 90), "chi2nu_added_max": float(np.max(chi2)),
    }
    print(json.dumps(out, indent=2))
    if args.output:
        args.output.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
