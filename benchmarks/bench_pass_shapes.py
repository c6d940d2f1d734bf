"""What the batch sizes of the network's passes leave in a process: RSS after passes of every size from 1 to 64.

    python benchmarks/bench_pass_shapes.py [--output docs/benchmark_pass_shapes.json]

A pipeline worker runs the default (one-pass survey) network on passes of up to ``FORWARD_BATCH`` stamps, and
the last pass of each tile may have any size; oneDNN keeps the kernels it built for each input shape. For
``PASS_MULTIPLE`` 1 (no padding) and the shipped value (passes padded to a multiple of it), this process runs
a pass of 64 stamps, then one of each size from 1 to 64 in turn, twice, giving the heap back after each pass
(``galsurvey.cluster.trim_heap``, as the tile task does), and prints its RSS and the seconds the passes took.
One torch thread, as each of the two local workers on 2 cores. Each setting runs in a fresh process started
with the workers' glibc settings (``galsurvey.cluster.WORKER_ENVIRON``). Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from common import machine


def measure(multiple: int) -> dict:
    import numpy as np
    import psutil
    import torch

    from galsurvey.cluster import trim_heap
    from galsurvey.config import PipelineConfig
    from galsurvey.nets import predict
    from galsurvey.nets.predict import Conditions, ModelSet
    from galsurvey.sim.psf import build_psf

    torch.set_num_threads(1)
    predict.PASS_MULTIPLE = multiple
    net = ModelSet.load().predictors[0]
    rng = np.random.default_rng(1)
    x = torch.from_numpy(rng.normal(0, 0.1, (64, 1, 128, 128)).astype(np.float32))
    conditions = Conditions(np.full(64, 0.005), build_psf(PipelineConfig().instrument).image)
    process = psutil.Process()

    def passes(sizes) -> float:
        t0 = time.perf_counter()
        for n in sizes:
            with torch.inference_mode():
                net.predict_preprocessed(x[:n], batch_size=64, conditions=conditions[np.arange(n)])
            trim_heap()
        return time.perf_counter() - t0

    passes([64])
    start = process.memory_info().rss
    seconds = [passes(range(1, 65)) for _ in range(2)]
    return {"pass_multiple": multiple, "rss_after_one_pass_mib": round(start / 2**20),
            "rss_after_every_size_mib": round(process.memory_info().rss / 2**20),
            "seconds_per_round_of_64_passes": [round(s, 2) for s in seconds]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=None, help="also write the results as JSON here")
    parser.add_argument("--multiple", type=int, default=None, help=argparse.SUPPRESS)  # (the child process)
    args = parser.parse_args()
    if args.multiple is not None:
        print(json.dumps(measure(args.multiple)))
        return
    from galsurvey.cluster import WORKER_ENVIRON
    from galsurvey.nets.predict import PASS_MULTIPLE

    env = {**os.environ, **{key.rsplit(".", 1)[1]: str(v) for key, v in WORKER_ENVIRON.items()}}
    runs = []
    for multiple in (1, PASS_MULTIPLE):
        out = subprocess.run([sys.executable, __file__, "--multiple", str(multiple)], env=env, check=True,
                             capture_output=True, text=True).stdout
        runs.append(json.loads(out.splitlines()[-1]))
        print(json.dumps(runs[-1]), flush=True)
    result = {"machine": machine(), "date": time.strftime("%Y-%m-%d"),
              "command": "python benchmarks/bench_pass_shapes.py" + (f" --output {args.output}" if args.output else ""),
              "runs": runs}
    if args.output:
        args.output.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
