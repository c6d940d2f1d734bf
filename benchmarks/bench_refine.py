"""The refined fit beside the CNN and the classical fit, on the same stamps, timed in one run.

    python benchmarks/bench_refine.py STAMPS -o OUT_DIR [--n N] [--fit-n M] [--model DIR] [--family F]
                                      [--reuse-fits]

Measures the first ``N`` stamps of the stamp store (or cutout set) ``STAMPS`` with the model set
(the CNN's columns), refines them (``ref_*``; with ``--family bulge-disk`` every galaxy also with
the bulge + disk model, whatever its class) and fits the galaxies among the first ``M`` with
pyimfit (``fit_*``, the single Sérsic or, with ``--family bulge-disk``, the bulge + disk model,
started from moments as ``measure --baseline`` does, masks and each field's PSF applied), on all
cores. ``--reuse-fits`` takes the classical fits and their time from ``OUT_DIR``'s earlier run of the same
command (``pred.parquet``, ``timing.json``: same stamps, same fits; the pyimfit fits are deterministic) instead of
running them again, for a re-measurement of the CNN and the refinement alone.
Writes ``OUT_DIR/pred.parquet`` (a ``measure`` table, so ``galsurvey evaluate`` reads it),
``metrics.md``/``metrics.json``/``error_vs_mag.png`` of ``galsurvey evaluate`` on the
fitted stamps (three methods side by side), ``metrics_all.md``/``.json`` for the CNN and the
refined fit on all ``N``, ``ratios.md``/``ratios.json`` (per parameter and 1-mag bin the refined
fit's σ68 over the classical fit's and over the CNN's, on the stamps all three measured, with
16–84% bootstrap intervals: how far a bin's ratio is from its target beyond the noise of a few
dozen galaxies) and ``timing.json`` (wall seconds per galaxy of each method, the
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
    parser.add_argument("--family", choices=("sersic", "bulge-disk"), default="sersic",
                        help="the model fitted and evaluated")
    parser.add_argument("--reuse-fits", action="store_true",
                        help="take the classical fits (and their time) from OUT_DIR's earlier run of this command")
    args = parser.parse_args()
    bulge_disk = args.family == "bulge-disk"

    from galsurvey import __version__
    from galsurvey.evaluate import evaluate
    from galsurvey.fit.dispatch import BULGE_DISK_FIT_COLUMNS, SERSIC_FIT_COLUMNS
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
    both = infer(models, stamps, refine=RefineSettings(bulge_disk="all" if bulge_disk else "none"))
    columns = {**both.columns, "stamp_index": np.arange(n)}
    print(f"CNN {cnn.seconds:.1f} s, refinement {both.refine_seconds:.1f} s for {n} stamps", flush=True)

    rows = galaxy_rows(columns["cnn_flags"])
    truth = pd.read_parquet(args.stamps / "truth.parquet")
    if "model" in truth:  # a cutout set: fit the galaxies of the family evaluated
        rows = rows[np.isin(rows, truth.stamp_index[truth.model == args.family])]
    rows = rows[rows < args.fit_n]
    images = np.asarray(stamps.images[:])[rows]
    masks = None if stamps.masks is None else list(np.asarray(stamps.masks[:])[rows] != 0)
    keys = {**BULGE_DISK_FIT_COLUMNS, "fit_bd_status": "status"} if bulge_disk else \
        {**SERSIC_FIT_COLUMNS, "fit_status": "status"}
    if args.reuse_fits:
        earlier = pd.read_parquet(args.out / "pred.parquet")
        earlier_timing = json.loads((args.out / "timing.json").read_text())
        if len(earlier) != n or earlier_timing["n_fit"] != len(rows):
            raise SystemExit(f"{args.out} holds a run on other stamps ({len(earlier)} rows, "
                             f"{earlier_timing['n_fit']} fitted); run without --reuse-fits")
        fitted = {name: earlier[name].to_numpy(object if keys[name] == "status" else float) for name in keys}
        for name in keys:
            if keys[name] == "status":  # Parquet's nulls come back as None or NaN
                fitted[name] = np.array([v if isinstance(v, str) else None for v in fitted[name]], dtype=object)
        fit_seconds = earlier_timing["seconds_per_galaxy"]["fit"] * len(rows)
        print(f"classical fits of {len(rows)} stamps taken from {args.out} ({earlier_timing['date']})", flush=True)
    else:
        t0 = time.perf_counter()
        fits = fit_rows(stamps, rows, images, model="bulge_disk" if bulge_disk else "sersic", masks=masks,
                        workers=len(os.sched_getaffinity(0)), progress=True, time_limit_s=60.0)
        fit_seconds = time.perf_counter() - t0
        print(f"classical fit {fit_seconds:.1f} s for {len(rows)} stamps", flush=True)
        fitted = {}
        for column_name, key in keys.items():
            status = key == "status"
            column = np.full(n, None if status else np.nan, dtype=object if status else float)
            column[rows] = [f[key] for f in fits]
            fitted[column_name] = column

    refine_seconds = both.refine_seconds
    if bulge_disk:  # the bulge + disk refinement's time alone: the single-Sérsic one's taken off
        refine_seconds -= infer(models, stamps, refine=RefineSettings(bulge_disk="none")).refine_seconds
    per_galaxy = {"cnn": cnn.seconds / n, "refine": refine_seconds / n, "fit": fit_seconds / max(len(rows), 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"galsurvey_version": __version__, "input": str(args.stamps), "n_stamps": n, **models.provenance(),
            "cnn_seconds_per_stamp": per_galaxy["cnn"], "refine_seconds_per_stamp": per_galaxy["refine"],
            "fit_seconds_per_stamp": per_galaxy["fit"]}
    schema = [c for c in measure_schema(True, refine=True) if c.name in columns or c.name in fitted]
    write_table({**columns, **fitted}, args.out / "pred.parquet", schema=schema,
                metadata=meta)
    truth = args.stamps / "truth.parquet"
    evaluate(args.out / "pred.parquet", truth, args.out, model=args.family)
    cnn_ref = [c for c in schema if not c.name.startswith("fit_")]
    write_table(columns, args.out / "pred_all.parquet", schema=cnn_ref,
                metadata={**meta, "fit_seconds_per_stamp": None})
    evaluate(args.out / "pred_all.parquet", truth, args.out / "all", make_plots=False, model=args.family)
    prefix = "ref_bd" if bulge_disk else "ref"
    timing = {"machine": machine(), "family": args.family, "date": time.strftime("%Y-%m-%d"), "n_cnn": n,
              "n_fit": int(len(rows)), "fits_reused_from_date": earlier_timing["date"] if args.reuse_fits else None,
              "seconds_per_galaxy": per_galaxy,
              "fit_over_cnn_plus_refine": per_galaxy["fit"] / (per_galaxy["cnn"] + per_galaxy["refine"]),
              f"{prefix}_status": {str(k): int(v) for k, v in zip(
                  *np.unique(columns[f"{prefix}_status"][rows].astype(str), return_counts=True), strict=True)},
              f"{prefix}_iterations_median": float(np.median(columns[f"{prefix}_iterations"][rows]))}
    (args.out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    print(json.dumps(timing, indent=2))
    write_ratios(pd.read_parquet(args.out / "pred.parquet"), pd.read_parquet(truth), args.family, args.out)


def write_ratios(pred: pd.DataFrame, truth: pd.DataFrame, family: str, out: Path, draws: int = 2000) -> None:
    """``ratios.md`` / ``ratios.json``: the refined σ68 over the fit's and the CNN's per parameter and 1-mag bin,
    on the stamps where all three are finite, with 16–84% bootstrap intervals (the same resampled stamps for
    the three methods)."""
    from galsurvey.evaluate.metrics import (
        BULGE_DISK_EVALUATED,
        MAG_BINS,
        SERSIC_EVALUATED,
        dispersion,
        parameter_errors,
    )

    specs = BULGE_DISK_EVALUATED if family == "bulge-disk" else SERSIC_EVALUATED
    data = pred.merge(truth, on="stamp_index", suffixes=("", "_true"))
    rng = np.random.default_rng(0)
    rows, table = [], {}
    for spec in specs:
        true = data[spec.truth + "_true" if spec.truth + "_true" in data else spec.truth].to_numpy(float)
        errors = {m: parameter_errors(data[f"{m}_{spec.name}"], true, spec.kind) for m in ("fit", "cnn", "ref")}
        magnitude = data["mag_true" if "mag_true" in data else "mag"].to_numpy(float)
        for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
            use = spec.rows(data) & (magnitude >= lo) & (magnitude < hi)
            use &= np.all([np.isfinite(e) for e in errors.values()], axis=0)
            if use.sum() < 10:
                continue
            e = {m: v[use] for m, v in errors.items()}
            draw = rng.integers(0, use.sum(), (draws, use.sum()))
            cell = {"n": int(use.sum())}
            for other in ("fit", "cnn"):
                ratio = dispersion(e["ref"]) / dispersion(e[other])
                boot = dispersion(e["ref"][draw]) / dispersion(e[other][draw])
                cell[f"ref_over_{other}"] = [float(ratio), *map(float, np.percentile(boot, [16, 84]))]
            table[f"{spec.name}_{lo:g}-{hi:g}"] = cell
            rows.append(f"| {spec.name} | {lo:g}–{hi:g} | {cell['n']} | " + " | ".join(
                "{:.2f} [{:.2f}, {:.2f}]".format(*cell[f"ref_over_{o}"]) for o in ("fit", "cnn")) + " |")
    (out / "ratios.json").write_text(json.dumps(table, indent=1) + "\n")
    (out / "ratios.md").write_text(
        "Refined σ68 over the classical fit's and over the CNN's, stamps all three measured; [16%, 84%] of "
        f"{draws} bootstrap draws. Errors as in metrics.md.\n\n| parameter | mag | n | ref / fit | ref / CNN |\n"
        "|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
