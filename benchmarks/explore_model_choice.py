"""An exploration for issue 12 (not shipped): choose single Sérsic or bulge + disk from the two refined fits.

    python benchmarks/explore_model_choice.py VAL_SERSIC VAL_BD TEST_SERSIC TEST_BD
    python benchmarks/explore_model_choice.py --threshold T SET [SET ...]

Each argument is ``PRED.parquet:STAMPS``: a ``galsurvey measure STAMPS --refine-bd all -o PRED.parquet`` table
(both refined fits for every galaxy) and its stamp store (``truth.parquet`` read from it), of single-Sérsic or
bulge + disk truths. The rule: a galaxy is ``bulge_disk`` if the CNN classifies it so **and**
``ref_chi2nu / ref_bd_chi2nu`` exceeds a threshold, else ``sersic``. The threshold is chosen on the validation
pair (the largest single-Sérsic success rate that keeps ≥ 90% of the 0.2 ≤ B/T ≤ 0.8 bulge + disks), then
applied unchanged to the test pair; with ``--threshold`` a given threshold is applied to each SET alone (single
Sérsic, bulge + disk, or cutout sets with both, whose truth says each object's model), e.g. the conditions sweep's
tables. 18–23 mag, galaxies the CNN calls ``sersic`` or ``bulge_disk``.

The two fits have different windows, so their χ²ν ratio is an ad hoc statistic; a Δχ² on the same pixels
would be the principled one (docs/results.md names what shipping this would take).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd


def _load(spec: str, kind: str | None = None) -> pd.DataFrame:
    """A measure table with its truth's model (``kind``, or the truth's ``model`` column), magnitude and B/T."""
    pred_path, stamps = spec.split(":", 1)
    pred = pd.read_parquet(pred_path)
    truth = pd.read_parquet(Path(stamps) / "truth.parquet").set_index("stamp_index").loc[pred.stamp_index]
    model = truth.model.str.replace("-", "_").to_numpy() if kind is None and "model" in truth else kind
    return pred.assign(truth=model, mag_true=truth.mag.to_numpy(),
                       bt_true=truth.bt.to_numpy() if "bt" in truth else np.nan)


def rates(table: pd.DataFrame, threshold: float) -> dict:
    """Success rates of the CNN's class and of the rule: single Sérsics called ``sersic``, bulge + disks of
    0.2 ≤ B/T ≤ 0.8 called ``bulge_disk``."""
    use = table.mag_true.between(18, 23) & table["class"].isin(["sersic", "bulge_disk"])
    t = table[use]
    ratio = (t.ref_chi2nu / t.ref_bd_chi2nu).fillna(0.0).to_numpy()  # no fit: the simpler model
    rule = np.where((t["class"] == "bulge_disk").to_numpy() & (ratio > threshold), "bulge_disk", "sersic")
    sersic = (t.truth == "sersic").to_numpy()
    bulge_disk = ((t.truth == "bulge_disk") & t.bt_true.between(0.2, 0.8)).to_numpy()
    cnn = t["class"].to_numpy()

    def share(called, truly, name):
        return float(np.mean(called[truly] == name)) if truly.any() else np.nan

    return {"n_sersic": int(sersic.sum()), "n_bulge_disk": int(bulge_disk.sum()),
            "cnn_sersic": share(cnn, sersic, "sersic"), "cnn_bulge_disk": share(cnn, bulge_disk, "bulge_disk"),
            "rule_sersic": share(rule, sersic, "sersic"), "rule_bulge_disk": share(rule, bulge_disk, "bulge_disk")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", nargs="+", help="PRED.parquet:STAMPS")
    parser.add_argument("--threshold", type=float, help="apply this threshold to each set")
    args = parser.parse_args()
    if args.threshold is not None:
        for spec in args.sets:
            r = rates(_load(spec), args.threshold)
            print(f"{Path(spec.split(':')[0]).name}: sersic -> sersic CNN {r['cnn_sersic']:.3f}, rule "
                  f"{r['rule_sersic']:.3f} ({r['n_sersic']}); bulge + disk -> bulge_disk CNN "
                  f"{r['cnn_bulge_disk']:.3f}, rule {r['rule_bulge_disk']:.3f} ({r['n_bulge_disk']})")
        return
    if len(args.sets) != 4:
        parser.error("give VAL_SERSIC VAL_BD TEST_SERSIC TEST_BD, or --threshold and the sets")
    args.val_sersic, args.val_bd, args.test_sersic, args.test_bd = args.sets
    validation = pd.concat([_load(args.val_sersic, "sersic"), _load(args.val_bd, "bulge_disk")], ignore_index=True)
    test = pd.concat([_load(args.test_sersic, "sersic"), _load(args.test_bd, "bulge_disk")], ignore_index=True)
    candidates = [(float(t), rates(validation, float(t))) for t in np.arange(1.0, 1.01, 0.0005)]
    keeping = [(t, r) for t, r in candidates if r["rule_bulge_disk"] >= 0.90] or candidates[:1]
    threshold, on_validation = max(keeping, key=lambda tr: tr[1]["rule_sersic"])
    print(f"threshold (chosen on the validation pair): {threshold:.4f}")
    for name, r in (("validation", on_validation), ("test", rates(test, threshold))):
        print(f"{name}: sersic -> sersic CNN {r['cnn_sersic']:.3f}, rule {r['rule_sersic']:.3f} ({r['n_sersic']}); "
              f"bulge + disk -> bulge_disk CNN {r['cnn_bulge_disk']:.3f}, rule {r['rule_bulge_disk']:.3f} "
              f"({r['n_bulge_disk']})")


if __name__ == "__main__":
    main()
