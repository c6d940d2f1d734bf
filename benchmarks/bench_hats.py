"""Time ``catalog.hats/`` of a finished run at several finest HEALPix orders (hats-import's ``highest_healpix_order``).

    python benchmarks/bench_hats.py /work/bench/s15new/run16384 --orders 10 9 8 --workers 2

For each order, ``galsurvey.io.hats.write_hats`` of the run's Parquet parts twice on a new local cluster of
``--workers`` processes (the first time on workers that have not yet imported hats-import, as after a run's
tiles; the second on warm workers), then the catalog's partitions and skymap order. This process imports
hats-import before any is timed (~3 s), so that no order pays for it. The catalog is written
into a scratch copy of the run's ``catalog.parquet/`` (the run itself is not touched). Not a test.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from common import machine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a galsurvey run directory (with catalog.parquet/)")
    parser.add_argument("--orders", type=int, nargs="+", default=[10, 9])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    import hats_import.pipeline  # noqa: F401  (the driver's import, once for all orders)

    from galsurvey.cluster import connect
    from galsurvey.io.hats import write_hats

    print(json.dumps({"machine": machine(), "run": str(args.run), "workers": args.workers}))
    with tempfile.TemporaryDirectory() as scratch:
        copy = Path(scratch) / "run"
        shutil.copytree(args.run / "catalog.parquet", copy / "catalog.parquet")
        for order in args.orders:
            with connect(workers=args.workers, echo=lambda _: None) as client:
                seconds = []
                for _ in range(2):
                    t0 = time.perf_counter()
                    hats = write_hats(copy, client=client, orders=(order, order + 1))
                    seconds.append(round(time.perf_counter() - t0, 2))
            properties = dict(line.split("=", 1) for line in (hats / "hats.properties").read_text().splitlines()
                              if "=" in line)
            print(json.dumps({"order": order, "seconds_cold_warm": seconds,
                              "partitions": (hats / "partition_info.csv").read_text().split()[1:],
                              "skymap_order": properties.get("hats_skymap_order")}), flush=True)


if __name__ == "__main__":
    main()
