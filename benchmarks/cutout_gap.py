"""How much less precise the CNN (or the refined fit) is on the pipeline's cutouts than on clean stamps of the same
condition, with bootstrap intervals, and where the difference lies (neighbours masked near the galaxy or not).

    galsurvey simulate cutouts DATA/cut --n 2000 --seed 917 --config SWEEP/cutouts_noise1_psfdefault.yaml
    galsurvey simulate stamps DATA/st --n 2000 --seed 905 --model sersic --config SWEEP/sersic_noise1_psfdefault.yaml
    galsurvey measure DATA/cut -o cut.parquet --no-refine --force-domain    # likewise st.parquet
    python benchmarks/cutout_gap.py cut.parquet:DATA/cut st.parquet:DATA/st [--method ref] [--boot 1000] [--json OUT]

The sweep's target (issue 12) compares σ68 (68th percentile of |error - median|, ``galsurvey evaluate``'s
definition) of the single Sérsics of 18-23 mag on a cutout set and on a stamp set at the CANDELS-Wide condition,
and takes the worst of mag, re, n and q. On the sweep's 500-cutout set that is ~190 single Sérsics, whose σ68
scatters by ~10%; the worst of four such ratios is biased high. Here each ratio comes with its bootstrap interval
(16-84% and 2.5-97.5%, both sets resampled), per 1-mag bin as well, and for the cutouts split by the share of
masked pixels near the galaxy (``nets.conditions.centred_mask_share`` at ``cnn_re``, the CNN's own calibration
groups: none, some, and 0-5%, 5-20%, over 20% of the pixels within 3 re + 5 px), each row against the stamps
weighted to its cutouts' distribution of magnitude and re (:func:`matching_weights`: the masked galaxies are the
larger ones); the first row is the sweep's unweighted ratio. ``--method ref`` judges the
refined fits (``ref_*``; measure with ``--refine``) instead of the CNN, on the galaxies each set refined. The
truth distributions of the two sets (magnitude, re, n) are printed beside, since a difference there would change
σ68 without any cutout effect. The bias (median error ± its standard error) on each set follows, per bin and
for the cutouts with nothing masked near. Prints markdown. Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd
from common import cnn_mask_share

from galsurvey.evaluate.metrics import MAG_BINS, dispersion, error_stats, parameter_errors
from galsurvey.io.cutouts import SHARE_GROUPS, share_group

PARAMETERS = ("mag", "re", "n", "q")
#: Inner edges of the re ranges (arcsec) in which the stamps are weighted to a group of cutouts.
RE_EDGES = (0.1, 0.3, 0.8)


def load(spec: str, method: str = "cnn") -> pd.DataFrame:
    """The single Sérsics of 18-23 mag of a ``PRED.parquet:STORE`` pair with an answer of ``method`` (``cnn`` or
    ``ref``), their errors (``err_<p>``) and, for a store with masks, the masked share near each galaxy (``share``,
    about the centre at ``cnn_re``; 0 for stamps)."""
    pred_path, store = spec.split(":", 1)
    truth = pd.read_parquet(f"{store}/truth.parquet")
    data = pd.read_parquet(pred_path).merge(truth, on="stamp_index", suffixes=("", "_true"))
    share = cnn_mask_share(data, store)
    data = data.assign(share=np.zeros(len(data)) if share is None else share)
    model = data["model"] if "model" in data else pd.Series("sersic", index=data.index)
    in_range = data.mag.between(MAG_BINS[0], MAG_BINS[-1], inclusive="left")
    keep = (model == "sersic") & in_range & data[f"{method}_mag"].notna()
    data = data[keep].reset_index(drop=True)
    for p in PARAMETERS:
        data[f"err_{p}"] = parameter_errors(data[f"{method}_{p}"].to_numpy(float), data[p].to_numpy(float), p)
    return data


def ratio(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, boot: int, weights=None) -> dict:
    """σ68 of ``a`` over σ68 of ``b`` and its bootstrap percentiles (both resampled; ``b`` with probabilities
    ``weights`` where given, and then its σ68 is the median over the draws)."""
    keep_b = np.isfinite(b)
    a, b = a[np.isfinite(a)], b[keep_b]
    p = None if weights is None else np.asarray(weights, float)[keep_b] / np.asarray(weights, float)[keep_b].sum()
    if len(a) < 10 or len(b) < 10:
        return {"ratio": np.nan, "n": [len(a), len(b)]}
    ref = np.array([dispersion(rng.choice(b, len(b), p=p)) for _ in range(boot)])
    draws = np.array([dispersion(rng.choice(a, len(a))) for _ in range(boot)]) / ref
    lo68, hi68, lo95, hi95 = np.percentile(draws, [16, 84, 2.5, 97.5])
    point = dispersion(a) / (dispersion(b) if p is None else np.median(ref))
    return {"ratio": float(point), "p16": float(lo68), "p84": float(hi68), "p2.5": float(lo95),
            "p97.5": float(hi95), "n": [len(a), len(b)]}


def matching_weights(cut: pd.DataFrame, st: pd.DataFrame) -> np.ndarray:
    """Weights of the stamps that give them the joint distribution of ``cut``'s truths in (1-mag bin, re range):
    a group of cutouts (the masked ones are the larger galaxies) is compared with stamps like them."""
    def cells(d):
        return np.digitize(d.mag, MAG_BINS[1:-1]) * (len(RE_EDGES) + 1) + np.digitize(d.re, RE_EDGES)

    want = np.bincount(cells(cut), minlength=(len(MAG_BINS) - 1) * (len(RE_EDGES) + 1)).astype(float)
    have = np.bincount(cells(st), minlength=len(want)).astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        per_stamp = np.where(have > 0, want / have, 0.0)
    return per_stamp[cells(st)]


def _cell(r: dict) -> str:
    if not np.isfinite(r["ratio"]):
        return "—"
    return f"{r['ratio']:.2f} ({r['p16']:.2f}–{r['p84']:.2f}; {r['p2.5']:.2f}–{r['p97.5']:.2f})"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cutouts", help="PRED.parquet:STORE of a cutout set")
    parser.add_argument("stamps", help="PRED.parquet:STORE of a stamp set at the same condition")
    parser.add_argument("--method", choices=("cnn", "ref"), default="cnn", help="the CNN or the refined fits")
    parser.add_argument("--boot", type=int, default=1000, help="bootstrap draws")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    cut, st = load(args.cutouts, args.method), load(args.stamps, args.method)
    result = {"method": args.method, "n": {"cutouts": len(cut), "stamps": len(st)}, "truth": {}, "all": {},
              "bins": {}, "masking": {}}

    print(f"Single Sérsics of 18–23 mag with a {args.method} answer: {len(cut)} cutouts, {len(st)} stamps.\n")
    print("| truth | cutouts median (16–84%) | stamps median (16–84%) |\n|---|---|---|")
    for p in ("mag", "re", "n"):
        c, s = (np.percentile(d[p], [50, 16, 84]) for d in (cut, st))
        result["truth"][p] = {"cutouts": c.tolist(), "stamps": s.tolist()}
        print(f"| {p} | {c[0]:.3g} ({c[1]:.3g}–{c[2]:.3g}) | {s[0]:.3g} ({s[1]:.3g}–{s[2]:.3g}) |")

    print("\nσ68 on cutouts / σ68 on stamps, with the bootstrap's 16–84% and 2.5–97.5%; but for the first row, the"
          " stamps are weighted to each row's cutouts' distribution of magnitude (1-mag bins) and re"
          f" (edges {', '.join(f'{e:g}' for e in RE_EDGES)}″):\n")
    print("| | " + " | ".join(PARAMETERS) + " |\n|---|" + "---|" * len(PARAMETERS))
    unweighted = {p: ratio(cut[f"err_{p}"].to_numpy(float), st[f"err_{p}"].to_numpy(float), rng, args.boot)
                  for p in PARAMETERS}
    result["unweighted"] = unweighted
    print(f"| 18–23 mag, unweighted (the sweep's verdict) ({len(cut)}) | "
          + " | ".join(_cell(unweighted[p]) for p in PARAMETERS) + " |")
    rows = {"18–23 mag": (cut, st)}
    for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
        rows[f"{lo:g}–{hi:g}"] = (cut[cut.mag.between(lo, hi, inclusive="left")],
                                  st[st.mag.between(lo, hi, inclusive="left")])
    share = cut.share.fillna(0).to_numpy(float)
    masked = share > 0
    rows["cutouts with nothing masked near"] = (cut[~masked], st)
    rows["cutouts with some masked near"] = (cut[masked], st)
    group = share_group(share)
    for g in range(1, len(SHARE_GROUPS)):
        rows[f"cutouts with {SHARE_GROUPS[g - 1]:.0%}–{SHARE_GROUPS[g]:.0%} masked near"] = (cut[group == g], st)
    for label, (c, s) in rows.items():
        weights = matching_weights(c, s)
        cells = {p: ratio(c[f"err_{p}"].to_numpy(float), s[f"err_{p}"].to_numpy(float), rng, args.boot, weights)
                 for p in PARAMETERS}
        key = "all" if label == "18–23 mag" else "masking" if label.startswith("cutouts") else "bins"
        if key == "all":
            result["all"] = cells
        else:
            result[key][label] = cells
        print(f"| {label} ({len(c)}) | " + " | ".join(_cell(cells[p]) for p in PARAMETERS) + " |")
    print("\nBias (median error ± its standard error; re and n relative) on cutouts and on stamps:\n")
    print("| | " + " | ".join(f"{p} cutouts | {p} stamps" for p in PARAMETERS) + " |\n|---|"
          + "---|" * 2 * len(PARAMETERS))
    result["bias"] = {}
    for label, (c, s) in {k: v for k, v in rows.items() if not k.startswith("cutouts with ")
                          or k == "cutouts with nothing masked near"}.items():
        stats = {p: [error_stats(d[f"err_{p}"].to_numpy(float), p) for d in (c, s)] for p in PARAMETERS}
        result["bias"][label] = {p: {"cutouts": [v[0]["bias"], v[0]["bias_err"]],
                                     "stamps": [v[1]["bias"], v[1]["bias_err"]]} for p, v in stats.items()}
        print(f"| {label} | " + " | ".join(f"{v['bias']:+.3f} ± {v['bias_err']:.3f}"
                                             for p in PARAMETERS for v in stats[p]) + " |")
    worst = max(PARAMETERS, key=lambda p: unweighted[p]["ratio"])
    print(f"\nWorst of the four (the sweep's verdict): {worst} {_cell(unweighted[worst])}; "
          f"{int(masked.sum())} of {len(cut)} cutouts have masked pixels near the galaxy.")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
