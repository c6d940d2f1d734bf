"""The models across observing conditions: bias, σ68, outliers and ±1σ coverage per magnitude bin at each
noise level and PSF, on stamps and on pipeline cutouts, and the classifier's confusion on cutouts.

    python benchmarks/conditions_sweep.py simulate DATA [--n 500] [--kinds cutouts]  # test sets (stamps, cutouts)
    python benchmarks/conditions_sweep.py measure DATA NAME [MODEL_DIR [BD_MODEL_DIR]] [--refine [--refine-bd none]
        [--no-refine-prior]]
    python benchmarks/conditions_sweep.py report DATA NAME[:ref] [NAME ...] [--reference NAME] -o docs/results/DIR

Test sets (seeds 900+, never used in training; a set's seed is fixed by its name, and a cutout set simulated with a
larger ``--n`` was checked to hold the smaller one's objects and more; a stamp set of another ``--n`` shares only
its first magnitudes): single-Sérsic stamps at noise 0.5, 1, 2, 3
× CANDELS-Wide and PSF FWHM 0.16″, the default (0.183″ by galsurvey.psf_image.psf_fwhm_arcsec) and 0.22″ (12
cells); bulge + disk stamps at the four noise levels (default PSF); cutout sets (stars, single Sérsic, bulge + disk
of 18-23 mag and fainter neighbours in simulated fields, through the pipeline's detection) at the four noise levels
(default PSF) and at 1× with the two other PSFs, and one with a Moffat PSF (β = 3, FWHM 0.20″).
``measure`` runs ``galsurvey measure`` with a model set (default: the shipped one) on every set (``--refine``:
with the refined fits too, the bulge + disk one on every galaxy whatever its class, ``--refine-bd all``, so that
it is evaluated on all bulge + disks; ``--refine-bd`` and ``--no-refine-prior`` pass other refinements on);
``report`` writes ``conditions.json`` and ``conditions.md``, for
``NAME:ref`` from the refined fits' ``ref_*`` columns of ``NAME``'s tables instead of the CNN's; σ68 at the Wide
condition is compared with ``--reference``'s (default: the first other name's).

A bias is given ± its standard error and a coverage with its binomial one, and each target says in how many bins
(cells) it is missed by more than :data:`BEYOND_SIGMA` of them: the worst of 60 bins of ~90 galaxies is mostly the
sample's scatter (with 500 stamps a set the CNN's worst-bin re and n biases read 3.1× and 3.9× the target; with
3,000, 1.9× and 1.9×: docs/results.md, "The targets on 3,000 stamps a cell").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from galsurvey.config import PipelineConfig
from galsurvey.evaluate.metrics import (
    BULGE_DISK_EVALUATED,
    COMPONENT_MIN_FRACTION,
    MAG_BINS,
    SERSIC_EVALUATED,
    coverage_error,
    error_stats,
    parameter_errors,
    scaled_sigma,
)

GALSURVEY = (sys.executable, "-m", "galsurvey.cli")
NOISE = (0.5, 1.0, 2.0, 3.0)
FWHM = (0.16, None, 0.22)  # None: the instrument's own PSF
MOFFAT = (1.0, 0.20, 3.0)  # noise factor, FWHM, beta
KINDS = ("sersic", "bulge-disk", "cutouts")


def _name(kind, factor, fwhm, beta=None):
    psf = "default" if fwhm is None else f"{fwhm:.2f}" + ("" if beta is None else f"moffat{beta:g}")
    return f"{kind}_noise{factor:g}_psf{psf}"


def test_sets():
    """(name, kind, noise factor, FWHM, beta, seed) of every test set."""
    sets, seed = [], 900
    for fwhm in FWHM:
        for f in NOISE:
            sets.append((_name("sersic", f, fwhm), "sersic", f, fwhm, None, seed))
            seed += 1
    for f in NOISE:
        sets.append((_name("bd", f, None), "bulge-disk", f, None, None, seed))
        seed += 1
    for f, fwhm in [*((f, None) for f in NOISE), (1.0, 0.16), (1.0, 0.22)]:
        sets.append((_name("cutouts", f, fwhm), "cutouts", f, fwhm, None, seed))
        seed += 1
    f, fwhm, beta = MOFFAT
    sets.append((_name("cutouts", f, fwhm, beta), "cutouts", f, fwhm, beta, seed))
    return sets


def simulate(data: Path, n: int, kinds: tuple[str, ...] = KINDS) -> None:
    """The test sets of ``kinds`` (of :data:`KINDS`) with ``n`` stamps or cutouts each, into ``data``; sets
    already there are kept."""
    from galsurvey.config import dump_config
    from galsurvey.sim.cutouts import condition_config, fixed_condition

    if unknown := set(kinds) - set(KINDS):
        raise ValueError(f"unknown kinds of test set {sorted(unknown)}; expected some of {KINDS}")

    data.mkdir(parents=True, exist_ok=True)
    base = PipelineConfig()
    for name, kind, f, fwhm, beta, seed in test_sets():
        out = data / name
        if out.exists() or kind not in kinds:
            continue
        condition = fixed_condition(base, f, fwhm, beta)
        config = condition_config(base, condition)
        if kind == "cutouts":
            extra = {"moffat_beta_range": (beta, beta)} if beta else {}
            if fwhm is not None:
                extra["psf_fwhm_range_arcsec"] = (fwhm, fwhm)
            # Galaxies of 18-23 mag only (the evaluated range), fainter ones as neighbours.
            depth = config.noise.depth_5sigma_ab
            cond = dataclasses.replace(base.conditions, noise_factor_range=(f, f),
                                       moffat_fraction=float(beta is not None), bright_mag=18.0,
                                       limit_below_depth_mag=depth - 23.0, **extra)
            config = base.replace(conditions=cond)
            if fwhm is None:  # the instrument's own PSF: the FWHM its optical model has
                from galsurvey.psf_image import psf_fwhm_arcsec
                from galsurvey.sim.psf import build_psf

                own = psf_fwhm_arcsec(build_psf(base.instrument).image, base.instrument.pixel_scale_arcsec)
                config = config.replace(conditions=dataclasses.replace(cond, psf_fwhm_range_arcsec=(own, own)))
        path = data / f"{name}.yaml"
        path.write_text(dump_config(config))
        cmd = [*GALSURVEY, "simulate", kind if kind == "cutouts" else "stamps", str(out), "--n", str(n),
               "--seed", str(seed), "--config", str(path), "--quiet"]
        if kind != "cutouts":
            cmd += ["--model", kind]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)


def measure(data: Path, label: str, model_dir: str | None, bd_model_dir: str | None, refine: bool = False,
            refine_options: tuple[str, ...] = ("--refine-bd", "all")) -> None:
    for name, *_ in test_sets():
        out = data / f"{name}.{label}.parquet"
        if out.exists() or not (data / name).exists():
            continue
        cmd = [*GALSURVEY, "measure", str(data / name), "-o", str(out), "--quiet", "--force-domain"]
        if model_dir:
            cmd += ["--model", model_dir]
        if bd_model_dir:
            cmd += ["--bd-model", bd_model_dir]
        cmd += ["--refine", *refine_options] if refine else ["--no-refine"]
        print(" ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)


def parameter_stats(data: pd.DataFrame, specs, names=None, method: str = "cnn") -> dict:
    """Per evaluated parameter, overall (18-23 mag) and per 1-mag bin: bias, σ68, outliers, coverage, of the
    ``method`` columns (``cnn`` or ``ref``)."""
    out = {}
    for spec in specs:
        if names and spec.name not in names:
            continue
        key = f"{method}_{spec.name}"
        err = parameter_errors(data[key], data[spec.truth], spec.kind)
        sigma = scaled_sigma(data[f"{key}_err"].to_numpy(float), data[spec.truth].to_numpy(float), spec.kind)
        use = spec.rows(data) & data.mag.between(MAG_BINS[0], MAG_BINS[-1], inclusive="left").to_numpy()
        entry = {"all": _cell(err[use], sigma[use], spec.kind)}
        for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
            sel = use & data.mag.between(lo, hi, inclusive="left").to_numpy()
            entry[f"{lo:g}-{hi:g}"] = _cell(err[sel], sigma[sel], spec.kind)
        out[spec.name] = entry
    return out


def _cell(err, sigma, kind) -> dict:
    stats = error_stats(err, kind)
    ok = np.isfinite(err) & np.isfinite(sigma)
    stats["coverage"] = float(np.mean(np.abs(err[ok]) <= sigma[ok])) if ok.any() else float("nan")
    stats["coverage_n"] = int(ok.sum())
    return stats


def _confusion(data: pd.DataFrame, column: str = "class") -> dict:
    """Class recall on cutouts of 18-23 mag (stars, single Sérsics, bulge + disks with 0.2 <= B/T <= 0.8), of the
    CNN's ``class`` or the refined fits' ``ref_class``: per true class the number of objects, the share called
    each class, and under ``bins`` the number and recall per 1-mag bin; the star/galaxy accuracy."""
    sel = data.mag.between(MAG_BINS[0], MAG_BINS[-1], inclusive="left")
    truth = data.model.map({"star": "star", "sersic": "sersic", "bulge-disk": "bulge_disk"})
    out = {}
    for cls in ("star", "sersic", "bulge_disk"):
        rows = sel & (truth == cls)
        if cls == "bulge_disk":
            rows &= data.bt.between(COMPONENT_MIN_FRACTION, 1.0 - COMPONENT_MIN_FRACTION)
        called = data.loc[rows, column].value_counts(normalize=True)
        out[cls] = {"n": int(rows.sum()), **{k: float(v) for k, v in called.items()}}
        by_bin = {}
        for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True):
            in_bin = rows & data.mag.between(lo, hi, inclusive="left")
            by_bin[f"{lo:g}-{hi:g}"] = {"n": int(in_bin.sum()),
                                        "recall": float((data.loc[in_bin, column] == cls).mean()) if in_bin.any()
                                        else float("nan")}
        out[cls]["bins"] = by_bin
    galaxy = sel & (truth != "star")
    star_ok = (data.loc[sel & (truth == "star"), column] == "star").sum()
    gal_ok = (data.loc[galaxy, column] != "star").sum()
    out["star_galaxy_accuracy"] = float((star_ok + gal_ok) / max(int(sel.sum()), 1))
    return out


#: The bulge + disk parameters reported.
_BD_NAMES = {"bd_mag", "bt", "disk_re", "bulge_re"}


def report(data: Path, labels: list[str], out: Path, reference: str | None = None) -> None:
    if reference is not None and reference not in labels:
        raise SystemExit(f"--reference {reference} is not one of the labels reported ({' '.join(labels)})")
    result = {}
    for label in labels:
        result[label] = {}
        stem, _, method = label.partition(":")
        method = method or "cnn"
        for name, kind, f, fwhm, beta, _ in test_sets():
            path = data / f"{name}.{stem}.parquet"
            if not path.exists():
                continue
            pred = pd.read_parquet(path)
            truth = pd.read_parquet(data / name / "truth.parquet")
            merged = pred.merge(truth, on="stamp_index", suffixes=("", "_truth"))
            entry = {"noise_factor": f, "psf_fwhm_arcsec": fwhm, "moffat_beta": beta, "n": int(len(merged))}
            if method == "ref" and "ref_bd_mag" not in merged:  # measured before the bulge + disk refinement
                if kind != "bulge-disk":
                    single = merged[merged["model"] == "sersic"] if kind == "cutouts" else merged
                    entry["sersic"] = parameter_stats(single, SERSIC_EVALUATED, method="ref")
            elif kind == "sersic":
                entry["sersic"] = parameter_stats(merged, SERSIC_EVALUATED, method=method)
            elif kind == "bulge-disk":
                entry["bulge_disk"] = parameter_stats(merged, BULGE_DISK_EVALUATED, _BD_NAMES, method=method)
            else:
                entry["sersic"] = parameter_stats(merged[merged.model == "sersic"], SERSIC_EVALUATED, method=method)
                entry["bulge_disk"] = parameter_stats(merged[merged.model == "bulge-disk"], BULGE_DISK_EVALUATED,
                                                      _BD_NAMES, method=method)
                if method == "cnn" or "ref_class" in merged:
                    entry["classes"] = _confusion(merged, "class" if method == "cnn" else "ref_class")
            result[label][name] = entry
    out.mkdir(parents=True, exist_ok=True)
    (out / "conditions.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "conditions.md").write_text(markdown(result, labels, reference))
    print(f"wrote {out / 'conditions.json'} and {out / 'conditions.md'}")


def _fmt(x, digits=3):
    return "—" if x is None or not np.isfinite(x) else f"{x:+.{digits}f}" if digits < 0 else f"{x:.{digits}f}"


_BINS = [f"{lo:g}-{hi:g}" for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:], strict=True)]


#: The issue's bias targets: |bias| within these in every cell and 1-mag bin (re and n relative).
BIAS_LIMITS = {"mag": 0.02, "re": 0.02, "n": 0.02, "q": 0.01}
#: A bin or cell counts as beyond a target where it lies beyond it by more than this many of its standard errors:
#: 3, not 2, because a target is checked in up to 60 bins, and at 2 one bin in 44 would be beyond it by chance.
BEYOND_SIGMA = 3.0


def _bias_excess(c: dict, limit: float) -> float:
    """How far a bin's bias lies beyond ±``limit``, in its standard errors (negative inside; NaN unknown)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return float((abs(c["bias"]) - limit) / c.get("bias_err", np.nan))


def _coverage_excess(c: dict) -> float:
    """How far a cell's coverage lies outside 0.63-0.73, in the binomial standard errors of a coverage on target
    over the objects it was counted on (:func:`~galsurvey.evaluate.metrics.coverage_error`; NaN where none)."""
    return max(0.63 - c["coverage"], c["coverage"] - 0.73) / coverage_error(c.get("coverage_n", c["n"]))


def targets(result: dict, label: str, reference: str | None) -> list[tuple[str, str, str]]:
    """(target, measured, verdict) rows: the issue's targets on this sweep, for model set ``label``."""
    r = result[label]
    stamps = {k: v for k, v in r.items() if k.startswith("sersic_")}
    rows = []
    if stamps:  # (a directory of cutout sets only has none)
        for p, limit in BIAS_LIMITS.items():
            bins = [e["sersic"][p][b] for e in stamps.values() for b in _BINS]
            worst = max(bins, key=lambda c: abs(c["bias"]) if np.isfinite(c["bias"]) else -1.0)
            beyond = _beyond([_bias_excess(c, limit) for c in bins])
            rows.append((f"{p} bias within ±{limit} in every cell and 1-mag bin 18–23 (stamps)",
                         f"{abs(worst['bias']):.3f}{_pm(worst.get('bias_err'))}; "
                         f"{beyond} of {len(bins)} bins beyond it by > {BEYOND_SIGMA:g}σ",
                         "met" if abs(worst["bias"]) <= limit else f"missed ({abs(worst['bias']) / limit:.1f}×)"))
        for p in BIAS_LIMITS:
            cells = [e["sersic"][p]["all"] for e in stamps.values()]
            cov = [c["coverage"] for c in cells]
            ok = 0.63 <= min(cov) and max(cov) <= 0.73
            beyond = _beyond([_coverage_excess(c) for c in cells])
            rows.append((f"{p} ±1σ coverage 0.63–0.73 in every cell (stamps, 18–23)",
                         f"{min(cov):.2f}–{max(cov):.2f}; "
                         f"{beyond} of {len(cells)} cells outside by > {BEYOND_SIGMA:g}σ",
                         "met" if ok else "missed"))
    wide = "sersic_noise1_psfdefault"
    if reference and wide in r and wide in result.get(reference, {}):
        ratio = max(r[wide]["sersic"][p][b]["dispersion"] / result[reference][wide]["sersic"][p][b]["dispersion"]
                    for p in BIAS_LIMITS for b in _BINS)
        rows.append((f"σ68 at the Wide condition ≤ 1.1× {reference}'s, every bin (mag, re, n, q)", f"{ratio:.2f}×",
                     "met" if ratio <= 1.1 else "missed"))
    cut = "cutouts_noise1_psfdefault"
    if cut in r and wide in r:
        ratio = max(r[cut]["sersic"][p]["all"]["dispersion"] / r[wide]["sersic"][p]["all"]["dispersion"]
                    for p in BIAS_LIMITS)
        n_cut = r[cut]["sersic"]["mag"]["all"]["n"]
        # The worst of four ratios of σ68 over a few hundred galaxies is biased high (benchmarks/cutout_gap.py
        # gives each ratio with its bootstrap interval).
        rows.append(("σ68 cutouts / stamps at the Wide condition ≤ 1.1 (18–23, mag, re, n, q)",
                     f"{ratio:.2f} ({n_cut} single Sérsics)", "met" if ratio <= 1.1 else "missed"))
    classes = [e["classes"] for k, e in r.items() if "classes" in e]
    if classes:
        for key, name, limit in (("star_galaxy_accuracy", "star/galaxy accuracy", 0.99),
                                 ("sersic", "single Sérsic called sersic", 0.90),
                                 ("bulge_disk", "bulge + disk (0.2 ≤ B/T ≤ 0.8) called bulge_disk", 0.90)):
            values = [c[key] if key == "star_galaxy_accuracy" else c[key].get(key, 0.0) for c in classes]
            rows.append((f"{name} ≥ {limit:.0%} on cutouts, 18–23 mag, every set", f"{min(values):.4f}",
                         "met" if min(values) >= limit else "missed"))
    bd = [e["bulge_disk"]["bt"][b]["dispersion"] for k, e in r.items() if k.startswith("bd_") and "bulge_disk" in e
          for b in ("18-19", "19-20", "20-21")]
    if bd:
        rows.append(("B/T σ68 ≤ 0.1 at 18–21 mag at every noise level (stamps)", f"{max(bd):.3f}",
                     "met" if max(bd) <= 0.1 else "missed"))
    return rows


def _beyond(z) -> str:
    """How many of the distances ``z`` beyond a target (in standard errors, negative inside) exceed
    :data:`BEYOND_SIGMA`; ``"?"`` for results written before the errors were."""
    z = np.asarray(z, dtype=float)
    return "?" if np.isnan(z).all() else str(int(np.sum(z > BEYOND_SIGMA)))


def _pm(err) -> str:
    return "" if err is None or not np.isfinite(err) else f" ± {err:.3f}"


def _recall(classes: dict, cls: str) -> str:
    """``share ± half-width (n)`` of the objects of true class ``cls`` called ``cls``: the half-width of the
    68% Wilson score interval (the binomial standard error for shares away from 0 and 1, nonzero at them)."""
    n, share = classes[cls]["n"], classes[cls].get(cls, 0.0)
    if not n:
        return "— (0)"
    half = np.sqrt(share * (1 - share) / n + 1 / (4 * n * n)) / (1 + 1 / n)
    return f"{share:.3f} ± {half:.3f} ({n})"


def _bias_cell(c: dict, p: str) -> str:
    """A bin's bias ± its error, marked * where beyond the target by more than :data:`BEYOND_SIGMA` of them."""
    mark = "*" if _bias_excess(c, BIAS_LIMITS[p]) > BEYOND_SIGMA else ""
    return (f"{c['bias']:+.3f}" if np.isfinite(c["bias"]) else "—") + _pm(c["bias_err"]) + mark


def _bin_table(result: dict, labels: list[str], title: str, notes: list[str], cell, include=None) -> list[str]:
    """A table of the single-Sérsic results, a row per set, model and parameter (mag, re, n, q) and a column per
    magnitude bin: ``cell(bin's statistics, parameter)``, for the sets where ``include(name, the set's sersic
    statistics)`` holds (default: all)."""
    lines = ["", f"### {title}", "", *(line for note in notes for line in (note, "")),
             "| set | model | param | " + " | ".join(b.replace("-", "–") for b in _BINS) + " |",
             "|---|---|---|" + "---|" * len(_BINS)]
    for name, *_ in test_sets():
        for label in labels:
            e = result[label].get(name)
            if not e or "sersic" not in e or (include and not include(name, e["sersic"])):
                continue
            for p in BIAS_LIMITS:
                lines.append(f"| {name} | {label} | {p} | " + " | ".join(cell(e["sersic"][p][b], p) for b in _BINS)
                             + " |")
    return lines


def _coverage_spread(result: dict, labels: list[str]) -> list[str]:
    """Per model set and parameter, each magnitude bin's ±1σ coverage over the stamp cells: lowest–highest, and in
    brackets the cells outside 0.63–0.73 by more than :data:`BEYOND_SIGMA` of its standard error. The target is
    on 18–23 mag pooled; this shows whether the coverage runs with the signal."""
    lines = ["", "### Single Sérsic ±1σ coverage per magnitude bin over the stamp cells", "",
             f"Lowest–highest over the cells (in brackets: cells outside 0.63–0.73 by > {BEYOND_SIGMA:g}σ).", "",
             "| model | param | " + " | ".join(b.replace("-", "–") for b in _BINS) + " | 18–23 |",
             "|---|---|" + "---|" * (len(_BINS) + 1)]
    for label in labels:
        stamps = [e["sersic"] for k, e in result[label].items() if k.startswith("sersic_") and "sersic" in e]
        if not stamps:
            continue
        for p in BIAS_LIMITS:
            cells = []
            for b in (*_BINS, "all"):
                c = [s[p][b] for s in stamps]
                cov = [x["coverage"] for x in c]
                cells.append(f"{min(cov):.2f}–{max(cov):.2f} ({_beyond([_coverage_excess(x) for x in c])})")
            lines.append(f"| {label} | {p} | " + " | ".join(cells) + " |")
    return lines


def markdown(result: dict, labels: list[str], reference: str | None = None) -> str:
    """The report; each model set's σ68 at the Wide condition is compared with ``reference``'s (default: the
    first other label's)."""
    lines = []
    for label in labels:
        others = [other for other in labels if other != label]
        compared = (reference if reference != label else None) if reference else (others[0] if others else None)
        lines += [f"### Targets: {label}", "", "| target | measured | verdict |", "|---|---|---|"]
        lines += [f"| {t} | {m} | {v} |" for t, m, v in targets(result, label, compared)]
        lines.append("")
    params = ("mag", "re", "n", "q")
    lines += ["### Single Sérsic, 18–23 mag: bias (re, n relative) and ±1σ coverage per condition", "",
              "| set | model | " + " | ".join(f"{p} bias" for p in params) + " | "
              + " | ".join(f"{p} cov" for p in params) + " | worst-bin mag bias (abs) |",
              "|---|---|" + "---|" * (2 * len(params) + 1)]
    for name, *_ in test_sets():
        for label in labels:
            e = result[label].get(name)
            if not e or "sersic" not in e:
                continue
            s = e["sersic"]
            worst = max(abs(s["mag"][f"{lo:g}-{hi:g}"]["bias"]) for lo, hi in zip(MAG_BINS[:-1], MAG_BINS[1:],
                                                                                   strict=True))
            lines.append(f"| {name} | {label} | " + " | ".join(f"{s[p]['all']['bias']:+.3f}" for p in params)
                         + " | " + " | ".join(f"{s[p]['all']['coverage']:.2f}" for p in params)
                         + f" | {worst:.3f} |")
    lines += _bin_table(result, labels, "Single Sérsic bias per magnitude bin, ± its standard error (re, n relative)",
                        ["The standard error is √(π/2) σ68 / √N (galsurvey.evaluate.metrics.error_stats). Marked *: "
                         f"beyond the target (±0.02; ±0.01 in q) by more than {BEYOND_SIGMA:g} standard errors."],
                        _bias_cell, lambda name, s: "bias_err" in s["mag"]["all"])
    lines += _bin_table(result, labels, "Single Sérsic ±1σ coverage per magnitude bin (target 0.63–0.73 over 18–23)",
                        ["With N objects a coverage near 0.68 is known to about ±0.47 / √N."],
                        lambda c, p: f"{_fmt(c['coverage'], 2)} ({c['n']})")
    lines += _coverage_spread(result, labels)
    lines += _bin_table(result, labels, "σ68 per magnitude bin (single Sérsic), stamps vs cutouts", [],
                        lambda c, p: f"{c['dispersion']:.3f}",
                        lambda name, s: "psfdefault" in name or "cutouts_noise1_" in name)
    lines += ["", "### Bulge + disk: B/T σ68 at 18–21 mag, total-magnitude bias, ±1σ coverage (18–23)", "",
              "| set | model | B/T σ68 18–19 | 19–20 | 20–21 | B/T cov | mag bias (18–23) | mag cov | disk re cov "
              "| bulge re cov |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, *_ in test_sets():
        for label in labels:
            e = result[label].get(name)
            if not e or "bulge_disk" not in e:
                continue
            b = e["bulge_disk"]
            lines.append(f"| {name} | {label} | " + " | ".join(f"{b['bt'][k]['dispersion']:.3f}"
                                                             for k in ("18-19", "19-20", "20-21"))
                         + f" | {b['bt']['all']['coverage']:.2f} | {b['bd_mag']['all']['bias']:+.3f} | "
                         + " | ".join(f"{b[p]['all']['coverage']:.2f}" if p in b else "—"
                                      for p in ("bd_mag", "disk_re", "bulge_re")) + " |")
    lines += ["", "### Classifier on pipeline cutouts, 18–23 mag (share of each true class called ...)", "",
              "Recalls as share ± the half-width of its 68% Wilson interval (objects of the class).", "",
              "| set | model | star/galaxy acc | star→star | sersic→sersic | sersic→bulge_disk | "
              "B/T 0.2–0.8 →bulge_disk |", "|---|---|---|---|---|---|---|"]
    for name, *_ in test_sets():
        for label in labels:
            e = result[label].get(name)
            if not e or "classes" not in e:
                continue
            c = e["classes"]
            lines.append(f"| {name} | {label} | {c['star_galaxy_accuracy']:.3f} | {_recall(c, 'star')} | "
                         f"{_recall(c, 'sersic')} | {c['sersic'].get('bulge_disk', 0):.3f} | "
                         f"{_recall(c, 'bulge_disk')} |")
    lines += ["", "### Recall per magnitude bin: single Sérsic → sersic, B/T 0.2–0.8 → bulge_disk (objects)", "",
              "With n objects a recall near 0.9 is known to about ±0.3 / √n.", "",
              "| set | model | class | " + " | ".join(b.replace("-", "–") for b in _BINS) + " |",
              "|---|---|---|" + "---|" * len(_BINS)]
    for name, *_ in test_sets():
        for label in labels:
            c = (result[label].get(name) or {}).get("classes")
            if not c or "bins" not in c["sersic"]:
                continue
            for cls in ("sersic", "bulge_disk"):
                lines.append(f"| {name} | {label} | {cls} | " + " | ".join(
                    f"{_fmt(c[cls]['bins'][b]['recall'], 2)} ({c[cls]['bins'][b]['n']})" for b in _BINS) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("simulate")
    p.add_argument("data", type=Path)
    p.add_argument("--n", type=int, default=500)
    p.add_argument("--kinds", nargs="+", choices=KINDS, default=KINDS,
                   help="only these sets (e.g. cutouts: larger class samples in a directory of their own)")
    p = sub.add_parser("measure")
    p.add_argument("data", type=Path)
    p.add_argument("label")
    p.add_argument("model_dir", nargs="?")
    p.add_argument("bd_model_dir", nargs="?")
    p.add_argument("--refine", action="store_true", help="also the refined fit's ref_* columns")
    p.add_argument("--refine-bd", choices=["all", "classified", "none"], default="all",
                   help="with --refine: which galaxies also get the bulge + disk refined fit (default all)")
    p.add_argument("--no-refine-prior", action="store_true",
                   help="with --refine: the CNN as the refined fit's start only, not its prior")
    p = sub.add_parser("report")
    p.add_argument("data", type=Path)
    p.add_argument("labels", nargs="+")
    p.add_argument("-o", "--out", type=Path, required=True)
    p.add_argument("--reference", help="the label whose σ68 at the Wide condition the others are compared with "
                   "(default: for each label the first other one)")
    args = parser.parse_args(argv)
    if args.command == "simulate":
        simulate(args.data, args.n, args.kinds)
    elif args.command == "measure":
        options = ("--refine-bd", args.refine_bd, *(["--no-refine-prior"] if args.no_refine_prior else []))
        measure(args.data, args.label, args.model_dir, args.bd_model_dir, args.refine, options)
    else:
        report(args.data, args.labels, args.out, args.reference)


if __name__ == "__main__":
    sys.exit(main())
