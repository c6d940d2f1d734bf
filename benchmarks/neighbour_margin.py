"""The refined fits with a margin left out about the masked neighbours of pipeline cutouts
(``run.refine_neighbour_margin_px``): their precision and bias per masking group, one margin beside another.

    galsurvey measure CUT -o CUT.m4.parquet --refine --refine-bd none --force-domain --neighbour-margin 4
    python benchmarks/neighbour_margin.py 0=CUT.m0.parquet:CUT 4=CUT.m4.parquet:CUT ... [--json OUT.json]

Each argument is ``LABEL=PRED.parquet:STORE`` (a simulated cutout set with its truth); the arguments of one label
are pooled (several validation sets). The single Sérsics of 18-23 mag that every label refined (a finite
``ref_mag`` in each) are grouped by the share of masked pixels near the galaxy as the CNN's calibration groups
them (``common.cnn_mask_share``: the store's own masks at ``cnn_re``, the same for every margin), and for each
label and group the table gives σ68 (``galsurvey evaluate``'s dispersion) of mag, re, n and q, their median
error (re and n relative), their ±1σ coverage (``ref_*_err``, calibrated by the table the run had) and how many of
the group's galaxies the label left unrefined (no signal, diverged).
Prints markdown. Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np
import pandas as pd
from common import cnn_mask_share

from galsurvey.evaluate.metrics import MAG_BINS, dispersion, parameter_errors, scaled_sigma
from galsurvey.io.cutouts import SHARE_GROUPS, share_group

PARAMETERS = ("mag", "re", "n", "q")


def load(spec: str) -> pd.DataFrame:
    """The single Sérsics of 18-23 mag of one ``PRED.parquet:STORE`` pair, with their masking group (``group``), the
    refined errors (``err_<p>``) and the store's name beside the stamp index (``key``)."""
    pred_path, store = spec.split(":", 1)
    truth = pd.read_parquet(f"{store}/truth.parquet")
    data = pd.read_parquet(pred_path).merge(truth, on="stamp_index", suffixes=("", "_true"))
    data = data[(data["model"] == "sersic") & data.mag.between(MAG_BINS[0], MAG_BINS[-1], inclusive="left")]
    data = data.reset_index(drop=True)
    data["group"] = share_group(cnn_mask_share(data, store))
    data["key"] = store + ":" + data.stamp_index.astype(str)
    for p in PARAMETERS:
        data[f"err_{p}"] = parameter_errors(data[f"ref_{p}"].to_numpy(float), data[p].to_numpy(float), p)
        data[f"sigma_{p}"] = scaled_sigma(data[f"ref_{p}_err"].to_numpy(float), data[p].to_numpy(float), p)
    return data


def group_names() -> list[str]:
    """``"none"`` and ``"lo–hi%"`` for each of :data:`~galsurvey.io.cutouts.SHARE_GROUPS`' ranges."""
    edges = [f"{100 * e:g}" for e in SHARE_GROUPS]
    return ["none", *[f"{lo}–{hi}%" for lo, hi in zip(edges[:-1], edges[1:], strict=True)]]


def compare(tables: dict[str, pd.DataFrame]) -> dict:
    """Per label and masking group: the count, the unrefined count and σ68 and median error of each parameter, on
    the galaxies every label refined."""
    refined_by_all = set.intersection(*[set(t.key[t.ref_mag.notna()]) for t in tables.values()])
    names = group_names()
    out = defaultdict(dict)
    for label, table in tables.items():
        for g, name in enumerate(names):
            members = table[table.group == g]
            common = members[members.key.isin(refined_by_all)]
            row = {"galaxies": len(members), "unrefined": int(members.ref_mag.isna().sum()), "compared": len(common)}
            for p in PARAMETERS:
                err = common[f"err_{p}"].to_numpy(float)
                row[f"{p}_sigma68"] = float(dispersion(err)) if len(err) else np.nan
                row[f"{p}_bias"] = float(np.median(err)) if len(err) else np.nan
                row[f"{p}_coverage"] = float(np.mean(np.abs(err) <= common[f"sigma_{p}"].to_numpy(float))) \
                    if len(err) else np.nan
            out[label][name] = row
    return dict(out)


def markdown(result: dict) -> str:
    labels = list(result)
    lines = ["| group | margin (px) | galaxies (unrefined) | " + " | ".join(f"σ68 {p}" for p in PARAMETERS)
             + " | " + " | ".join(f"bias {p}" for p in PARAMETERS) + " | " + " | ".join(f"cov {p}" for p in PARAMETERS)
             + " |", "|---|---|---|" + "---|" * (3 * len(PARAMETERS))]
    for name in group_names():
        for label in labels:
            r = result[label][name]
            sig = " | ".join(f"{r[f'{p}_sigma68']:.4f}" for p in PARAMETERS)
            bias = " | ".join(f"{r[f'{p}_bias']:+.4f}" for p in PARAMETERS)
            cov = " | ".join(f"{r[f'{p}_coverage']:.2f}" for p in PARAMETERS)
            lines.append(f"| {name} | {label} | {r['galaxies']} ({r['unrefined']}) | {sig} | {bias} | {cov} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", metavar="LABEL=PRED.parquet:STORE")
    parser.add_argument("--json", type=str, help="also write the numbers here")
    args = parser.parse_args()
    specs = defaultdict(list)
    for run in args.runs:
        label, spec = run.split("=", 1)
        specs[label].append(spec)
    tables = {label: pd.concat([load(s) for s in group], ignore_index=True) for label, group in specs.items()}
    result = compare(tables)
    print(markdown(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"runs": args.runs, "result": result}, f, indent=1)


if __name__ == "__main__":
    main()
