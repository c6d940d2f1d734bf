"""The one-pass survey model set against the single-Sérsic network alone, timed in alternation (issue 12's target).

    python benchmarks/bench_one_pass.py /work/bench/st2k --n 1024 --batches 1024 64 --repeat 8 --sessions 3 \
        [--single-from TREE]

``ModelSet.predict`` of the shipped survey model (told the stamps' noise and PSF: single Sérsic, bulge + disk and
class from one forward pass) and ``Predictor.predict`` of the shipped single-Sérsic network on the same --n
stamps of a store, in passes of each --batches (1024: as ``bench_cnn.py``; 64: as the pipeline's
``galsurvey.infer.FORWARD_BATCH``); fp32 on all cores. ``--single-from`` adds the single-Sérsic network as the
galsurvey source tree TREE runs it (a git worktree of an earlier commit, e.g. the one the issue was filed at).

Each contender runs in a process of its own (the stamps handed over in a .npz) that times one pass when told;
the rounds take the contenders in turn, in a rotating order, so that neither a host whose speed drifts nor the
place in a round biases a ratio, and --sessions start fresh processes (the same model runs a few per cent
faster or slower from one process to the next). Prints each one's median rate and, per ratio, the median and
the quartiles of the per-round ratios: per session, then over all. Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

#: The first argument that makes this script a contender's process (``_worker``) instead of the benchmark.
_WORKER = "--worker"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stamps", help="a stamp store (galsurvey simulate stamps)")
    parser.add_argument("--n", type=int, default=1024)
    parser.add_argument("--batches", type=int, nargs="+", default=[1024, 64])
    parser.add_argument("--repeat", type=int, default=8)
    parser.add_argument("--sessions", type=int, default=3, help="fresh processes for each contender this many "
                        "times (a process's own speed varies by a few per cent)")
    parser.add_argument("--single-from", metavar="TREE", help="also time the single-Sérsic network of this "
                        "galsurvey source tree (its galsurvey/ on PYTHONPATH)")
    args = parser.parse_args()
    from common import machine

    from galsurvey.io.stamps import open_stamps

    store = open_stamps(args.stamps)
    contenders = {"one_pass": ("one_pass", None), "single": ("single", None)}
    if args.single_from:
        contenders["single_from_tree"] = ("single", str(Path(args.single_from).resolve()))
    seconds = {batch: {name: [] for name in contenders} for batch in args.batches}
    with tempfile.TemporaryDirectory() as tmp:
        npz = Path(tmp) / "stamps.npz"
        np.savez(npz, images=np.asarray(store.images[:args.n], dtype=np.float32), psf=np.asarray(store.psf),
                 background_rms=float(store.attrs["noise"]["background_rms"]))
        for session in range(args.sessions):
            workers = {name: _Worker(kind, tree, npz) for name, (kind, tree) in contenders.items()}
            try:
                if session == 0:
                    print(json.dumps({"machine": machine(), "n": args.n, "sessions": args.sessions,
                                      "galsurvey": {name: w.source for name, w in workers.items()}}))
                for batch in args.batches:
                    _round(workers, batch, 0)  # warm up
                    this = {name: [] for name in workers}
                    for r in range(args.repeat):
                        for name, s in _round(workers, batch, r).items():
                            this[name].append(s)
                            seconds[batch][name].append(s)
                    print(json.dumps({"session": session, **_summary(this, args.n, batch)}), flush=True)
            finally:
                for w in workers.values():
                    w.close()
    for batch in args.batches:
        print(json.dumps({"all_sessions": True, **_summary(seconds[batch], args.n, batch)}))


def _round(workers: dict, batch: int, r: int) -> dict:
    """One pass of each worker, starting with the r-th (mod their number)."""
    names = list(workers)
    names = names[r % len(names):] + names[:r % len(names)]
    return {name: workers[name].time(batch) for name in names}


def _summary(seconds: dict, n: int, batch: int) -> dict:
    s = {name: np.array(v) for name, v in seconds.items()}
    summary = {"batch": batch, **{f"{name}_stamps_per_s": round(n / float(np.median(v)), 1) for name, v in s.items()}}
    for name in s:
        if name != "one_pass":
            ratio = s[name] / s["one_pass"]  # one pass's rate over the other's, round by round
            quartiles = [round(float(x), 3) for x in np.percentile(ratio, [25, 75])]
            summary[f"one_pass_over_{name}"] = {"median": round(float(np.median(ratio)), 3), "quartiles": quartiles}
    return summary


class _Worker:
    """A process that loads one contender and times a pass over the stamps each time it is told a batch size."""

    def __init__(self, kind: str, tree: str | None, npz: Path):
        env = dict(os.environ)
        if tree:
            env["PYTHONPATH"] = os.pathsep.join([tree, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        self.proc = subprocess.Popen([sys.executable, __file__, _WORKER, kind, str(npz)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        self.source = self._read()

    def time(self, batch: int) -> float:
        self.proc.stdin.write(f"{batch}\n")
        self.proc.stdin.flush()
        return float(self._read())

    def _read(self) -> str:
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"a benchmark worker stopped (exit status {self.proc.wait()})")
        return line.strip()

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _worker(kind: str, npz: str) -> None:
    """Load ``kind`` (``one_pass`` or ``single``) with the galsurvey on the path, then time passes told on stdin."""
    import time

    import galsurvey
    from galsurvey.nets.device import set_threads
    from galsurvey.nets.predict import Predictor, shipped_model_dir

    set_threads(0)
    data = np.load(npz)
    images = data["images"]
    if kind == "one_pass":
        from galsurvey.nets.predict import Conditions, ModelSet

        model = ModelSet.load(shipped_model_dir("survey"), bf16=False)
        conditions = Conditions(np.full(len(images), float(data["background_rms"])), data["psf"])

        def one(i, batch):
            model.predict(images[i:i + batch], batch_size=batch, conditions=conditions[i:i + batch])
    else:
        model = Predictor.load(shipped_model_dir("sersic"), bf16=False)

        def one(i, batch):
            model.predict(images[i:i + batch], batch_size=batch)

    print(str(Path(galsurvey.__file__).parent), flush=True)
    for line in sys.stdin:
        batch = int(line)
        t0 = time.perf_counter()
        for i in range(0, len(images), batch):
            one(i, batch)
        print(time.perf_counter() - t0, flush=True)


if __name__ == "__main__":
    if sys.argv[1:2] == [_WORKER]:
        _worker(*sys.argv[2:4])
    else:
        main()
