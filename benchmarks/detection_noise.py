"""False detections on blank sky for three noise correlations, with the detection threshold in either unit.

    python benchmarks/detection_noise.py [--fields 4] [--size 2048] [-o docs/results/detection_noise.json]

Blank fields (noise only, at the CANDELS-Wide rms) of white noise, of galsurvey's CANDELS-like drizzled noise
(``galsurvey.sim.noise``) and of white noise smoothed by [1/4, 1/2, 1/4] along each axis (the noise of
``independent_stamps.py`` and ``independent_fields.py``), each through the pipeline's background, detection and
deblending (``galsurvey.cutouts.find_sources``, the default detection configuration) twice: with the threshold at
1.5 times the per-pixel rms (galsurvey until 2026-12-23: ``smoothed_noise_ratio`` 1 with
``threshold_smoothed_sigma`` 1.5) and at the default 3.66 times the smoothed noise measured on the field
(``galsurvey.detect.noise.smoothed_noise_ratio``). Every detection is false. Prints a table and writes JSON.
Not a test.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from common import machine
from independent_stamps import WIDE_RMS, correlated_noise

from galsurvey.config import PipelineConfig
from galsurvey.cutouts import find_sources
from galsurvey.detect.noise import expected_ratio, smoothed_noise_ratio
from galsurvey.sim.noise import NoiseField, correlation_function, kernel_correlation

KINDS = ("white", "galsurvey", "quarter")


def draw(kind: str, size: int, rng: np.random.Generator, config: PipelineConfig) -> np.ndarray:
    """A blank (size, size) field of ``kind`` noise at the Wide rms, e-/s, float32."""
    if kind == "white":
        field = WIDE_RMS * rng.standard_normal((size, size))
    elif kind == "galsurvey":
        field = NoiseField(config.noise, WIDE_RMS).draw((size, size), rng)
    else:
        field = correlated_noise((size, size), WIDE_RMS, rng)
    return field.astype(np.float32)


def correlation(kind: str, config: PipelineConfig) -> np.ndarray:
    """The pixel correlation of ``kind`` noise (centre 1)."""
    if kind == "white":
        return np.ones((1, 1))
    if kind == "galsurvey":
        return correlation_function(config.noise)
    return kernel_correlation(np.outer([0.25, 0.5, 0.25], [0.25, 0.5, 0.25]))


def count(field: np.ndarray, config: PipelineConfig, noise_ratio: float) -> int:
    """Detections in ``field`` with the threshold ``threshold_smoothed_sigma * noise_ratio`` times the rms."""
    size = field.shape[0]
    sources = find_sources(field.copy(), np.zeros(field.shape, bool), None, (0, 0), (size, size), config.detection,
                           None, noise_ratio=noise_ratio)
    return len(sources.x)


def _reader(field: np.ndarray):
    """``read(x0, y0, x1, y1)`` of a blank field, as :func:`galsurvey.detect.noise.smoothed_noise_ratio` takes."""
    bad = np.zeros(field.shape, bool)
    return lambda x0, y0, x1, y1: (field[y0:y1, x0:x1], bad[y0:y1, x0:x1], None)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fields", type=int, default=4, help="blank fields per noise kind")
    parser.add_argument("--size", type=int, default=2048, help="field side, pixels")
    parser.add_argument("--seed", type=int, default=17)
    parser.add_argument("-o", "--output", type=Path, default=Path("docs/results/detection_noise.json"))
    args = parser.parse_args(argv)
    config = PipelineConfig()
    det = config.detection
    old = 1.5 / det.threshold_smoothed_sigma  # the noise_ratio that puts the threshold at 1.5 x the rms
    area = args.fields * (args.size * config.instrument.pixel_scale_arcsec / 60.0) ** 2
    rows = {}
    for kind in KINDS:
        rng = np.random.default_rng([args.seed, KINDS.index(kind)])
        ratios, n_old, n_new, t0 = [], 0, 0, time.perf_counter()
        for _ in range(args.fields):
            field = draw(kind, args.size, rng, config)
            ratio, _ = smoothed_noise_ratio(_reader(field), field.shape, det)
            ratios.append(ratio)
            n_old += count(field, config, old)
            n_new += count(field, config, ratio)
        rows[kind] = {"expected_ratio": expected_ratio(correlation(kind, config), det.kernel_fwhm_px),
                      "measured_ratio": ratios,
                      "old": {"threshold_rms": 1.5, "threshold_smoothed_sigma": 1.5 / float(np.mean(ratios)),
                              "per_arcmin2": n_old / area},
                      "new": {"threshold_rms": det.threshold_smoothed_sigma * float(np.mean(ratios)),
                              "threshold_smoothed_sigma": det.threshold_smoothed_sigma, "per_arcmin2": n_new / area},
                      "seconds": time.perf_counter() - t0}
        r = rows[kind]
        print(f"{kind:10s} ratio {r['expected_ratio']:.3f} expected, {np.mean(ratios):.3f} measured "
              f"({min(ratios):.3f}-{max(ratios):.3f}); false detections per arcmin²: "
              f"{r['old']['per_arcmin2']:.2f} at 1.5 rms ({r['old']['threshold_smoothed_sigma']:.2f} σ smoothed), "
              f"{r['new']['per_arcmin2']:.2f} at {det.threshold_smoothed_sigma} σ smoothed "
              f"({r['new']['threshold_rms']:.2f} rms)", flush=True)
    doc = {"command": "python benchmarks/detection_noise.py " + " ".join(argv or []),
           "machine": machine(), "date": time.strftime("%Y-%m-%d"),
           "fields": args.fields, "size_px": args.size, "area_arcmin2": area,
           "detection": dataclasses.asdict(det), "kinds": rows}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
