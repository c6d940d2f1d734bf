"""The CNN's ±1σ coverage on cutout sets split by noise and by whether neighbours are masked near the galaxy.

    galsurvey measure data/cut_cal510 -o cal510.parquet [--refine --refine-bd classified] --force-domain
    python benchmarks/coverage_by_masking.py cal510.parquet:data/cut_cal510 [PRED.parquet:STORE ...]

Each argument is a ``galsurvey measure`` table and its cutout store. For the single Sérsics of 18–23 mag, two
tables of the share whose truth lies within the CNN's ±1σ (``cnn_*_err``), errors as ``galsurvey evaluate``
defines them: per range of the stamp's background rms (× CANDELS-Wide, ``common.noise_ranges`` as in
coverage_by_noise.py), for galaxies with no masked pixel near them ("clean") or some ("masked"); and per group of
the CNN's own calibration by masking (``nets.conditions.centred_mask_share`` of the store's masks at ``cnn_re``, in
the groups of ``io.cutouts.SHARE_GROUPS``). "Near" is within 3 re + 5 px: of the refined fit's centre and radius
(``ref_mask_share``) in a refined table, whose galaxies without a refined fit are left out; of the stamp's centre at
``cnn_re`` otherwise. Prints markdown. Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from common import cnn_mask_share, noise_ranges

from galsurvey.evaluate.metrics import parameter_errors, scaled_sigma
from galsurvey.io.cutouts import SHARE_GROUPS, share_group

PARAMETERS = ("mag", "re", "n", "q")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sets", nargs="+", help="PRED.parquet:STORE")
    args = parser.parse_args()
    tables = []
    for spec in args.sets:
        pred_path, store = spec.split(":", 1)
        truth = pd.read_parquet(f"{store}/truth.parquet")
        table = pd.read_parquet(pred_path).merge(truth, on="stamp_index", suffixes=("", "_true"))
        share = cnn_mask_share(table, store)
        if share is None:
            raise SystemExit(f"{store} has no masks: give cutout sets (galsurvey simulate cutouts)")
        tables.append(table.assign(cnn_share=share))
    data = pd.concat(tables, ignore_index=True)
    data = data[(data.model == "sersic") & data.mag.between(18.0, 23.0, inclusive="left") & data.cnn_mag.notna()]
    refined = "ref_mask_share" in data
    if refined:  # galaxies without a refined fit have no ref_mask_share
        data = data[data.ref_mask_share.notna()]
    cnn_share = data.cnn_share.to_numpy(float)
    masked = (data.ref_mask_share.to_numpy(float) if refined else cnn_share) > 0
    print("| noise / Wide | near the galaxy | single Sérsics | " + " | ".join(f"{p} cov" for p in PARAMETERS) + " |")
    print("|---|---|---|" + "---|" * len(PARAMETERS))
    for noise, in_range in noise_ranges(data.background_rms.to_numpy(float)):
        for near, rows in (("clean", in_range & ~masked), ("masked", in_range & masked)):
            if rows.any():
                print(f"| {noise} | {near} | {rows.sum()} | " + " | ".join(_coverages(data[rows])) + " |")
    group = share_group(cnn_share)
    edges = (0.0, *SHARE_GROUPS)
    print("\n| masked near the galaxy (CNN's groups) | single Sérsics | "
          + " | ".join(f"{p} cov" for p in PARAMETERS) + " |")
    print("|---|---|" + "---|" * len(PARAMETERS))
    for g in range(len(SHARE_GROUPS)):
        rows = group == g
        if rows.any():
            span = "none" if g == 0 else f"{edges[g]:.0%}–{edges[g + 1]:.0%}"
            print(f"| {span} | {rows.sum()} | " + " | ".join(_coverages(data[rows])) + " |")


def _coverages(rows: pd.DataFrame) -> list[str]:
    """The CNN's ±1σ coverage of each parameter on ``rows``, formatted."""
    cells = []
    for p in PARAMETERS:
        err = parameter_errors(rows[f"cnn_{p}"], rows[p], p)
        sigma = scaled_sigma(rows[f"cnn_{p}_err"].to_numpy(float), rows[p].to_numpy(float), p)
        ok = np.isfinite(err) & np.isfinite(sigma)
        cells.append(f"{np.mean(np.abs(err[ok]) <= sigma[ok]):.2f}" if ok.any() else "–")
    return cells


if __name__ == "__main__":
    main()
