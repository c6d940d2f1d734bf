"""The HTML report of a run: ``OUTDIR/report.html`` with PNG figures in ``OUTDIR/report/``.

Figures: the detections over a block-averaged image of the mosaic, the distributions of
the CNN parameters, the CNN against the classical fit for the fitted objects, and a
gallery of cutouts with the CNN's PSF-convolved model and the residual. Everything is
read back from the run's outputs (catalog, cutouts, run.json), so the report can be
remade at any time.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

from ..io.catalog import CatalogFlag
from .figures import figure_baseline, figure_distributions, figure_gallery, figure_overview

__all__ = ["write_report"]


def _detection_rows(run: dict) -> list[tuple[str, str]]:
    """The detection threshold's row, and the noise correlation's warning if there was one (runs made before
    they were recorded have neither)."""
    d = run.get("detection")
    if not d:
        return []
    sigma = run["config"]["detection"]["threshold_smoothed_sigma"]
    how = "measured on the mosaic" if d["measured"] else "configured"
    rows = [("detection threshold", f"{sigma} × the smoothed image's noise = {d['threshold_per_pixel_rms']:.3f} × the "
                                    f"per-pixel rms (smoothed-noise ratio {d['smoothed_noise_ratio']:.3f}, {how})")]
    warning = run.get("noise_correlation", {}).get("warning")
    return rows + ([("noise correlation", f"warning: {warning}")] if warning else [])


def write_report(outdir) -> Path:
    """Write ``OUTDIR/report.html`` and its figures from a finished run; returns the HTML path.

    Parameters
    ----------
    outdir : path-like
        The run's output directory (catalog.parquet, cutouts.zarr, run.json, manifest.json); the figures go
        into its ``report/`` folder.
    """
    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd

    outdir = Path(outdir)
    run = json.loads((outdir / "run.json").read_text())
    manifest = json.loads((outdir / "manifest.json").read_text())
    columns = ["x", "y", "mag_kron", "cutout_index", "flags", "fit_status", "class", "ref_class",
               *[f"{m}_{p}" for m in ("cnn", "fit") for p in ("mag", "re", "n", "q", "pa")]]
    cat = pd.read_parquet(outdir / "catalog.parquet", columns=columns)
    figdir = outdir / "report"
    figdir.mkdir(exist_ok=True)
    figures = []
    if len(cat):
        figure_overview(run, cat, figdir / "detections.png")
        figures.append(("detections.png", "Detections over the mosaic"))
        figure_distributions(cat, figdir / "distributions.png")
        figures.append(("distributions.png", "Distributions of the detection and CNN parameters"))
        if figure_baseline(cat, figdir / "cnn_vs_fit.png"):
            figures.append(("cnn_vs_fit.png", "CNN against the classical fit"))
        if figure_gallery(outdir, cat, run, figdir / "gallery.png"):
            figures.append(("gallery.png", "Cutouts, CNN models and residuals (unflagged objects, bright to faint)"))
    seconds = [e["seconds"] for e in manifest["completed"].values()]
    stage_totals = {s: sum(d[s] for d in seconds) for s in (seconds[0] if seconds else {})}
    m = run["input"]["mosaic"]
    outside = int(((cat["flags"] & int(CatalogFlag.DOMAIN)) != 0).sum())
    rows = [("mosaic", f"{m['path']} (HDU {m['hdu']}, {m['nx']} x {m['ny']} px)"),
            ("objects", f"{len(cat)}"),
            *_detection_rows(run),
            ("classes", ", ".join(f"{k} {v}" for k, v in cat["class"].value_counts().items())),
            ("classes after the refined fits' choice (ref_class)",
             ", ".join(f"{k} {v}" for k, v in cat["ref_class"].value_counts().items()) or "not refined"),
            ("outside the CNN's training domain (flags 512: the noise, the PSF's FWHM, or a PSF shape the refined "
             "fits disagree with)", f"{outside} ({outside / max(len(cat), 1):.1%})"),
            ("fitted (classical baseline)", f"{int(cat.fit_status.notna().sum())}"),
            ("tiles", f"{manifest['n_tiles']}"), ("model", f"{run['model']} (sha256 {run['model_sha256'][:12]}…)"),
            ("bulge + disk model", f"{run['bd_model']} (sha256 {run['bd_model_sha256'][:12]}…)"),
            ("galsurvey", run["galsurvey_version"]),
            ("task time per stage (s, summed over tiles)",
             ", ".join(f"{k} {v:.1f}" for k, v in stage_totals.items()))]
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    figs = "".join(f'<h2>{html.escape(t)}</h2><img src="report/{f}" alt="{html.escape(t)}">' for f, t in figures)
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>galsurvey run report</title>"
            f"<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}img{{max-width:100%}}"
            f"th{{text-align:left;padding-right:1em}}</style></head><body><h1>galsurvey run report</h1>"
            f"<table>{body}</table>{figs}</body></html>")
    path = outdir / "report.html"
    path.write_text(page)
    return path
