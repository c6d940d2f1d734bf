"""Detection with and without the screens before deblending: same sources, and the time.

    python benchmarks/bench_deblend.py MOSAIC.fits [--repeat 3] [--crop 4096]

Runs the pipeline's background and detection (galsurvey.detect) on the whole mosaic three times per repeat:
giving photutils' deblend_sources every segment, only those with more than one local maximum
(galsurvey.detect.segment.peak_counts), and only those of these that multi-threshold deblending can split
(galsurvey.detect.segment.splittable: the default); checks that segmentations and source tables are identical,
and prints the times.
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
    parser.add_argument("--crop", type=int, default=0, help="only the central CROP x CROP pixels (0: all)")
    args = parser.parse_args()
    data = fits.getdata(args.mosaic, memmap=True)
    if args.crop:
        if args.crop > min(data.shape):
            parser.error(f"--crop {args.crop} is larger than the {data.shape[1]}x{data.shape[0]} mosaic")
        y0, x0 = (data.shape[0] - args.crop) // 2, (data.shape[1] - args.crop) // 2
        data = data[y0:y0 + args.crop, x0:x0 + args.crop]
    data = np.asarray(data, dtype=np.float32)
    cfg = DetectionConfig()
    bad = ~np.isfinite(data)
    bkg, rms = segment.background_maps(data, bad, (0, 0), cfg)
    image = np.where(bad, np.nan, data - bkg).astype(np.float32)
    several = lambda convolved, segm, labels, slices: np.full(len(labels), 2)  # noqa: E731
    every = lambda convolved, segm, labels, slices, **levels: np.ones(len(labels), bool)  # noqa: E731
    screens = {"deblend every segment": (several, every), "only several peaks": (segment.peak_counts, every),
               "several peaks and splittable": (segment.peak_counts, segment.splittable)}
    times = {name: [] for name in screens}
    tables = {}
    for _ in range(args.repeat):
        for name, (peaks, split) in screens.items():
            with mock.patch.object(segment, "peak_counts", peaks), mock.patch.object(segment, "splittable", split):
                t0 = time.perf_counter()
                det = segment.detect(image, rms, bad, cfg)
                times[name].append(time.perf_counter() - t0)
            tables[name] = det
    first, *others = tables.values()
    same = all(np.array_equal(first.segmentation, other.segmentation)
               and all(np.array_equal(np.asarray(first.table[k]), np.asarray(other.table[k]), equal_nan=True)
                       for k in first.table if k != "bbox")
               for other in others)
    print(f"{args.mosaic}: {data.shape[1]}x{data.shape[0]} px, {len(first.table['x'])} sources; identical: {same}")
    for name, t in times.items():
        print(f"  {name}: best {min(t):.2f} s of {len(t)}")


if __name__ == "__main__":
    main()
