"""The CNN's ±1σ coverage on cutout sets split by noise and by whether neighbours are masked near the galaxy.

    galsurvey measure data/cut_cal510 -o cal510.parquet --refine --refine-bd classified --force-domain
    python benchmarks/coverage_by_masking.py cal510.parquet:data/cut_cal510 [PRED.parquet:STORE ...]

Each argument is a refined ``galsurvey measure`` table (its ``ref_mask_share``: the share of masked pixels within
3 re + 5 px of the galaxy, the refined fit's calibration groups) and its cutout store. For the single Sérsics of
18–23 mag, per range of the stamp's background rms (× CANDELS-Wide, ``common.noise_ranges`` as in
coverage_by_noise.py) and for ``ref_mask_share`` 0 ("clean") or above ("masked"): the share whose truth lies
within the CNN's ±1σ (``cnn_*_err``), errors as ``galsurvey evaluate`` defines them. The CNN's error factors are
calibrated per noise and PSF cell, not per masking: this says what that leaves. Prints a markdown table. Not a
test: CI never runs it.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from common import noise_ranges

from galsurvey.evaluate.metrics import parameter_errors, scaled_sigma

PARAMETERS = ("mag", "re", "n", "q")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sets", nargs="+", help="PRED.parquet:STORE")
    args = parser.parse_args()
    tables = []
    for spec in args.sets:
        pred_path, store = spec.split(":", 1)
        truth = pd.read_parquet(f"{store}/truth.parquet")
        tables.append(pd.read_parquet(pred_path).merge(truth, on="stamp_index", suffixes=("", "_true")))
    data = pd.concat(tables, ignore_index=True)
    # Galaxies without a refined fit (no ref_mask_share) are left out: their masking near the galaxy is not known.
    data = data[(data.model == "sersic") & data.mag.between(18.0, 23.0, inclusive="left") & data.cnn_mag.notna()
                & data.ref_mask_share.notna()]
    masked = (data.ref_mask_share > 0).to_numpy()
    print("| noise / Wide | near the galaxy | single Sérsics | " + " | ".join(f"{p} cov" for p in PARAMETERS) + " |")
    print("|---|---|---|" + "---|" * len(PARAMETERS))
    for noise, in_range in noise_ranges(data.background_rms.to_numpy(float)):
        for near, rows in (("clean", in_range & ~masked), ("masked", in_range & masked)):
            group = data[rows]
            if group.empty:
                continue
            cells = []
            for p in PARAMETERS:
                err = parameter_errors(group[f"cnn_{p}"], group[p], p)
                sigma = scaled_sigma(group[f"cnn_{p}_err"].to_numpy(float), group[p].to_numpy(float), p)
                ok = np.isfinite(err) & np.isfinite(sigma)
                cells.append(f"{np.mean(np.abs(err[ok]) <= sigma[ok]):.2f}" if ok.any() else "–")
            print(f"| {noise} | {near} | {len(group)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
