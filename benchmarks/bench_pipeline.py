"""Benchmark of ``galsurvey run``: throughput, peak memory, scaling with workers, baseline cost, accuracy.

Run from the repository root; mosaics are simulated under --workdir once and reused::

    python benchmarks/bench_pipeline.py --workdir /work/data/bench --output docs/benchmark_pipeline.json

For each mosaic side in --sizes: a CANDELS-like mosaic with a weight map (seed = side), then
``galsurvey run`` with the baseline off on a local cluster of --workers processes. Wall time
is end to end (cluster start, every tile, the report), peak memory the largest sum of the
RSS of the run and all its children (sampled every 0.2 s; this benchmark's own process is not counted,
since 2026-12-17: it was, ~0.1–0.2 GiB, before). Then the --speedup-size mosaic
with one worker, the --baseline-size mosaic with ``--baseline all``, and the CNN's accuracy
on the isolated galaxies of the 16384² mosaic against the stamp-level test set
(docs/results/sersic/metrics.json). Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
from common import PeakRSS, machine, run_command

REPO = Path(__file__).resolve().parents[1]


def mosaic(workdir: Path, side: int, weight: bool = True) -> Path:
    path = workdir / f"mosaic{side}.fits"
    if not path.exists():
        subprocess.run([sys.executable, "-m", "galsurvey.cli", "simulate", "mosaic", str(path), "--size", str(side),
                        str(side), "--seed", str(side), *(["--noise-map", "weight"] if weight else []), "--quiet"],
                       check=True)
    return path


def run(path: Path, out: Path, *, workers: int, baseline: str = "none", refine: bool = True) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    weight = path.with_name(path.name.replace(".fits", "_wht.fits"))
    command = [sys.executable, "-m", "galsurvey.cli", "run", str(path), "-o", str(out),
               *(["--weight", str(weight)] if weight.exists() else []), "--workers", str(workers),
               "--baseline", baseline, "--quiet"]
    if not refine:  # the default pipeline with run.refine off: the CNN alone
        from galsurvey.config import PipelineConfig, RunConfig, dump_config

        config = out.with_name(out.name + "-cnn.yaml")
        config.write_text(dump_config(PipelineConfig(run=RunConfig(refine=False))))
        command += ["--config", str(config)]
    with PeakRSS(count_self=False) as mem:
        seconds, printed = run_command(command)
    manifest = json.loads((out / "manifest.json").read_text())
    stages: dict[str, float] = {}
    for entry in manifest["completed"].values():
        for stage, s in entry["seconds"].items():
            stages[stage] = stages.get(stage, 0.0) + s
    n = sum(e["n_objects"] for e in manifest["completed"].values())
    return {"side": int(path.stem.removeprefix("mosaic")), "workers": workers, "baseline": baseline,
            "refine": refine, "objects": n,
            "tiles": manifest["n_tiles"], "seconds": round(seconds, 1), "objects_per_s": round(n / seconds, 1),
            "peak_rss_gib": round(mem.peak_gib, 2), "rss_at_peak_gib": mem.at_peak, "peak_s": mem.peak_s,
            "each_peak_gib": mem.each_peak,
            "printed": printed, "task_seconds": {k: round(v, 1) for k, v in stages.items()}}


def accuracy(path: Path, out: Path) -> dict:
    from galsurvey.config import PipelineConfig
    from galsurvey.evaluate import mosaic_accuracy

    catalog = pd.read_parquet(out / "catalog.parquet")
    truth = pd.read_parquet(path.with_name(path.name.replace(".fits", "_truth.parquet")))
    side = int(path.stem.removeprefix("mosaic"))
    result = mosaic_accuracy(catalog, truth, side, side,
                             pixel_scale_arcsec=PipelineConfig().instrument.pixel_scale_arcsec)
    stamps = json.loads((REPO / "docs/results/sersic/metrics.json").read_text())["overall"]
    compared = [k for k in result["overall"] if k in stamps]  # the CNN's (the stamp test set has no ref_*)
    result["stamp_dispersion"] = {k: stamps[k]["dispersion"] for k in compared}
    result["ratio_to_stamps"] = {k: result["overall"][k]["dispersion"] / stamps[k]["dispersion"] for k in compared}
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/galsurvey-bench"))
    parser.add_argument("--sizes", type=int, nargs="*", default=[8192, 16384, 24576])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--speedup-size", type=int, default=8192, help="side of the 1- vs 2-worker comparison")
    parser.add_argument("--baseline-size", type=int, default=1024, help="side of the --baseline all run (0 to skip)")
    parser.add_argument("--scale", type=int, default=0,
                        help="side of a mosaic without weight map to simulate (timed) and run, e.g. 40000 (0 to skip)")
    parser.add_argument("--without-refine", action="store_true",
                        help="also run each --sizes mosaic with run.refine off (the CNN alone, no ref_* columns)")
    parser.add_argument("--only-without-refine", action="store_true",
                        help="run each --sizes mosaic only with run.refine off")
    parser.add_argument("--output", type=Path, default=None, help="also write the results as JSON here")
    args = parser.parse_args()

    from galsurvey import __version__

    args.workdir.mkdir(parents=True, exist_ok=True)
    results = {"galsurvey_version": __version__, "date": time.strftime("%Y-%m-%d"), "machine": machine(),
               "command": " ".join(["python", "benchmarks/bench_pipeline.py", *sys.argv[1:]]), "runs": []}

    def record(entry):
        results["runs"].append(entry)
        print(json.dumps(entry), flush=True)
        if args.output:
            args.output.write_text(json.dumps(results, indent=2) + "\n")

    for side in args.sizes:
        path = mosaic(args.workdir, side)
        out = args.workdir / f"run{side}"
        if not args.only_without_refine:
            record(run(path, out, workers=args.workers))
            if side == 16384:
                results["accuracy_16384"] = accuracy(path, out)
        if args.without_refine or args.only_without_refine:
            record(run(path, args.workdir / f"run{side}-cnn", workers=args.workers, refine=False))
            if side == 16384:
                results["accuracy_16384_cnn"] = accuracy(path, args.workdir / f"run{side}-cnn")
    if args.speedup_size:
        path = mosaic(args.workdir, args.speedup_size)
        many = next((r for r in results["runs"] if r["side"] == args.speedup_size and r["workers"] == args.workers
                     and r["baseline"] == "none" and r["refine"]), None)
        one = run(path, args.workdir / "run-1worker", workers=1)
        record(one)
        if many is None:
            many = run(path, args.workdir / "run-n", workers=args.workers)
            record(many)
        results["speedup"] = {"side": args.speedup_size, "workers": args.workers,
                              "ratio": round(one["seconds"] / many["seconds"], 2)}
    if args.baseline_size:
        path = mosaic(args.workdir, args.baseline_size)
        off = run(path, args.workdir / "run-base-none", workers=args.workers)
        on = run(path, args.workdir / "run-base-all", workers=args.workers, baseline="all")
        record(off)
        record(on)
        fits = pd.read_parquet(args.workdir / "run-base-all" / "catalog.parquet")
        fitted = fits[fits.fit_status.notna()]
        results["baseline_cost"] = {
            "side": args.baseline_size, "objects": len(fits), "fitted": len(fitted),
            "extra_wall_s_per_object": round((on["seconds"] - off["seconds"]) / max(len(fits), 1), 3),
            "fit_seconds_per_object_one_core": round(float(fitted.fit_time_s.mean()), 3),
            "fit_status": fitted.fit_status.value_counts().to_dict()}
    if args.scale:
        simulated = not (args.workdir / f"mosaic{args.scale}.fits").exists()
        t0 = time.perf_counter()
        with PeakRSS() as mem:
            path = mosaic(args.workdir, args.scale, weight=False)
        if simulated:  # (an existing mosaic is used as it is)
            results["scale_simulation"] = {"side": args.scale, "seconds": round(time.perf_counter() - t0, 1),
                                           "peak_rss_gib": round(mem.peak_gib, 2),
                                           "file_gib": round(path.stat().st_size / 2**30, 2)}
        record(run(path, args.workdir / f"run{args.scale}", workers=args.workers))
    if args.output:
        args.output.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps({k: v for k, v in results.items() if k != "runs"}, indent=2))


if __name__ == "__main__":
    main()
