"""The refined fits' choice of model (``ref_class``) against the CNN's ``class``, per set and per noise level.

    python benchmarks/bench_model_choice.py choose PRED.parquet:STAMPS [...] [--log-odds-weights 0 10]  # validation
    python benchmarks/bench_model_choice.py report PRED.parquet:STAMPS [...] -o DIR   # test sets

Each argument is a ``galsurvey measure STAMPS -o PRED.parquet`` table (refined, so with ``ref_delta_bic`` and
``ref_class``) and its stamp store, whose ``truth.parquet`` says each object's model (single-Sérsic or bulge +
disk stamps, or a cutout set with both). The rates: single Sérsics called ``sersic``, and bulge + disks of
0.2 ≤ B/T ≤ 0.8 called ``bulge_disk`` (issue 12's targets: ≥ 0.90 each), of the 18–23 mag galaxies the CNN
calls ``sersic`` or ``bulge_disk``, per noise level (the truth's background rms over CANDELS-Wide's, in the
groups of :data:`NOISE_GROUPS`).

``choose`` pools the sets and, for thresholds of ``ref_delta_bic`` on a grid, applies the rule of
:func:`galsurvey.refine.choice.refined_class`; it prints the rates, pooled and per noise group, and chooses the
threshold whose worse pooled rate (single Sérsics called ``sersic``, bulge + disks called ``bulge_disk``) is the
highest; with ``--log-odds-weights``, for rules on ΔBIC plus that multiple of the CNN's ln(p_bulge_disk / p_sersic)
too; last, the CNN's own rates.
``report`` reads the shipped ``ref_class`` of each set and writes ``model_choice.json`` / ``.md``: the rates of
the CNN and of ``ref_class``, overall and per 1-mag bin.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from galsurvey.config import PipelineConfig
from galsurvey.evaluate.metrics import MAG_BINS
from galsurvey.refine.choice import refined_class
from galsurvey.sim.noise import background_rms

#: Noise groups (× the CANDELS-Wide rms) by their lower edges: about 0.5, 1, 2 and 3 × Wide.
NOISE_GROUPS = {"0.5": 0.0, "1": 0.75, "2": 1.5, "3": 2.5}


def load(spec: str) -> pd.DataFrame:
    """A measure table with its truth's model, magnitude, B/T and noise group, 18–23 mag galaxies the CNN calls
    ``sersic`` or ``bulge_disk``."""
    pred_path, stamps = spec.split(":", 1)
    pred = pd.read_parquet(pred_path)
    truth = pd.read_parquet(Path(stamps) / "truth.parquet").set_index("stamp_index").loc[pred.stamp_index]
    if "noise_factor" in truth:  # cutout sets
        factor = truth.noise_factor.to_numpy(float)
    else:
        config = PipelineConfig()
        factor = truth.background_rms.to_numpy(float) / background_rms(config.noise, config.instrument)
    edges = list(NOISE_GROUPS.values())
    table = pred.assign(truth=truth.model.str.replace("-", "_").to_numpy(), mag_true=truth.mag.to_numpy(),
                        bt_true=truth.bt.to_numpy() if "bt" in truth else np.nan,
                        noise=np.array(list(NOISE_GROUPS))[np.searchsorted(edges, factor, side="right") - 1],
                        set=Path(pred_path).name.rsplit(".", 2)[0])  # NAME.LABEL.parquet
    return table[table.mag_true.between(MAG_BINS[0], MAG_BINS[-1], inclusive="left")
                 & table["class"].isin(["sersic", "bulge_disk"])]


def rates(table: pd.DataFrame, called: np.ndarray) -> dict:
    """The shares of single Sérsics ``called`` sersic and of 0.2 ≤ B/T ≤ 0.8 bulge + disks called bulge_disk."""
    sersic = (table.truth == "sersic").to_numpy()
    bulge_disk = ((table.truth == "bulge_disk") & table.bt_true.between(0.2, 0.8)).to_numpy()

    def share(truly, name):
        return round(float(np.mean(called[truly] == name)), 3) if truly.any() else None

    return {"sersic": share(sersic, "sersic"), "n_sersic": int(sersic.sum()),
            "bulge_disk": share(bulge_disk, "bulge_disk"), "n_bulge_disk": int(bulge_disk.sum())}


def _rule(table: pd.DataFrame, threshold: float, log_odds_weight: float = 0.0) -> np.ndarray:
    """``refined_class`` at ``threshold``, its ΔBIC plus ``log_odds_weight`` × the CNN's ln(p_bulge_disk / p_sersic)
    (0: the shipped rule)."""
    score = table.ref_delta_bic.to_numpy()
    if log_odds_weight:
        p_bd, p_sersic = (np.clip(table[c].to_numpy(float), 1e-12, 1.0) for c in ("p_bulge_disk", "p_sersic"))
        score = score + log_odds_weight * (np.log(p_bd) - np.log(p_sersic))
    return refined_class(table["class"].to_numpy(), np.isfinite(table.ref_mag.to_numpy()),
                         np.isfinite(table.ref_bd_mag.to_numpy()), score, threshold)


def choose(table: pd.DataFrame, log_odds_weights=(0.0,)) -> None:
    groups = {name: table[table.noise == name] for name in NOISE_GROUPS if (table.noise == name).any()}
    cnn = {name: rates(g, g["class"].to_numpy()) for name, g in groups.items()}
    pooled_cnn = rates(table, table["class"].to_numpy())
    for weight in log_odds_weights:
        rows = []
        for threshold in np.arange(-100.0, 200.1, 5.0):
            per_group = {name: rates(g, _rule(g, threshold, weight)) for name, g in groups.items()}
            rows.append((float(threshold), rates(table, _rule(table, threshold, weight)), per_group))
        best = max(rows, key=lambda r: min(r[1]["sersic"], r[1]["bulge_disk"]))
        print(f"log-odds weight {weight:g}; threshold  all: sersic bulge_disk | per noise group (× Wide): "
              f"sersic / bulge_disk")
        for threshold, pooled, per_group in rows:
            mark = "  <- chosen" if threshold == best[0] else ""
            print(f"{threshold:8.1f}   {pooled['sersic']:.3f} {pooled['bulge_disk']:.3f} | " + "  ".join(
                f"{name}: {g['sersic']} / {g['bulge_disk']}" for name, g in per_group.items()) + mark)
        worse = min(best[1]["sersic"], best[1]["bulge_disk"])
        print(f"chosen: {best[0]:g} (the worse of its two pooled rates, {worse:.3f}, is the highest)")
    print(f"CNN alone: {pooled_cnn['sersic']} / {pooled_cnn['bulge_disk']} pooled; " + "  ".join(
        f"{name}: {g['sersic']} / {g['bulge_disk']} ({g['n_sersic']} / {g['n_bulge_disk']})"
        for name, g in cnn.items()))


def report(tables: list[pd.DataFrame], out: Path) -> None:
    result = {}
    for table in tables:
        entry = {}
        for method, called in (("cnn", table["class"].to_numpy()), ("ref", table.ref_class.to_numpy())):
            entry[method] = {"all": rates(table, called)}
            for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
                sel = table.mag_true.between(lo, hi, inclusive="left").to_numpy()
                entry[method][f"{lo:g}-{hi:g}"] = rates(table[sel], called[sel])
        result[table.set.iloc[0]] = entry
    out.mkdir(parents=True, exist_ok=True)
    (out / "model_choice.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = ["| set | single Sérsic → sersic: CNN | ref_class | bulge + disk → bulge_disk: CNN | ref_class | "
             "ref_class per 1-mag bin 18–23 (sersic / bulge_disk) |", "|---|---|---|---|---|---|"]
    def cell(value):
        return "–" if value is None else f"{value:.3f}"

    for name, entry in result.items():
        bins = " · ".join(f"{cell(v['sersic'])} / {cell(v['bulge_disk'])}" for k, v in entry["ref"].items()
                          if k != "all")
        c, r = entry["cnn"]["all"], entry["ref"]["all"]
        lines.append(f"| {name} | {cell(c['sersic'])} | {cell(r['sersic'])} ({r['n_sersic']}) | "
                     f"{cell(c['bulge_disk'])} | {cell(r['bulge_disk'])} ({r['n_bulge_disk']}) | {bins} |")
    (out / "model_choice.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=["choose", "report"])
    parser.add_argument("sets", nargs="+", help="PRED.parquet:STAMPS")
    parser.add_argument("-o", "--output", type=Path, default=Path("docs/results/model_choice"))
    parser.add_argument("--log-odds-weights", type=float, nargs="+", default=[0.0],
                        help="choose: also rules that add this multiple of the CNN's log-odds to ΔBIC")
    args = parser.parse_args()
    tables = [load(spec) for spec in args.sets]
    if args.mode == "choose":
        choose(pd.concat(tables, ignore_index=True), args.log_odds_weights)
    else:
        report(tables, args.output)


if __name__ == "__main__":
    main()
