"""``galsurvey evaluate``: CNN and classical fit against the truth, per bin of true magnitude.

Errors per parameter (``ERRORS``): magnitude and axis ratio absolute (pred − true), radius
and Sérsic index relative (pred / true − 1), position angle absolute and wrapped to
[−90°, 90°). In each 1-mag bin of true magnitude: bias = median error, dispersion = 68th
percentile of |error − median|, outlier fraction = share of |error| above ``OUTLIER``;
coverage = share of truths inside the predicted ±1σ and ±2σ. Writes ``metrics.json``,
``metrics.md`` and PNG figures like Fig. 2 of Tuccillo et al. 2017.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .conventions import SERSIC_PARAMETERS, wrap_pa_difference
from .errors import InputError
from .io.tables import read_table_metadata

__all__ = ["ERRORS", "OUTLIER", "evaluate", "isolated_galaxies", "match_catalog", "mosaic_accuracy",
           "parameter_errors"]

PARAMETERS = SERSIC_PARAMETERS
ERRORS = {"mag": "Δmag", "re": "Δre/re", "n": "Δn/n", "q": "Δq", "pa": "ΔPA [deg]"}
#: Outlier thresholds on |error|.
OUTLIER = {"mag": 0.5, "re": 0.5, "n": 0.5, "q": 0.2, "pa": 30.0}
#: PA errors are counted only where the shape is measurable (q_true <= this).
PA_Q_MAX = 0.8
MAG_BINS = (18.0, 19.0, 20.0, 21.0, 22.0, 23.0)


def parameter_errors(pred, true, parameter: str) -> np.ndarray:
    """Errors of one parameter in the documented sense (relative for re and n); arrays or Series."""
    p, t = np.asarray(pred, dtype=float), np.asarray(true, dtype=float)
    if parameter in ("re", "n"):
        return p / t - 1.0
    if parameter == "pa":
        return wrap_pa_difference(p - t)
    return p - t


def _scaled_sigma(sigma: np.ndarray, true: np.ndarray, parameter: str) -> np.ndarray:
    return sigma / true if parameter in ("re", "n") else sigma


def _stats(err: np.ndarray, parameter: str) -> dict:
    err = err[np.isfinite(err)]
    if len(err) == 0:
        return {"n": 0, "bias": np.nan, "dispersion": np.nan, "outliers": np.nan}
    med = float(np.median(err))
    return {"n": int(len(err)), "bias": med, "dispersion": float(np.percentile(np.abs(err - med), 68)),
            "outliers": float(np.mean(np.abs(err) > OUTLIER[parameter]))}


def _binned_stats(result: dict, key: str, pred, truth: pd.DataFrame, parameter: str) -> tuple[np.ndarray, np.ndarray]:
    """Fill ``result["overall"][key]`` and ``result["per_bin"][f"{key}_{lo}-{hi}"]`` (bins of true magnitude)
    with the error statistics of ``pred`` against ``truth``; returns the errors and the rows used (PA only
    where ``q <= PA_Q_MAX``)."""
    err = parameter_errors(pred, truth[parameter], parameter)
    use = np.ones(len(truth), bool) if parameter != "pa" else (truth.q <= PA_Q_MAX).to_numpy()
    result["overall"][key] = _stats(err[use], parameter)
    for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
        sel = use & truth.mag.between(lo, hi, inclusive="left").to_numpy()
        result["per_bin"][f"{key}_{lo:g}-{hi:g}"] = _stats(err[sel], parameter)
    return err, use


def evaluate(pred_path, truth_path, out_dir, *, make_plots: bool = True) -> dict:
    """Compare a ``measure`` table with the truth table of the same stamps; write the report into ``out_dir``.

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
    missing = [p for p in PARAMETERS if p not in truth]
    if missing:
        raise InputError(f"{truth_path} has no {', '.join(missing)} columns; evaluate compares single-Sérsic "
                         f"measurements with a single-Sérsic truth table")
    if pred.stamp_index.duplicated().any() or truth.stamp_index.duplicated().any():
        raise InputError("stamp_index repeats in a table; give one row per stamp")
    data = pred.merge(truth, on="stamp_index", how="inner")
    if len(data) != len(pred):
        raise InputError(f"{len(pred) - len(data)} rows of {pred_path} have no truth in {truth_path}")
    meta = read_table_metadata(pred_path)
    methods = [m for m in ("fit", "cnn") if f"{m}_mag" in data]
    bins = list(zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True))
    result = {"n": int(len(data)), "methods": methods, "bins": bins, "outlier_thresholds": OUTLIER,
              "per_bin": {}, "overall": {}, "coverage": {}}
    for method in methods:
        for p in PARAMETERS:
            err, use = _binned_stats(result, f"{method}_{p}", data[f"{method}_{p}"], data, p)
            sigma = _scaled_sigma(data[f"{method}_{p}_err"].to_numpy(float), data[p].to_numpy(float), p)
            ok = use & np.isfinite(err) & np.isfinite(sigma)
            result["coverage"][f"{method}_{p}"] = {
                "1sigma": float(np.mean(np.abs(err[ok]) <= sigma[ok])),
                "2sigma": float(np.mean(np.abs(err[ok]) <= 2 * sigma[ok]))}
        if f"{method}_status" in data:
            result[f"{method}_status"] = data[f"{method}_status"].value_counts().to_dict()
    result["seconds_per_galaxy"] = {"cnn": meta.get("cnn_seconds_per_stamp"), "fit": meta.get("fit_seconds_per_stamp")}
    if result["seconds_per_galaxy"]["fit"] and result["seconds_per_galaxy"]["cnn"]:
        result["speedup"] = result["seconds_per_galaxy"]["fit"] / result["seconds_per_galaxy"]["cnn"]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    (out_dir / "metrics.md").write_text(markdown_report(result))
    if make_plots:
        plot_error_bins(data, methods, out_dir)
    return result


def markdown_report(result: dict) -> str:
    """The per-bin table (method side by side), coverage and speed as Markdown."""
    methods = result["methods"]
    lines = [f"Stamps: {result['n']}. Errors: {', '.join(f'{p} {e}' for p, e in ERRORS.items())}. "
             f"Outliers: |error| > " + ", ".join(f"{OUTLIER[p]:g} ({p})" for p in PARAMETERS)
             + f". PA only for q_true <= {PA_Q_MAX}.", ""]
    header = "| parameter | mag bin | N | " + " | ".join(
        f"{m} bias | {m} dispersion | {m} outliers" for m in methods) + " |"
    lines += [header, "|" + "---|" * (3 + 3 * len(methods))]
    for p in PARAMETERS:
        for lo, hi in [*result["bins"], ("all", None)]:
            key = f"{lo:g}-{hi:g}" if hi is not None else None
            cells = []
            count = None
            for m in methods:
                s = result["per_bin"][f"{m}_{p}_{key}"] if key else result["overall"][f"{m}_{p}"]
                count = s["n"]
                cells.append(f"{s['bias']:+.4f} | {s['dispersion']:.4f} | {s['outliers']:.3f}")
            label = f"{lo:g}–{hi:g}" if hi is not None else "18–23"
            lines.append(f"| {p} | {label} | {count} | " + " | ".join(cells) + " |")
    lines += ["", "| parameter | " + " | ".join(f"{m} ±1σ | {m} ±2σ" for m in methods) + " |",
              "|" + "---|" * (1 + 2 * len(methods))]
    for p in PARAMETERS:
        lines.append(f"| {p} | " + " | ".join(
            f"{result['coverage'][f'{m}_{p}']['1sigma']:.3f} | {result['coverage'][f'{m}_{p}']['2sigma']:.3f}"
            for m in methods) + " |")
    sp = result["seconds_per_galaxy"]
    lines += ["", "| | seconds per galaxy |", "|---|---|"]
    for m in methods:
        if sp.get(m):
            lines.append(f"| {m} | {sp[m]:.3g} |")
    if "speedup" in result:
        lines.append(f"| fit / cnn | {result['speedup']:.0f}× |")
    for m in methods:
        if f"{m}_status" in result:
            lines += ["", f"{m} status: " + ", ".join(f"{k} {v}" for k, v in result[f"{m}_status"].items())]
    return "\n".join(lines) + "\n"


def plot_error_bins(data: pd.DataFrame, methods: list[str], out_dir: Path) -> None:
    """Fig. 2 style: mean and scatter of the error per magnitude bin; fit left, CNN right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centres = [0.5 * (a + b) for a, b in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True)]
    fig, axes = plt.subplots(len(PARAMETERS), len(methods), figsize=(4.5 * len(methods), 2.4 * len(PARAMETERS)),
                             sharex=True, squeeze=False)
    titles = {"fit": "classical fit (pyimfit)", "cnn": "CNN"}
    for j, m in enumerate(methods):
        for i, p in enumerate(PARAMETERS):
            ax = axes[i, j]
            err = parameter_errors(data[f"{m}_{p}"], data[p], p)
            ax.plot(data.mag, err, ",", color="0.6", alpha=0.6)
            means, scatter = [], []
            for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
                e = err[data.mag.between(lo, hi, inclusive="left").to_numpy() & np.isfinite(err)]
                means.append(np.mean(e) if len(e) else np.nan)
                scatter.append(np.std(e) if len(e) else np.nan)
            ax.errorbar(centres, means, yerr=scatter, fmt="o", color="C0" if m == "fit" else "C3", capsize=3)
            ax.axhline(0, color="k", lw=0.5)
            limit = {"mag": 0.6, "re": 0.8, "n": 1.0, "q": 0.3, "pa": 45}[p]
            ax.set_ylim(-limit, limit)
            if j == 0:
                ax.set_ylabel(ERRORS[p])
            if i == 0:
                ax.set_title(titles[m])
        axes[-1, j].set_xlabel("true magnitude (AB)")
    fig.tight_layout()
    fig.savefig(out_dir / "error_vs_mag.png", dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------
# Mosaic catalogs against the mosaic's truth


def isolated_galaxies(truth: pd.DataFrame, nx: int, ny: int, *, separation_px: float = 40.0,
                      size_factor: float = 3.0, neighbour_mag: float = 25.0, edge_px: float = 64.0,
                      pixel_scale_arcsec: float = 0.06) -> np.ndarray:
    """Single-Sérsic truth galaxies of the measurement range (``population == "main"``) that are isolated.

    Isolated: no other object brighter than ``neighbour_mag`` closer than ``separation_px`` or
    than ``size_factor`` times the sum of the two half-light radii, and at least ``edge_px``
    from the mosaic's edges.
    """
    xy = truth[["x", "y"]].to_numpy()
    re_px = np.nan_to_num(truth.re.to_numpy(float)) / pixel_scale_arcsec
    visible = (truth.mag < neighbour_mag).to_numpy()
    crowded = np.zeros(len(truth), bool)
    others, others_re = xy[visible], re_px[visible]
    for k in range(len(truth)):
        d = np.hypot(*(others - xy[k]).T)
        limit = np.maximum(separation_px, size_factor * (re_px[k] + others_re))
        crowded[k] = np.count_nonzero(d < limit) > int(visible[k])  # an object does not crowd itself
    inside = ((truth.x >= edge_px) & (truth.x < nx - edge_px) & (truth.y >= edge_px) & (truth.y < ny - edge_px))
    return ((truth.type == "sersic") & (truth.population == "main") & inside).to_numpy() & ~crowded


def match_catalog(catalog: pd.DataFrame, truth: pd.DataFrame, radius_px: float = 2.0) -> pd.DataFrame:
    """``truth`` with the columns of its nearest detection within ``radius_px`` (suffix ``_det``).

    A detection matches at most one truth object (the nearest); ``matched`` and
    ``separation_px`` say what was found.
    """
    from scipy.spatial import cKDTree

    out = truth.reset_index(drop=True).copy()
    out["matched"], out["separation_px"], out["det_row"] = False, np.nan, -1
    if len(catalog) and len(truth):
        d, i = cKDTree(catalog[["x", "y"]].to_numpy()).query(out[["x", "y"]].to_numpy(), distance_upper_bound=radius_px)
        ok = np.isfinite(d)
        # Keep the nearest truth per detection.
        order = np.argsort(np.where(ok, d, np.inf), kind="stable")
        taken = set()
        for k in order[: int(ok.sum())]:
            if i[k] not in taken:
                taken.add(i[k])
                out.loc[k, ["matched", "separation_px", "det_row"]] = True, d[k], i[k]
    det = catalog.reset_index(drop=True).add_suffix("_det")
    rows = out.det_row.to_numpy()
    joined = det.reindex(np.where(rows >= 0, rows, -1)).reset_index(drop=True) if len(det) else None
    if joined is not None:
        joined.loc[rows < 0] = np.nan
        out = pd.concat([out, joined], axis=1)
    return out


def mosaic_accuracy(catalog: pd.DataFrame, truth: pd.DataFrame, nx: int, ny: int) -> dict:
    """Completeness, positions and CNN errors for the isolated measurement-range galaxies of a mosaic."""
    sample = truth[isolated_galaxies(truth, nx, ny)]
    m = match_catalog(catalog, sample)
    found = m[m.matched]
    result = {"n_isolated": int(len(sample)), "completeness": float(m.matched.mean()) if len(m) else np.nan,
              "position_offset_p99_px": float(np.percentile(found.separation_px, 99)) if len(found) else np.nan,
              "position_offset_max_px": float(found.separation_px.max()) if len(found) else np.nan,
              "within_half_px": float((found.separation_px < 0.5).mean()) if len(found) else np.nan,
              "overall": {}, "per_bin": {}}
    for p in PARAMETERS:
        if f"cnn_{p}_det" not in found:
            continue
        _binned_stats(result, f"cnn_{p}", found[f"cnn_{p}_det"], found, p)
    return result
