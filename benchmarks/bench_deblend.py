"""Detection with and without skipping the deblending of single-peak segments: same sources, and the time.

    python benchmarks/bench_deblend.py MOSAIC.fits [--repeat 3]

Runs the pipeline's background and detection (galsurvey.detect) on the whole mosaic twice per repeat, once
deblending every segment (as before the skip) and once only the segments with more than one local maximum
(galsurvey.detect.segment.peak_counts), checks that the source tables are identical, and prints the times.
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import numpy as np
from astropy.io import fits

from galsurvey.config import DetectionConfig
from galsurvey.detect import segment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mosaic")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    data = fits.getdata(args.mosaic).astype(np.float32)
    cfg = DetectionConfig()
    bad = ~np.isfinite(data)
    bkg, rms = segment.background_maps(data, bad, (0, 0), cfg)
    image = np.where(bad, np.nan, data - bkg).astype(np.float32)
    every = lambda convolved, segm, max_label: np.full(max_label + 1, 2)  # noqa: E731
    times = {"deblend every segment": [], "skip single-peak segments": []}
    tables = {}
    for _ in range(args.repeat):
        for name in times:
            patch = mock.patch.object(segment, "peak_counts", every) if name.startswith("deblend") \
                else mock.patch.object(segment, "peak_counts", segment.peak_counts)
            with patch:
                t0 = time.perf_counter()
                det = segment.detect(image, rms, bad, cfg)
                times[name].append(time.perf_counter() - t0)
            tables[name] = det
    a, b = tables.values()
    same = (np.array_equal(a.segmentation > 0, b.segmentation > 0)
            and all(np.array_equal(np.asarray(a.table[k]), np.asarray(b.table[k]), equal_nan=True)
                    for k in a.table if k not in ("bbox",)))
    print(f"{args.mosaic}: {data.shape[1]}x{data.shape[0]} px, {len(a.table['x'])} sources; identical: {same}")
    for name, t in times.items():
        print(f"  {name}: best {min(t):.2f} s of {len(t)}")


if __name__ == "__main__":
    main()
