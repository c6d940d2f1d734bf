"""Detection with photutils' deblender and with galsurvey's: same sources, and the time.

    python benchmarks/bench_deblend.py MOSAIC.fits [--repeat 3] [--crop 4096]

Runs the pipeline's background and detection (galsurvey.detect) on the mosaic (or its central CROP x CROP
pixels), deblending in turn with photutils' ``deblend_sources`` (the segments with more than one local
maximum, as before 2026-12-18) and with ``galsurvey.detect.deblend.deblend`` (the default: the same algorithm,
a segment's levels labelled in one call); checks that segmentations and source tables are identical, and
prints the best time of each.
"""

from __future__ import annotations

import argparse
import time
import warnings
from unittest import mock

import numpy as np
from common import detection_inputs

from galsurvey.detect import segment


def photutils_deblend(convolved, segm, labels, slices, *, n_pixels, n_levels, contrast):
    """``galsurvey.detect.deblend.deblend``'s signature around photutils' ``deblend_sources``."""
    from photutils.segmentation import SegmentationImage, deblend_sources

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = deblend_sources(convolved, SegmentationImage(segm), n_pixels=n_pixels, labels=labels,
                              n_levels=n_levels, contrast=contrast, progress_bar=False)
    return out.data, out.deblended_labels


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mosaic")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--crop", type=int, default=0, help="only the central CROP x CROP pixels (0: all)")
    args = parser.parse_args()
    data, image, rms, bad, cfg = detection_inputs(args.mosaic, args.crop, parser.error)
    deblenders = {"photutils deblend_sources": photutils_deblend, "galsurvey.detect.deblend": segment.deblend}
    times = {name: [] for name in deblenders}
    tables = {}
    for _ in range(args.repeat):
        for name, deblender in deblenders.items():
            with mock.patch.object(segment, "deblend", deblender):
                t0 = time.perf_counter()
                det = segment.detect(image, rms, bad, cfg)
                times[name].append(time.perf_counter() - t0)
            tables[name] = det
    first, other = tables.values()
    same = np.array_equal(first.segmentation, other.segmentation) and all(
        np.array_equal(np.asarray(first.table[k]), np.asarray(other.table[k]), equal_nan=True)
        for k in first.table if k != "bbox") and first.table["bbox"] == other.table["bbox"]
    print(f"{args.mosaic}: {data.shape[1]}x{data.shape[0]} px, {len(first.table['x'])} sources, "
          f"{int(np.count_nonzero(first.table['deblended']))} of them deblended; identical: {same}")
    for name, t in times.items():
        print(f"  {name}: detection best {min(t):.2f} s of {len(t)}")


if __name__ == "__main__":
    main()
