"""The refined fit beside the CNN and the classical single-Sérsic fit, on the same stamps, timed in one run.

    python benchmarks/bench_refine.py STAMPS -o OUT_DIR [--n N] [--fit-n M] [--model DIR]

Measures the first ``N`` stamps of the stamp store (or cutout set) ``STAMPS`` with the model set
(the CNN's columns), refines them (``ref_*``) and fits the galaxies among the first ``M`` with
pyimfit (``fit_*``, single Sérsic only, started from moments as ``measure --baseline`` does,
masks and each field's PSF applied), on all cores.
Writes ``OUT_DIR/pred.parquet`` (a ``measure`` table, so ``galsurvey evaluate`` reads it),
``metrics.md``/``metrics.json``/``error_vs_mag.png`` of ``galsurvey evaluate`` on the
fitted stamps (three methods side by side), ``metrics_all.md``/``.json`` for the CNN and the
refined fit on all ``N``, and ``timing.json`` (wall seconds per galaxy of each method, the
CPU, the ratio). Timings are wall time on the whole machine: the CNN and the refinement use
torch's threads, the fits one process per core.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
from common import machine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stamps", type=Path)
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--n", type=int, default=1000, help="stamps for the CNN and the refinement")
    parser.add_argument("--fit-n", type=int, default=300, help="of them, stamps also fitted with pyimfit")
    parser.add_argument("--model", default=None, help="model set (default: the shipped default)")
    args = parser.parse_args()

    from galsurvey import __version__
    from galsurvey.conventions import SERSIC_PARAMETERS
    from galsurvey.evaluate import evaluate
    from galsurvey.infer import infer
    from galsurvey.io.catalog import galaxy_rows, measure_schema
    from galsurvey.io.stamp_inputs import read_stamp_input
    from galsurvey.io.tables import write_table
    from galsurvey.measure import fit_rows
    from galsurvey.nets.device import set_threads
    from galsurvey.nets.predict import ModelSet
    from galsurvey.refine import RefineSettings

    stamps = read_stamp_input(args.stamps).head(args.n)
    n = stamps.images.shape[0]
    models = ModelSet.load(args.model)
    set_threads(0)
    cnn = infer(models, stamps)  # the CNN alone, timed on its own
    both = infer(models, stamps, refine=RefineSettings())
    columns = {**both.columns, "stamp_index": np.arange(n)}
    print(f"CNN {cnn.seconds:.1f} s, refinement {both.refine_seconds:.1f} s for {n} stamps", flush=True)

    rows = galaxy_rows(columns["cnn_flags"])
    truth = pd.read_parquet(args.stamps / "truth.parquet")
    if "model" in truth:  # a cutout set: fit its single Sérsics, the ones evaluated
        rows = rows[np.isin(rows, truth.stamp_index[truth.model == "sersic"])]
    rows = rows[rows < args.fit_n]
    images = np.asarray(stamps.images[:])[rows]
    masks = None if stamps.masks is None else list(np.asarray(stamps.masks[:])[rows] != 0)
    t0 = time.perf_counter()
    fits = fit_rows(stamps, rows, images, model="sersic", masks=masks, workers=len(os.sched_getaffinity(0)),
                    progress=True, time_limit_s=60.0)
    fit_seconds = time.perf_counter() - t0
    print(f"classical fit {fit_seconds:.1f} s for {len(rows)} stamps", flush=True)
    fitted = {}
    for key in [f"{p}{e}" for p in SERSIC_PARAMETERS for e in ("", "_err")] + ["chi2nu", "time_s", "status"]:
        column = np.full(n, None if key == "status" else np.nan, dtype=object if key == "status" else float)
        column[rows] = [f[key] for f in fits]
        fitted[f"fit_{key}"] = column

    per_galaxy = {"cnn": cnn.seconds / n, "refine": both.refine_seconds / n, "fit": fit_seconds / max(len(rows), 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"galsurvey_version": __version__, "input": str(args.stamps), "n_stamps": n, **models.provenance(),
            "cnn_seconds_per_stamp": per_galaxy["cnn"], "refine_seconds_per_stamp": per_galaxy["refine"],
            "fit_seconds_per_stamp": per_galaxy["fit"]}
    schema = [c for c in measure_schema(True, refine=True) if c.name in columns or c.name in fitted]
    write_table({**columns, **fitted}, args.out / "pred.parquet", schema=schema,
                metadata=meta)
    truth = args.stamps / "truth.parquet"
    evaluate(args.out / "pred.parquet", truth, args.out)
    cnn_ref = [c for c in schema if not c.name.startswith("fit_")]
    write_table(columns, args.out / "pred_all.parquet", schema=cnn_ref,
                metadata={**meta, "fit_seconds_per_stamp": None})
    evaluate(args.out / "pred_all.parquet", truth, args.out / "all", make_plots=False)
    timing = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "n_cnn": n, "n_fit": int(len(rows)),
              "seconds_per_galaxy": per_galaxy,
              "fit_over_cnn_plus_refine": per_galaxy["fit"] / (per_galaxy["cnn"] + per_galaxy["refine"]),
              "ref_status": {str(k): int(v) for k, v in zip(*np.unique(columns["ref_status"][rows].astype(str),
                                                                       return_counts=True), strict=True)},
              "ref_iterations_median": float(np.median(columns["ref_iterations"][rows]))}
    (args.out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    print(json.dumps(timing, indent=2))


if __name__ == "__main__":
    main()
