"""The one-pass model's ±1σ coverage on a cutout set drawn like its training sets, per noise range and magnitude.

    python benchmarks/coverage_by_noise.py MODEL_DIR STORE [STORE ...]

For each cutout store (e.g. data/cut_val, on which the card's error factors were fitted, and data/cut_cal510,
which they never saw), the share of the single Sérsics whose truth lies within the card-calibrated ±1σ
(``sigma_scale`` overlaid by ``sigma_scale_cells``, as ``Predictor`` applies them) for mag, re, n and q,
split by background rms in units of CANDELS-Wide's and into 18-23 mag and fainter. Prints a markdown table.
Tells a calibration that does not carry to new data of the same kind from one that does but meets other
data (the conditions sweep's fixed-condition sets, docs/results.md). Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse

import numpy as np
from common import noise_ranges, outputs_on

from galsurvey.nets import train as T
from galsurvey.nets.conditions import cell_sigma_scale
from galsurvey.nets.predict import Predictor

MAG_RANGES = ((18.0, 23.0), (23.0, 30.0))
PARAMETERS = ("mag", "re", "n", "q")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model_dir")
    parser.add_argument("stores", nargs="+")
    args = parser.parse_args()
    predictor = Predictor.load(args.model_dir, bf16=False)
    print("| store | noise / Wide | mag range | single Sérsics | " + " | ".join(f"{p} cov" for p in PARAMETERS) + " |")
    print("|---|---|---|---|" + "---|" * len(PARAMETERS))
    for store in args.stores:
        task, data, outputs = outputs_on(predictor, store)
        scale = dict(predictor.card["sigma_scale"])  # overlaid by the cells' factors, as Predictor does
        scale.update(cell_sigma_scale(predictor.card["sigma_scale_cells"], data.background_rms,
                                      data.psf_fwhm_arcsec, task.predicted_magnitude(outputs.numpy())))
        for name, in_range in noise_ranges(data.background_rms):
            for mag_lo, mag_hi in MAG_RANGES:
                rows = in_range & (data.mag >= mag_lo) & (data.mag < mag_hi)
                coverage = {key.split(".", 1)[1]: (float(np.mean(np.abs(err) <= sigma)), len(err))
                            for key, err, sigma in T._errors_and_sigmas(outputs, data, task, scale, rows_of=rows)
                            if key.startswith("sersic.") and len(err)}
                if "mag" not in coverage:  # no single Sérsic here
                    continue
                print(f"| {store} | {name} | {mag_lo:g}–{mag_hi:g} | {coverage['mag'][1]} | "
                      + " | ".join(f"{coverage[p][0]:.2f}" for p in PARAMETERS) + " |")

if __name__ == "__main__":
    main()
