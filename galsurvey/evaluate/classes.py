"""``galsurvey evaluate-classes``: the classifier against stamp sets of known class.

:func:`evaluate_classes` scores the class column on stamp sets of known class (stars,
single Sérsic, bulge + disk): confusion matrix, star/galaxy accuracy per magnitude bin,
sersic/bulge_disk accuracy per B/T bin, beside the classical fits' BIC choice.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..conventions import CLASSES
from ..errors import InputError
from .metrics import MAG_BINS

__all__ = ["classes_markdown", "evaluate_classes"]

_TRUE_CLASS = {"star": "star", "sersic": "sersic", "bulge-disk": "bulge_disk"}
BT_BINS = (0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0)
RE_BINS_ARCSEC = (0.0, 0.06, 0.1, 0.2, 0.5, 2.0)


def _share(mask: np.ndarray) -> dict:
    return {"n": int(mask.size), "accuracy": float(mask.mean()) if mask.size else np.nan}


def evaluate_classes(pairs, out_dir) -> dict:
    """Score ``class`` (and ``ref_class``, ``fit_class`` where present) on ``(measure table, truth table)`` pairs.

    Each truth table's ``model`` column gives the true class. Writes ``classes.json`` and
    ``classes.md`` into ``out_dir``.

    Parameters
    ----------
    pairs : iterable of (path-like, path-like)
        ``(galsurvey measure table, truth table of its stamp store)`` Parquet files, joined on ``stamp_index``.
    out_dir : path-like
        Directory of the report (created if missing).

    Returns
    -------
    dict
        What ``classes.json`` holds: ``n``, ``classes``, ``confusion``, ``star_vs_galaxy`` and
        ``sersic_vs_bulge_disk``.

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
    for method, column in (("cnn", "class"), ("ref", "ref_class"), ("fit", "fit_class")):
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
    """The classifier's tables as Markdown.

    Parameters
    ----------
    result : dict
        The scores, as :func:`evaluate_classes` returns them.
    """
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
                  "class; ref = the refined fits' choice (ref_class), fit = the classical fits' choice by BIC.", "",
                  "| true class | " + " | ".join(f"{m} N | {m} accuracy" for m in methods) + " |",
                  "|---|" + "---|---|" * len(methods)]
        for key in per[methods[0]]:
            label = "sersic" if key == "sersic" else "bulge_disk, B/T " + key.removeprefix("bulge_disk_bt_")
            cells = [f"{per[m][key]['n']} | {per[m][key]['accuracy']:.3f}" if key in per[m] else "– | –"
                     for m in methods]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
