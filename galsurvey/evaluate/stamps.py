"""``galsurvey evaluate``: a ``measure`` table against the truth of its stamps, per bin of true magnitude, CNN
beside the classical fit and the refined fit (where the table has them).

Bias, dispersion and outliers as defined in :mod:`.metrics`; coverage = share of truths
inside the predicted ±1σ and ±2σ. Writes ``metrics.json``, ``metrics.md`` and PNG figures
like Figs. 2 and 3 of Tuccillo et al. 2017.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..io.tables import read_table_metadata
from .metrics import (
    BULGE_DISK_EVALUATED,
    ERRORS,
    MAG_BINS,
    OUTLIER,
    PARAMETERS,
    SERSIC_EVALUATED,
    binned_stats,
    coverage_error,
    parameter_errors,
    scaled_sigma,
)

__all__ = ["evaluate", "markdown_report", "plot_bulge_disk", "plot_error_bins"]


def evaluate(pred_path, truth_path, out_dir, *, make_plots: bool = True, model: str = "sersic") -> dict:
    """Compare a ``measure`` table with the truth table of the same stamps; write the report into ``out_dir``.

    Parameters
    ----------
    pred_path : path-like
        The ``galsurvey measure`` Parquet table.
    truth_path : path-like
        The truth Parquet table of the stamp store (single Sérsic or bulge + disk), joined on ``stamp_index``.
    out_dir : path-like
        Directory of ``metrics.json``, ``metrics.md`` and the figures (created if missing).
    make_plots : bool
        Also write the PNG figures.
    model : {"sersic", "bulge-disk"}
        For the truth of a cutout set (a ``model`` column of several kinds): the objects evaluated.

    Returns
    -------
    dict
        What ``metrics.json`` holds: per-bin and overall statistics, coverage and speed.

    Raises
    ------
    InputError
        If the files cannot be read or do not describe the same stamps.
    """
    pred_path, truth_path, out_dir = Path(pred_path), Path(truth_path), Path(out_dir)
    try:
        pred = pd.read_parquet(pred_path)
        truth = pd.read_parquet(truth_path)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {pred_path} or {truth_path} as Parquet: {exc}") from None
    if "stamp_index" not in pred or "stamp_index" not in truth:
        raise InputError("both tables need a stamp_index column; give a 'galsurvey measure' table and a truth table")
    if "model" in truth and truth["model"].nunique() > 1:  # a cutout set: evaluate one kind of object
        truth = truth[truth["model"] == model]
        pred = pred[pred.stamp_index.isin(truth.stamp_index)]
        specs = BULGE_DISK_EVALUATED if model == "bulge-disk" else SERSIC_EVALUATED
    else:
        specs = BULGE_DISK_EVALUATED if "bt" in truth else SERSIC_EVALUATED
    missing = [s.truth for s in specs if s.truth not in truth]
    if missing:
        raise InputError(f"{truth_path} has no {', '.join(missing)} columns; give the truth table of a "
                         f"sersic or bulge-disk stamp set")
    if pred.stamp_index.duplicated().any() or truth.stamp_index.duplicated().any():
        raise InputError("stamp_index repeats in a table; give one row per stamp")
    data = pred.merge(truth, on="stamp_index", how="inner", suffixes=("", "_truth"))
    if len(data) != len(pred):
        raise InputError(f"{len(pred) - len(data)} rows of {pred_path} have no truth in {truth_path}")
    meta = read_table_metadata(pred_path)
    methods = [m for m in ("fit", "cnn", "ref") if f"{m}_{specs[0].name}" in data]
    bins = list(zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True))
    result = {"n": int(len(data)), "model": "bulge-disk" if specs is BULGE_DISK_EVALUATED else "sersic",
              "methods": methods, "bins": bins, "outlier_thresholds": OUTLIER,
              "parameters": [{"name": s.name, "kind": s.kind, "where": s.where} for s in specs],
              "per_bin": {}, "overall": {}, "coverage": {}}
    if "fit" in methods and len(methods) > 1:
        # Compare on the same galaxies: where the fit ran (not on stamps the CNN called stars).
        data = data[data["fit_status" if specs is SERSIC_EVALUATED else "fit_bd_status"].notna()]
        result["n_compared"] = int(len(data))
    for method in methods:
        for spec in specs:
            key = f"{method}_{spec.name}"
            err, use = binned_stats(result, key, data[key], data, spec)
            sigma = scaled_sigma(data[f"{key}_err"].to_numpy(float), data[spec.truth].to_numpy(float), spec.kind)
            ok = use & np.isfinite(err) & np.isfinite(sigma)
            result["coverage"][key] = {
                "1sigma": float(np.mean(np.abs(err[ok]) <= sigma[ok])),
                "2sigma": float(np.mean(np.abs(err[ok]) <= 2 * sigma[ok])), "n": int(ok.sum())}
        for status in ("status", "bd_status"):
            if f"{method}_{status}" in data:
                result[f"{method}_{status}"] = data[f"{method}_{status}"].value_counts().to_dict()
    seconds = {"cnn": meta.get("cnn_seconds_per_stamp"), "fit": meta.get("fit_seconds_per_stamp")}
    if "ref" in methods and seconds["cnn"] and meta.get("refine_seconds_per_stamp"):
        seconds["ref"] = seconds["cnn"] + meta["refine_seconds_per_stamp"]  # the refinement needs the CNN's answer
    result["seconds_per_galaxy"] = seconds
    if seconds["fit"] and seconds["cnn"]:
        result["speedup"] = seconds["fit"] / seconds["cnn"]
    if seconds["fit"] and seconds.get("ref"):
        result["speedup_ref"] = seconds["fit"] / seconds["ref"]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    (out_dir / "metrics.md").write_text(markdown_report(result))
    if make_plots:
        plot_error_bins(data, methods, out_dir, specs)
        if specs is BULGE_DISK_EVALUATED:
            plot_bulge_disk(data, methods, out_dir)
    return result


def markdown_report(result: dict) -> str:
    """The per-bin table (method side by side), coverage and speed as Markdown.

    Parameters
    ----------
    result : dict
        The metrics, as :func:`evaluate` returns them.
    """
    methods = result["methods"]
    params = result.get("parameters") or [{"name": p, "kind": p, "where": ""} for p in PARAMETERS]
    kinds = dict.fromkeys(q["kind"] for q in params)
    subsets = "; ".join(f"{q['name']} only for {q['where']}" for q in params if q["where"])
    compared = f" ({result['n_compared']} with both methods)" if "n_compared" in result else ""
    lines = [f"Stamps: {result['n']}{compared}. Errors: {', '.join(f'{k} {ERRORS[k]}' for k in kinds)}. "
             f"Outliers: |error| > " + ", ".join(f"{OUTLIER[k]:g} ({k})" for k in kinds)
             + f". {subsets}. Bins of true (total) magnitude. Bias: median error ± its standard error.", ""]
    header = "| parameter | mag bin | N | " + " | ".join(
        f"{m} bias | {m} dispersion | {m} outliers" for m in methods) + " |"
    lines += [header, "|" + "---|" * (3 + 3 * len(methods))]
    for p in (q["name"] for q in params):
        for lo, hi in [*result["bins"], ("all", None)]:
            key = f"{lo:g}-{hi:g}" if hi is not None else None
            cells = []
            count = None
            for m in methods:
                s = result["per_bin"][f"{m}_{p}_{key}"] if key else result["overall"][f"{m}_{p}"]
                count = s["n"]
                cells.append(f"{s['bias']:+.4f} ± {s['bias_err']:.4f} | {s['dispersion']:.4f} | {s['outliers']:.3f}")
            label = f"{lo:g}–{hi:g}" if hi is not None else "18–23"
            lines.append(f"| {p} | {label} | {count} | " + " | ".join(cells) + " |")
    lines += ["", "Coverage: the share of truths within ±1σ and ±2σ of the estimate; ± the binomial error of a "
              "coverage of 0.68 over the N stamps it is counted on.", "",
              "| parameter | " + " | ".join(f"{m} ±1σ | {m} ±2σ" for m in methods) + " |",
              "|" + "---|" * (1 + 2 * len(methods))]
    for p in (q["name"] for q in params):
        cover = [result["coverage"][f"{m}_{p}"] for m in methods]
        lines.append(f"| {p} | " + " | ".join(
            f"{c['1sigma']:.3f} ± {coverage_error(c['n']):.3f} | {c['2sigma']:.3f}" for c in cover)
            + " |")
    sp = result["seconds_per_galaxy"]
    lines += ["", "| | seconds per galaxy |", "|---|---|"]
    for m in methods:
        if sp.get(m):
            lines.append(f"| {m}{' (CNN included)' if m == 'ref' else ''} | {sp[m]:.3g} |")
    if "speedup" in result:
        lines.append(f"| fit / cnn | {result['speedup']:.0f}× |")
    if "speedup_ref" in result:
        lines.append(f"| fit / (cnn + ref) | {result['speedup_ref']:.0f}× |")
    for m in methods:
        for status in ("status", "bd_status"):
            if f"{m}_{status}" in result:
                lines += ["", f"{m} {status.replace('_', ' ')}: "
                          + ", ".join(f"{k} {v}" for k, v in result[f"{m}_{status}"].items())]
    return "\n".join(lines) + "\n"


_TITLES = {"fit": "classical fit (pyimfit)", "cnn": "CNN", "ref": "refined fit (CNN-started)"}
_COLOURS = {"fit": "C0", "cnn": "C3", "ref": "C2"}


def plot_error_bins(data: pd.DataFrame, methods: list[str], out_dir: Path, specs=SERSIC_EVALUATED) -> None:
    """Fig. 2 style: mean and scatter of the error per magnitude bin; fit left, CNN (and the refined fit) right.

    Parameters
    ----------
    data : pandas.DataFrame
        The measure table merged with the truth: ``mag``, the truth columns and ``<method>_<name>`` columns.
    methods : list of str
        ``"fit"``, ``"cnn"`` and/or ``"ref"``, one column of panels each.
    out_dir : Path
        Where ``error_vs_mag.png`` is written.
    specs : tuple of Evaluated
        The parameters, one row of panels each.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centres = [0.5 * (a + b) for a, b in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True)]
    fig, axes = plt.subplots(len(specs), len(methods), figsize=(4.5 * len(methods), 2.4 * len(specs)),
                             sharex=True, squeeze=False)
    for j, m in enumerate(methods):
        for i, spec in enumerate(specs):
            ax = axes[i, j]
            use = spec.rows(data)
            err = parameter_errors(data[f"{m}_{spec.name}"], data[spec.truth], spec.kind)[use]
            mag = data.mag.to_numpy()[use]
            ax.plot(mag, err, ",", color="0.6", alpha=0.6)
            means, scatter = [], []
            for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
                e = err[(mag >= lo) & (mag < hi) & np.isfinite(err)]
                means.append(np.mean(e) if len(e) else np.nan)
                scatter.append(np.std(e) if len(e) else np.nan)
            ax.errorbar(centres, means, yerr=scatter, fmt="o", color=_COLOURS[m], capsize=3)
            ax.axhline(0, color="k", lw=0.5)
            limit = {"mag": 0.6, "re": 0.8, "n": 1.0, "q": 0.3, "pa": 45, "bt": 0.4}[spec.kind]
            ax.set_ylim(-limit, limit)
            if j == 0:
                ax.set_ylabel(f"{spec.name}: {ERRORS[spec.kind]}" if spec.name != spec.kind else ERRORS[spec.kind])
            if i == 0:
                ax.set_title(_TITLES[m])
        axes[-1, j].set_xlabel("true magnitude (AB)")
    fig.tight_layout()
    fig.savefig(out_dir / "error_vs_mag.png", dpi=110)
    plt.close(fig)


def plot_bulge_disk(data: pd.DataFrame, methods: list[str], out_dir: Path) -> None:
    """Fig. 3 style: true against predicted bulge flux and B/T, per method, coloured by true magnitude.

    Parameters
    ----------
    data : pandas.DataFrame
        The measure table merged with a bulge + disk truth: ``mag``, ``bulge_mag``, ``bt`` and
        ``<method>_bulge_mag``, ``<method>_bt`` columns.
    methods : list of str
        ``"fit"`` and/or ``"cnn"``, one column of panels each.
    out_dir : Path
        Where ``bulge_disk_true_vs_predicted.png`` is written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..conventions import mag_to_flux

    fig, axes = plt.subplots(2, len(methods), figsize=(4.5 * len(methods) + 1.2, 8.4), squeeze=False,
                             layout="constrained")
    for j, m in enumerate(methods):
        with np.errstate(over="ignore"):
            true_flux, pred_flux = mag_to_flux(data.bulge_mag, 0.0), mag_to_flux(data[f"{m}_bulge_mag"], 0.0)
        for i, (true, pred, label) in enumerate(((true_flux, pred_flux, "bulge flux (mag 0 = 1)"),
                                                  (data.bt, data[f"{m}_bt"], "B/T"))):
            ax = axes[i, j]
            points = ax.scatter(true, pred, c=data.mag, s=4, cmap="viridis", vmin=MAG_BINS[0], vmax=MAG_BINS[-1])
            if i == 0:
                ax.set_xscale("log")
                ax.set_yscale("log")
                lo, hi = np.nanpercentile(true_flux[true_flux > 0], [0.5, 100])
                ax.set_xlim(lo, hi)
                ax.set_ylim(lo, hi)
                ax.plot([lo, hi], [lo, hi], "k-", lw=0.7)
            else:
                ax.plot([0, 1], [0, 1], "k-", lw=0.7)
                ax.set_xlim(0, 1)
                ax.set_ylim(-0.02, 1.02)
            ax.set_xlabel(f"true {label}")
            ax.set_ylabel(f"{m} {label}")
            if i == 0:
                ax.set_title(_TITLES[m])
    fig.colorbar(points, ax=axes, label="true total magnitude", shrink=0.6)
    fig.savefig(out_dir / "bulge_disk_true_vs_predicted.png", dpi=110)
    plt.close(fig)
