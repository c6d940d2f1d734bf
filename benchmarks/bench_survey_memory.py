"""Peak memory of ``galsurvey run`` on a survey of 1, 2 and 4 fields of 16384² (issue 13: flat in survey size).

    python benchmarks/bench_survey_memory.py --workdir /work/bench --fields 1 2 4 \
        --output docs/benchmark_survey_memory.json

The fields are copies of one simulated 16384² mosaic (bench_pipeline.py's, seed 16384) and its weight
map, each moved to its own patch of sky (CRVAL1 shifted by 2° per field: no overlaps, so every object
is kept), written once under --workdir. For each count a survey YAML lists the first fields and
``galsurvey run`` runs it with the default pipeline on --workers local workers, baseline off; the peak is
the largest sum of the RSS of the run and all its children (sampled every 0.2 s; not this benchmark's own
process since 2026-12-17, ~0.1–0.2 GiB), when it was (and what the run printed when: tiles, survey
catalog, HATS), with the wall time and the number of objects. Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from astropy.io import fits
from bench_pipeline import mosaic
from common import PeakRSS, machine, run_command

#: Sky offset between the fields (degrees of RA): far more than a 16384² field's 16.4′.
FIELD_STEP_DEG = 2.0


def field_files(workdir: Path, side: int, count: int) -> list[dict]:
    """The survey's fields: field 0 is the simulated mosaic itself, the others copies moved on the sky."""
    base = mosaic(workdir, side)
    weight = base.with_name(base.name.replace(".fits", "_wht.fits"))
    fields = [{"name": "f0", "mosaic": str(base), "weight": str(weight)}]
    for k in range(1, count):
        out = {"name": f"f{k}", "mosaic": str(workdir / f"field{side}_{k}.fits"),
               "weight": str(workdir / f"field{side}_{k}_wht.fits")}
        for src, dst in ((base, out["mosaic"]), (weight, out["weight"])):
            if not Path(dst).exists():
                with fits.open(src, memmap=True) as hdul:
                    header = hdul[0].header.copy()
                    header["CRVAL1"] = (header["CRVAL1"] + FIELD_STEP_DEG * k) % 360.0
                    fits.PrimaryHDU(np.asarray(hdul[0].data), header=header).writeto(dst)
        fields.append(out)
    return fields


def run_survey(workdir: Path, fields: list[dict], workers: int) -> dict:
    survey = workdir / f"survey{len(fields)}.yaml"
    survey.write_text(yaml.safe_dump({"fields": fields}))
    out = workdir / f"run-survey{len(fields)}"
    shutil.rmtree(out, ignore_errors=True)
    command = [sys.executable, "-m", "galsurvey.cli", "run", str(survey), "-o", str(out), "--workers", str(workers),
               "--baseline", "none", "--quiet"]
    with PeakRSS(count_self=False) as mem:
        seconds, printed = run_command(command)
    import pyarrow.parquet as pq

    n = pq.ParquetDataset(out / "catalog.parquet").read(columns=["object_id"]).num_rows
    for cutouts in (out / "fields").glob("*/cutouts.zarr"):  # (the disk; the catalogs stay)
        shutil.rmtree(cutouts)
    return {"fields": len(fields), "objects": n, "seconds": round(seconds, 1),
            "objects_per_s": round(n / seconds, 1), "peak_rss_gib": round(mem.peak_gib, 2),
            "rss_at_peak_gib": mem.at_peak, "peak_s": mem.peak_s,
            "each_peak_gib": mem.each_peak, "printed": printed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/galsurvey-bench"))
    parser.add_argument("--side", type=int, default=16384)
    parser.add_argument("--fields", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--output", type=Path, default=None)
    args = parser.parse_args()
    from galsurvey import __version__

    args.workdir.mkdir(parents=True, exist_ok=True)
    results = {"galsurvey_version": __version__, "date": time.strftime("%Y-%m-%d"), "machine": machine(),
               "command": " ".join(["python", "benchmarks/bench_survey_memory.py", *sys.argv[1:]]), "runs": []}
    fields = field_files(args.workdir, args.side, max(args.fields))
    for count in args.fields:
        entry = run_survey(args.workdir, fields[:count], args.workers)
        results["runs"].append(entry)
        print(json.dumps(entry), flush=True)
        if args.output:
            args.output.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
