"""``galsurvey evaluate``: CNN and classical fit against the truth, per bin of true magnitude.

Errors per kind of parameter (``ERRORS``): magnitude, axis ratio and B/T absolute (pred −
true), radius and Sérsic index relative (pred / true − 1), position angle absolute and
wrapped to [−90°, 90°). In each 1-mag bin of true (total) magnitude: bias = median error,
dispersion = 68th percentile of |error − median|, outlier fraction = share of |error|
above ``OUTLIER``; coverage = share of truths inside the predicted ±1σ and ±2σ. A
single-Sérsic truth table is evaluated on ``mag, re, n, q, pa``; a bulge + disk one on
``BULGE_DISK_EVALUATED`` (each component's parameters only where it holds at least
``COMPONENT_MIN_FRACTION`` of the light). Writes ``metrics.json``, ``metrics.md`` and PNG
figures like Figs. 2 and 3 of Tuccillo et al. 2017.

:func:`evaluate_classes` scores the class column on stamp sets of known class (stars,
single Sérsic, bulge + disk): confusion matrix, star/galaxy accuracy per magnitude bin,
sersic/bulge_disk accuracy per B/T bin, beside the classical fits' BIC choice.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .conventions import CLASSES, SERSIC_PARAMETERS, wrap_pa_difference
from .errors import InputError
from .io.tables import read_table_metadata

__all__ = ["BULGE_DISK_EVALUATED", "ERRORS", "OUTLIER", "SERSIC_EVALUATED", "evaluate", "evaluate_classes",
           "isolated_galaxies", "match_catalog", "mosaic_accuracy", "parameter_errors", "scaled_sigma"]

PARAMETERS = SERSIC_PARAMETERS
ERRORS = {"mag": "Δmag", "re": "Δre/re", "n": "Δn/n", "q": "Δq", "pa": "ΔPA [deg]", "bt": "ΔB/T"}
#: Outlier thresholds on |error|, per kind of parameter.
OUTLIER = {"mag": 0.5, "re": 0.5, "n": 0.5, "q": 0.2, "pa": 30.0, "bt": 0.2}
#: PA errors are counted only where the shape is measurable (q_true <= this).
PA_Q_MAX = 0.8
MAG_BINS = (18.0, 19.0, 20.0, 21.0, 22.0, 23.0)
#: A bulge (disk) parameter is evaluated only where the true B/T (1 - B/T) is at least this.
COMPONENT_MIN_FRACTION = 0.2


@dataclass(frozen=True)
class Evaluated:
    """One evaluated parameter: the measure column ``<method>_<name>`` against the truth column ``truth``."""

    name: str
    truth: str
    kind: str
    where: str = ""
    select: Callable | None = None  # truth table -> bool array of the rows evaluated

    def rows(self, truth: pd.DataFrame) -> np.ndarray:
        return np.ones(len(truth), bool) if self.select is None else np.asarray(self.select(truth), bool)


SERSIC_EVALUATED = tuple(
    Evaluated(p, p, p, *((f"q ≤ {PA_Q_MAX}", lambda t: t.q <= PA_Q_MAX) if p == "pa" else ()))
    for p in PARAMETERS)


def _bulge(t):
    return t.bt >= COMPONENT_MIN_FRACTION


def _disk(t):
    return t.bt <= 1.0 - COMPONENT_MIN_FRACTION


_B, _D = f"B/T ≥ {COMPONENT_MIN_FRACTION}", f"B/T ≤ {1 - COMPONENT_MIN_FRACTION:g}"
BULGE_DISK_EVALUATED = (
    Evaluated("bd_mag", "mag", "mag"),
    Evaluated("bt", "bt", "bt"),
    Evaluated("bulge_mag", "bulge_mag", "mag", _B, _bulge),
    Evaluated("bulge_re", "bulge_re", "re", _B, _bulge),
    Evaluated("bulge_n", "bulge_n", "n", _B, _bulge),
    Evaluated("bulge_q", "bulge_q", "q", _B, _bulge),
    Evaluated("disk_mag", "disk_mag", "mag", _D, _disk),
    Evaluated("disk_re", "disk_re", "re", _D, _disk),
    Evaluated("disk_q", "disk_q", "q", _D, _disk),
    Evaluated("disk_pa", "disk_pa", "pa", f"{_D}, disk q ≤ {PA_Q_MAX}", lambda t: _disk(t) & (t.disk_q <= PA_Q_MAX)),
    Evaluated("total_re", "total_re", "re"),
)


def parameter_errors(pred, true, parameter: str) -> np.ndarray:
    """Errors of one parameter in the documented sense (relative for radii and indices); arrays or Series.

    A component's parameter (``bulge_re``, ``disk_pa``, ...) is treated as its kind (``re``, ``pa``).
    """
    p, t = np.asarray(pred, dtype=float), np.asarray(true, dtype=float)
    kind = parameter.rsplit("_", 1)[-1]
    if kind in ("re", "n"):
        return p / t - 1.0
    if kind == "pa":
        return wrap_pa_difference(p - t)
    return p - t


def scaled_sigma(sigma, true, parameter: str) -> np.ndarray:
    """A 1-sigma error in the units of :func:`parameter_errors` (relative for radii and indices)."""
    return sigma / true if parameter.rsplit("_", 1)[-1] in ("re", "n") else sigma


def _stats(err: np.ndarray, kind: str) -> dict:
    """Statistics of the finite errors; ``missing`` counts the non-finite (null) measurements."""
    finite = np.isfinite(err)
    missing = int(np.count_nonzero(~finite))
    err = err[finite]
    if len(err) == 0:
        return {"n": 0, "bias": np.nan, "dispersion": np.nan, "outliers": np.nan, "missing": missing}
    med = float(np.median(err))
    return {"n": int(len(err)), "bias": med, "dispersion": float(np.percentile(np.abs(err - med), 68)),
            "outliers": float(np.mean(np.abs(err) > OUTLIER[kind])), "missing": missing}


def _binned_stats(result: dict, key: str, pred, truth: pd.DataFrame, spec: Evaluated) -> tuple[np.ndarray, np.ndarray]:
    """Fill ``result["overall"][key]`` and ``result["per_bin"][f"{key}_{lo}-{hi}"]`` (bins of true magnitude)
    with the error statistics of ``pred`` against ``truth``; returns the errors and the rows used."""
    err = parameter_errors(pred, truth[spec.truth], spec.kind)
    use = spec.rows(truth)
    result["overall"][key] = _stats(err[use], spec.kind)
    for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
        sel = use & truth.mag.between(lo, hi, inclusive="left").to_numpy()
        result["per_bin"][f"{key}_{lo:g}-{hi:g}"] = _stats(err[sel], spec.kind)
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
    specs = BULGE_DISK_EVALUATED if "bt" in truth else SERSIC_EVALUATED
    missing = [s.truth for s in specs if s.truth not in truth]
    if missing:
        raise InputError(f"{truth_path} has no {', '.join(missing)} columns; give the truth table of a "
                         f"sersic or bulge-disk stamp set")
    if pred.stamp_index.duplicated().any() or truth.stamp_index.duplicated().any():
        raise InputError("stamp_index repeats in a table; give one row per stamp")
    data = pred.merge(truth, on="stamp_index", how="inner")
    if len(data) != len(pred):
        raise InputError(f"{len(pred) - len(data)} rows of {pred_path} have no truth in {truth_path}")
    meta = read_table_metadata(pred_path)
    methods = [m for m in ("fit", "cnn") if f"{m}_{specs[0].name}" in data]
    bins = list(zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True))
    result = {"n": int(len(data)), "model": "bulge-disk" if specs is BULGE_DISK_EVALUATED else "sersic",
              "methods": methods, "bins": bins, "outlier_thresholds": OUTLIER,
              "parameters": [{"name": s.name, "kind": s.kind, "where": s.where} for s in specs],
              "per_bin": {}, "overall": {}, "coverage": {}}
    if methods == ["fit", "cnn"]:
        # Compare on the same galaxies: where the fit ran (not on stamps the CNN called stars).
        data = data[data["fit_status" if specs is SERSIC_EVALUATED else "fit_bd_status"].notna()]
        result["n_compared"] = int(len(data))
    for method in methods:
        for spec in specs:
            key = f"{method}_{spec.name}"
            err, use = _binned_stats(result, key, data[key], data, spec)
            sigma = scaled_sigma(data[f"{key}_err"].to_numpy(float), data[spec.truth].to_numpy(float), spec.kind)
            ok = use & np.isfinite(err) & np.isfinite(sigma)
            result["coverage"][key] = {
                "1sigma": float(np.mean(np.abs(err[ok]) <= sigma[ok])),
                "2sigma": float(np.mean(np.abs(err[ok]) <= 2 * sigma[ok]))}
        for status in ("status", "bd_status"):
            if f"{method}_{status}" in data:
                result[f"{method}_{status}"] = data[f"{method}_{status}"].value_counts().to_dict()
    result["seconds_per_galaxy"] = {"cnn": meta.get("cnn_seconds_per_stamp"), "fit": meta.get("fit_seconds_per_stamp")}
    if result["seconds_per_galaxy"]["fit"] and result["seconds_per_galaxy"]["cnn"]:
        result["speedup"] = result["seconds_per_galaxy"]["fit"] / result["seconds_per_galaxy"]["cnn"]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    (out_dir / "metrics.md").write_text(markdown_report(result))
    if make_plots:
        plot_error_bins(data, methods, out_dir, specs)
        if specs is BULGE_DISK_EVALUATED:
            plot_bulge_disk(data, methods, out_dir)
    return result


def markdown_report(result: dict) -> str:
    """The per-bin table (method side by side), coverage and speed as Markdown."""
    methods = result["methods"]
    params = result.get("parameters") or [{"name": p, "kind": p, "where": ""} for p in PARAMETERS]
    kinds = dict.fromkeys(q["kind"] for q in params)
    subsets = "; ".join(f"{q['name']} only for {q['where']}" for q in params if q["where"])
    compared = f" ({result['n_compared']} with both methods)" if "n_compared" in result else ""
    lines = [f"Stamps: {result['n']}{compared}. Errors: {', '.join(f'{k} {ERRORS[k]}' for k in kinds)}. "
             f"Outliers: |error| > " + ", ".join(f"{OUTLIER[k]:g} ({k})" for k in kinds)
             + f". {subsets}. Bins of true (total) magnitude.", ""]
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
                cells.append(f"{s['bias']:+.4f} | {s['dispersion']:.4f} | {s['outliers']:.3f}")
            label = f"{lo:g}–{hi:g}" if hi is not None else "18–23"
            lines.append(f"| {p} | {label} | {count} | " + " | ".join(cells) + " |")
    lines += ["", "| parameter | " + " | ".join(f"{m} ±1σ | {m} ±2σ" for m in methods) + " |",
              "|" + "---|" * (1 + 2 * len(methods))]
    for p in (q["name"] for q in params):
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
        for status in ("status", "bd_status"):
            if f"{m}_{status}" in result:
                lines += ["", f"{m} {status.replace('_', ' ')}: "
                          + ", ".join(f"{k} {v}" for k, v in result[f"{m}_{status}"].items())]
    return "\n".join(lines) + "\n"


_TITLES = {"fit": "classical fit (pyimfit)", "cnn": "CNN"}


def plot_error_bins(data: pd.DataFrame, methods: list[str], out_dir: Path, specs=SERSIC_EVALUATED) -> None:
    """Fig. 2 style: mean and scatter of the error per magnitude bin; fit left, CNN right."""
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
            ax.errorbar(centres, means, yerr=scatter, fmt="o", color="C0" if m == "fit" else "C3", capsize=3)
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
    """Fig. 3 style: true against predicted bulge flux and B/T, per method, coloured by true magnitude."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .conventions import mag_to_flux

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
    for spec in SERSIC_EVALUATED:
        if f"cnn_{spec.name}_det" not in found:
            continue
        _binned_stats(result, f"cnn_{spec.name}", found[f"cnn_{spec.name}_det"], found, spec)
    return result


# --------------------------------------------------------------------------------------
# The classifier against stamp sets of known class

_TRUE_CLASS = {"star": "star", "sersic": "sersic", "bulge-disk": "bulge_disk"}
BT_BINS = (0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0)
RE_BINS_ARCSEC = (0.0, 0.06, 0.1, 0.2, 0.5, 2.0)


def _share(mask: np.ndarray) -> dict:
    return {"n": int(mask.size), "accuracy": float(mask.mean()) if mask.size else np.nan}


def evaluate_classes(pairs, out_dir) -> dict:
    """Score ``class`` (and ``fit_class`` where present) on ``(measure table, truth table)`` pairs.

    Each truth table's ``model`` column gives the true class. Writes ``classes.json`` and
    ``classes.md`` into ``out_dir``.

    Raises
    ------
    InputError
        If a table cannot be read or lacks the class columns.
    """
    frames = []
    for pred_path, truth_path in pairs:
        try:
            pred, truth = pd.read_parquet(pred_path), pd.read_parquet(truth_path)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read {pred_path} or {truth_path} as Parquet: {exc}") from None
        if "class" not in pred or "model" not in truth:
            raise InputError(f"{pred_path} has no class column or {truth_path} no model column; give "
                             f"'galsurvey measure' tables and the truth tables of their stamp stores")
        data = pred.merge(truth, on="stamp_index", how="inner", suffixes=("", "_truth"))
        data["true_class"] = data.model.map(_TRUE_CLASS)
        frames.append(data)
    data = pd.concat(frames, ignore_index=True)
    size = data.total_re if "total_re" in data else pd.Series(np.nan, index=data.index)
    data["size_re"] = data["re"].fillna(size) if "re" in data else size
    in_range = data.mag.between(MAG_BINS[0], MAG_BINS[-1]).to_numpy()
    true, chosen = data.true_class.to_numpy(), data["class"].fillna("none").to_numpy()
    result = {"n": int(len(data)), "classes": list(CLASSES),
              "confusion": {t: {c: int(np.sum((true == t) & (chosen == c))) for c in CLASSES}
                            for t in CLASSES if np.any(true == t)}}
    is_star, said_star = true == "star", chosen == "star"
    correct = (is_star == said_star)[in_range]
    result["star_vs_galaxy"] = {
        "all": _share(correct),
        "per_mag_bin": {f"{lo:g}-{hi:g}": _share((is_star == said_star)[data.mag.between(lo, hi, "left").to_numpy()])
                        for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True)},
        "stars_called_galaxies": float(np.mean(~said_star[is_star & in_range])) if np.any(is_star) else np.nan,
        "galaxies_called_stars": float(np.mean(said_star[~is_star & in_range])) if np.any(~is_star) else np.nan,
        "galaxies_called_stars_per_re_bin": {
            f"{lo:g}-{hi:g}": _share(said_star[sel]) for lo, hi in zip(RE_BINS_ARCSEC[:-1], RE_BINS_ARCSEC[1:],
                                                                      strict=True)
            for sel in [~is_star & in_range & data.size_re.between(lo, hi, "left").to_numpy()]},
    }
    galaxies = ~is_star & in_range & (chosen != "star")
    per_bt = {}
    for method, column in (("cnn", "class"), ("fit", "fit_class")):
        if column not in data or data[column].isna().all():
            continue
        said = data[column].to_numpy()
        rows = galaxies & pd.notna(said)
        entry = {"sersic": _share(said[rows & (true == "sersic")] == "sersic")}
        if "bt" in data:
            for lo, hi in zip(BT_BINS[:-1], BT_BINS[1:], strict=True):
                sel = rows & (true == "bulge_disk") & data.bt.between(lo, hi, "left" if hi < 1 else "both").to_numpy()
                entry[f"bulge_disk_bt_{lo:g}-{hi:g}"] = _share(said[sel] == "bulge_disk")
        per_bt[method] = entry
    result["sersic_vs_bulge_disk"] = per_bt
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "classes.json").write_text(json.dumps(result, indent=2) + "\n")
    (out_dir / "classes.md").write_text(classes_markdown(result))
    return result


def classes_markdown(result: dict) -> str:
    """The classifier's tables as Markdown."""
    classes = result["classes"]
    lines = ["Confusion matrix (rows: true class, columns: CNN class; counts, all magnitudes):", "",
             "| true \\ CNN | " + " | ".join(classes) + " |", "|---|" + "---|" * len(classes)]
    for t, row in result["confusion"].items():
        lines.append(f"| {t} | " + " | ".join(str(row[c]) for c in classes) + " |")
    sg = result["star_vs_galaxy"]
    lines += ["", f"Star vs galaxy, 18–23 mag: accuracy **{sg['all']['accuracy']:.4f}** (N = {sg['all']['n']}); "
              f"stars called galaxies {sg['stars_called_galaxies']:.4f}, galaxies called stars "
              f"{sg['galaxies_called_stars']:.4f}.", "", "| mag bin | N | accuracy |", "|---|---|---|"]
    lines += [f"| {k} | {v['n']} | {v['accuracy']:.4f} |" for k, v in sg["per_mag_bin"].items()]
    lines += ["", "Galaxies called stars, per bin of true semi-major half-light radius (total_re for bulge + disk):",
              "", "| re bin [arcsec] | N | share called star |", "|---|---|---|"]
    lines += [f"| {k} | {v['n']} | {v['accuracy']:.4f} |" for k, v in sg["galaxies_called_stars_per_re_bin"].items()]
    per = result["sersic_vs_bulge_disk"]
    if per:
        methods = list(per)
        lines += ["", "Single Sérsic vs bulge + disk (galaxies of 18–23 mag not called stars): share given the true "
                  "class; fit = the classical fits' choice by BIC.", "",
                  "| true class | " + " | ".join(f"{m} N | {m} accuracy" for m in methods) + " |",
                  "|---|" + "---|---|" * len(methods)]
        for key in per[methods[0]]:
            label = "sersic" if key == "sersic" else "bulge_disk, B/T " + key.removeprefix("bulge_disk_bt_")
            cells = [f"{per[m][key]['n']} | {per[m][key]['accuracy']:.3f}" if key in per[m] else "– | –"
                     for m in methods]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
