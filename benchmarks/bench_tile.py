"""One process running the pipeline's tile task on tiles of a mosaic: time per stage and peak memory per tile.

    python benchmarks/bench_tile.py /work/bench/mosaic16384.fits --weight /work/bench/mosaic16384_wht.fits \
        --tiles 18 27 36 45 --forward-batch 256 64 --trim on off --repeat 2 [--without-refine]

What a Dask worker of ``galsurvey run`` does, without the cluster: ``process_tile`` of each tile in turn
(writing into a scratch run directory), with each ``--forward-batch`` (stamps per network pass,
``galsurvey.infer.FORWARD_BATCH``) and each ``--trim`` (the heap given back after each tile,
``galsurvey.cluster.trim_heap``, or not) in turn, repeated. Prints the summed seconds per stage and the largest RSS
of this process while the tiles ran, and the CNN stage's parts: the network (``ModelSet.predict``: the stretch, the
forward pass, the errors' calibration) and its consistency check (rendering each answer, ``cnn_chi2nu``); with the
refinement, the refined fits. Start it with the workers' glibc settings to see what a worker sees
(``MALLOC_TRIM_THRESHOLD_=67108864 MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_ARENA_MAX=2``,
``galsurvey.cluster.WORKER_ENVIRON``); the network runs on ``--threads`` threads (1: as each of the two local
workers on 2 cores). Not a test.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import shutil
import tempfile
import time
from pathlib import Path
from unittest import mock

from common import PeakRSS, machine

from galsurvey import infer
from galsurvey.config import PipelineConfig, RunConfig
from galsurvey.pipeline import driver, tile
from galsurvey.pipeline.inputs import prepare_inputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mosaic")
    parser.add_argument("--weight", default=None)
    parser.add_argument("--tiles", type=int, nargs="+", default=[18, 27, 36, 45])
    parser.add_argument("--forward-batch", type=int, nargs="+", default=[256, 64])
    parser.add_argument("--trim", nargs="+", choices=["on", "off"], default=["on"])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads, as a worker of that many threads")
    parser.add_argument("--without-refine", action="store_true", help="run.refine off (the CNN alone)")
    args = parser.parse_args()
    print(json.dumps({"machine": machine(), "tiles": args.tiles, "refine": not args.without_refine}))
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(args.repeat):
            for forward, trim in itertools.product(args.forward_batch, args.trim):
                out = Path(scratch) / "run"
                shutil.rmtree(out, ignore_errors=True)
                out.mkdir()
                inputs = prepare_inputs(args.mosaic, out, weight=args.weight,
                                        config=PipelineConfig(run=RunConfig(refine=not args.without_refine)))
                driver._new_stores(out, inputs)
                tiles = driver._tiles_of(inputs)
                seconds: dict[str, float] = {}
                parts: dict[str, float] = {}
                with _timed(parts), mock.patch.object(infer, "FORWARD_BATCH", forward), \
                        mock.patch.object(tile, "trim_heap", tile.trim_heap if trim == "on" else lambda: None), \
                        mock.patch.object(tile, "_worker_threads", lambda: args.threads), PeakRSS(0.01) as peak:
                    for index in args.tiles:
                        for stage, s in tile.process_tile(tiles[index], inputs).seconds.items():
                            seconds[stage] = seconds.get(stage, 0.0) + s
                print(json.dumps({"repeat": repeat, "forward_batch": forward, "trim": trim,
                                  "seconds": {k: round(v, 2) for k, v in seconds.items()},
                                  "cnn_parts": {k: round(v, 2) for k, v in parts.items()},
                                  "peak_rss_gib": round(peak.peak_gib, 2)}), flush=True)


@contextlib.contextmanager
def _timed(seconds: dict):
    """Add the wall time of the CNN stage's parts to ``seconds`` while the block runs."""
    from galsurvey.nets.predict import ModelSet

    def timer(name, function):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - start
        return timed

    with mock.patch.object(ModelSet, "predict", timer("network", ModelSet.predict)), \
            mock.patch.object(infer, "_render_predictions", timer("check", infer._render_predictions)), \
            mock.patch.object(infer, "chi2nu", timer("check", infer.chi2nu)), \
            mock.patch.object(infer, "_refine", timer("refine", infer._refine)):
        yield


if __name__ == "__main__":
    main()
