"""Benchmark of the simulator: stamp-set and mosaic throughput and peak memory.

Run from the repository root (it writes under --workdir, which it removes at the end)::

    python benchmarks/bench_simulate.py --stamps 30000 --mosaic 16384 --workdir /tmp/galsurvey-bench

Peak memory is the largest sum of the resident set sizes of this process and all its
children (the Dask worker processes), sampled every 0.2 s. Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from common import PeakRSS, machine


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stamps", type=int, default=30000, help="stamps to simulate (0 to skip)")
    parser.add_argument("--mosaic", type=int, default=16384, help="mosaic side in pixels (0 to skip)")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/galsurvey-bench"))
    parser.add_argument("--output", type=Path, default=None, help="also write the results as JSON here")
    args = parser.parse_args()

    from galsurvey import __version__
    from galsurvey.sim.mosaic import simulate_mosaic
    from galsurvey.sim.stamps import simulate_stamps

    shutil.rmtree(args.workdir, ignore_errors=True)
    args.workdir.mkdir(parents=True)
    results = {"galsurvey_version": __version__, "date": time.strftime("%Y-%m-%d"),
               "machine": machine()}
    if args.stamps:
        with PeakRSS() as mem:
            t0 = time.perf_counter()
            simulate_stamps(args.workdir / "stamps", args.stamps, seed=1, progress=False)
            dt = time.perf_counter() - t0
        results["stamps"] = {"n": args.stamps, "seconds": round(dt, 1), "stamps_per_s": round(args.stamps / dt, 1),
                             "peak_rss_gib": round(mem.peak_gib, 2)}
        print(json.dumps(results["stamps"]), flush=True)
    if args.mosaic:
        with PeakRSS() as mem:
            t0 = time.perf_counter()
            sim = simulate_mosaic(args.workdir / "mosaic.fits", args.mosaic, args.mosaic, seed=1, progress=False)
            dt = time.perf_counter() - t0
        results["mosaic"] = {"side": args.mosaic, "objects": sim.n_objects, "seconds": round(dt, 1),
                             "peak_rss_gib": round(mem.peak_gib, 2),
                             "file_gib": round((args.workdir / "mosaic.fits").stat().st_size / 2**30, 2)}
        print(json.dumps(results["mosaic"]), flush=True)
    shutil.rmtree(args.workdir, ignore_errors=True)
    if args.output:
        args.output.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
