"""The one-pass survey model set against the single-Sérsic network alone, timed in alternation (issue 12's target).

    python benchmarks/bench_one_pass.py /work/bench/st2k --n 1024 --batches 1024 64 --repeat 8

``ModelSet.predict`` of the shipped survey model (told the stamps' noise and PSF: single Sérsic, bulge + disk and
class from one forward pass) and ``Predictor.predict`` of the shipped single-Sérsic network on the same --n
stamps of a store, in passes of each --batches (1024: as ``bench_cnn.py``; 64: as the pipeline's
``galsurvey.infer.FORWARD_BATCH``), one after the other --repeat times; fp32 on all cores. Prints each one's
median rate and the median of the per-repeat ratio (one-pass over single): alternating keeps a host whose speed
drifts from biasing it. Not a test.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from common import machine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stamps", help="a stamp store (galsurvey simulate stamps)")
    parser.add_argument("--n", type=int, default=1024)
    parser.add_argument("--batches", type=int, nargs="+", default=[1024, 64])
    parser.add_argument("--repeat", type=int, default=8)
    args = parser.parse_args()

    from galsurvey.io.stamps import open_stamps
    from galsurvey.nets.device import set_threads
    from galsurvey.nets.predict import Conditions, ModelSet, Predictor, shipped_model_dir

    threads = set_threads(0)
    store = open_stamps(args.stamps)
    images = np.asarray(store.images[:args.n])
    conditions = Conditions(np.full(len(images), float(store.attrs["noise"]["background_rms"])), store.psf)
    one_pass = ModelSet.load(shipped_model_dir("survey"), bf16=False)
    single = Predictor.load(shipped_model_dir("sersic"), bf16=False)

    def seconds(batch: int, told: bool) -> float:
        t0 = time.perf_counter()
        for i in range(0, len(images), batch):
            if told:
                one_pass.predict(images[i:i + batch], batch_size=batch, conditions=conditions[i:i + batch])
            else:
                single.predict(images[i:i + batch], batch_size=batch)
        return time.perf_counter() - t0

    print(json.dumps({"machine": machine(), "threads": threads, "n": len(images)}))
    for batch in args.batches:
        for told in (True, False):  # warm up
            seconds(batch, told)
        pairs = np.array([(seconds(batch, True), seconds(batch, False)) for _ in range(args.repeat)])
        print(json.dumps({"batch": batch, "one_pass_stamps_per_s": round(len(images) / np.median(pairs[:, 0]), 1),
                          "single_sersic_stamps_per_s": round(len(images) / np.median(pairs[:, 1]), 1),
                          "ratio_one_pass_over_single": round(float(np.median(pairs[:, 1] / pairs[:, 0])), 3)}))


if __name__ == "__main__":
    main()
