"""Source measurement with photutils' SourceCatalog and with galsurvey's: the same columns, and the time.

    python benchmarks/bench_kron.py MOSAIC.fits [--repeat 3] [--crop 4096]

Runs the pipeline's background and detection (galsurvey.detect) on the mosaic (or its central CROP x CROP
pixels), with the exposure time of its EXPTIME card, and keeps what ``detect`` hands the measurement. Then
measures the kept sources in turn with photutils' ``SourceCatalog`` (the columns ``detect`` used to read from
it, as before 2026-12-18) and with ``galsurvey.detect.photometry.source_photometry`` (the default), and prints
the best time of each and the largest relative difference in each column.
"""

from __future__ import annotations

import argparse
import time
import warnings
from unittest import mock

import numpy as np
from astropy.io import fits
from common import detection_inputs

from galsurvey.detect import segment
from galsurvey.detect.photometry import source_photometry

COLUMNS = ("area", "segment_flux", "segment_flux_err", "max_value", "x_centroid", "y_centroid", "semimajor_axis",
           "semiminor_axis", "orientation", "kron_radius", "kron_flux", "kron_flux_err")


def photutils_columns(data, segm, labels, *, convolved, error, mask):
    """``source_photometry``'s columns from photutils' ``SourceCatalog``, as ``detect`` called it."""
    from photutils.segmentation import SegmentationImage, SourceCatalog

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        segmentation = SegmentationImage(segm)
        cat = SourceCatalog(data, segmentation, convolved_data=convolved, error=error, mask=mask)
        cat = cat[np.flatnonzero(np.isin(segmentation.labels, labels))]
        return {key: np.atleast_1d(np.asarray(getattr(getattr(cat, key), "value", getattr(cat, key)), float))
                for key in COLUMNS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mosaic")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--crop", type=int, default=0, help="only the central CROP x CROP pixels (0: all)")
    args = parser.parse_args()
    exposure = fits.getheader(args.mosaic).get("EXPTIME")
    data, image, rms, bad, cfg = detection_inputs(args.mosaic, args.crop, parser.error)
    calls = []

    def record(*call_args, **kwargs):
        calls.append((call_args, kwargs))
        return source_photometry(*call_args, **kwargs)

    with mock.patch.object(segment, "source_photometry", record):
        segment.detect(image, rms, bad, cfg, exposure_time_s=exposure)
    (call_args, kwargs), = calls
    measures = {"photutils SourceCatalog": photutils_columns, "galsurvey.detect.photometry": source_photometry}
    times = {name: [] for name in measures}
    columns = {}
    for _ in range(args.repeat):
        for name, measure in measures.items():
            t0 = time.perf_counter()
            columns[name] = measure(*call_args, **kwargs)
            times[name].append(time.perf_counter() - t0)
    ref, ours = columns.values()
    print(f"{args.mosaic}: {data.shape[1]}x{data.shape[0]} px, {len(call_args[2])} sources measured, "
          f"exposure {exposure} s")
    for name, t in times.items():
        print(f"  {name}: best {min(t):.3f} s of {len(t)}")
    print("  column: largest |ours - photutils| / |photutils|; sources that differ; NaN where photutils' is")
    for key in COLUMNS:
        a, b = np.asarray(ours[key], float), ref[key]
        finite = np.isfinite(b)
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.abs(a[finite] - b[finite]) / np.abs(b[finite])
        worst = np.nanmax(rel) if rel.size else 0.0
        print(f"    {key:17s} {worst:9.2e}  {np.count_nonzero(a[finite] != b[finite]):5d}  "
              f"{np.array_equal(np.isnan(a), np.isnan(b))}")


if __name__ == "__main__":
    main()
