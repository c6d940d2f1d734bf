"""Measure the refined fit's error scale factors on validation sets (``error_scale.json``).

    python -m galsurvey.refine.calibrate stamps data/ref_cal --seed 520 [--conditions 12 --n 1000 --n-bulge-disk 400]
    galsurvey simulate cutouts data/cut_cal510 --n 5000 --seed 510
    galsurvey simulate cutouts data/cut_cal511 --n 5000 --seed 511
    python -m galsurvey.refine.calibrate measure --stamps data/ref_cal --cutouts data/cut_cal510 data/cut_cal511 \\
        [-o galsurvey/refine/error_scale.json]
    python -m galsurvey.refine.calibrate measure --stamps-from galsurvey/refine/error_scale.json \\
        --cutouts data/cut_cal510 data/cut_cal511 [-o ...]     # the cutouts' factors only

``stamps`` simulates the validation stamps of the signal factors: single Sérsics and bulge + disks in each of
``--conditions`` noise levels and PSFs drawn from the default config's ``conditions`` section (the survey
model's training ranges; :func:`validation_conditions`). ``measure`` fits them (with the CNN's prior and
without it) and the cutout sets (with it), and writes the table: the signal factors and the noise slopes from
the stamps (:func:`noise_slope`), the cutouts' own noise slopes and their mask-share factors from the cutouts
with those applied first.

The sets' seeds must be ones the shipped model never trained on and the test sets do not use (501 and
503-507 are its training sets, 502 its validation set; the conditions sweep's test sets are 900 and up). The
stamps of seed ``S`` take the seeds ``100 S + 2 k`` (single Sérsic) and ``100 S + 2 k + 1`` (bulge + disk) for
condition ``k``.

:mod:`galsurvey.refine.calibration` says what the factors are and applies them; this module measures
them: the default models and the refinement (uncalibrated) on the sets' stamps, against their truth.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..evaluate.metrics import BULGE_DISK_EVALUATED, SERSIC_EVALUATED, parameter_errors, scaled_sigma
from ..infer import infer
from ..io.stamp_inputs import read_stamp_input
from ..io.stamps import open_stamps
from ..nets.predict import ModelSet
from .calibration import (
    FAMILIES,
    SHARE_GROUPS,
    SIGNAL_GROUPS,
    TABLE_PATH,
    group_factors,
    noise_log_ratio,
    share_group,
    signal_group,
)
from .lm import RefineSettings

__all__ = ["COVERAGE", "NOISE_BINS", "SLOPE_SIGNIFICANCE", "calibrate", "factors", "noise_slope",
           "simulate_validation_stamps", "validation_conditions"]

#: Upper edges of the bins of the noise ratio (rms / the reference rms) but the last, over which
#: :func:`noise_slope` evens the coverage.
NOISE_BINS = (0.6, 0.85, 1.2, 1.7, 2.4)
#: The noise slopes tried.
SLOPES = np.round(np.arange(-0.5, 0.501, 0.01), 2)
#: The share of the truths a ±1σ interval holds.
COVERAGE = 0.6827
#: The least drop in the χ² of the noise bins' coverage (each bin's binomial variance) that a slope must bring to
#: be kept: 4, two standard deviations for one fitted parameter. A smaller drop is what the counts' own scatter
#: gives a flat coverage (a bulge + disk validation set of ~1,000 cutouts made slopes of ±0.14 from it).
SLOPE_SIGNIFICANCE = 4.0

#: Each family's evaluated parameters (``ref_NAME`` columns), the truth's model it is evaluated on, and the
#: infix of its fit's own columns (``ref_bd_status``).
_FAMILY = {"sersic": (SERSIC_EVALUATED, "sersic", "ref_"),
           "bulge_disk": (BULGE_DISK_EVALUATED, "bulge-disk", "ref_bd_")}


def validation_conditions(seed: int, count: int, config=None) -> list:
    """``count`` noise levels and PSFs drawn from ``config``'s (default: the built-in one's) ``conditions``
    section as a cutout set of seed ``seed`` draws its fields' (:func:`galsurvey.sim.cutouts.draw_condition`).

    Parameters
    ----------
    seed : int
    count : int
    config : PipelineConfig, optional

    Returns
    -------
    list of FieldCondition
    """
    from ..config import PipelineConfig
    from ..sim.cutouts import draw_condition

    config = config or PipelineConfig()
    return [draw_condition(seed, k, config) for k in range(count)]


def simulate_validation_stamps(out: Path, seed: int, conditions: int = 12, n: int = 1000, n_bulge_disk: int = 400,
                               workers: int | None = None) -> list[Path]:
    """The validation stamps of the signal factors: in each of :func:`validation_conditions` a single-Sérsic set of
    ``n`` stamps and a bulge + disk set of ``n_bulge_disk`` (``OUT/sersic_KK``, ``OUT/bulge-disk_KK``, each
    with its ``condition.json``); sets already there are kept.

    Returns
    -------
    list of Path
        The sets.
    """
    from ..config import PipelineConfig
    from ..sim.cutouts import condition_config
    from ..sim.stamps import simulate_stamps

    base = PipelineConfig()
    out.mkdir(parents=True, exist_ok=True)
    sets = []
    for k, condition in enumerate(validation_conditions(seed, conditions, base)):
        for j, (model, count) in enumerate((("sersic", n), ("bulge-disk", n_bulge_disk))):
            if count == 0:
                continue
            path = out / f"{model}_{k:02d}"
            sets.append(path)
            if path.exists():
                continue
            print(f"{path}: {count} stamps, {condition}", flush=True)
            simulate_stamps(path, count, 100 * seed + 2 * k + j, model=model,
                            config=condition_config(base, condition), workers=workers)
            (path / "condition.json").write_text(json.dumps(asdict(condition)) + "\n")
    return sets


@dataclass
class _Pulls:
    """One family's |error| / σ per evaluated parameter (NaN where it does not evaluate), with each galaxy's
    ``flux_snr``, ``mask_share`` and background rms, gathered set by set."""

    pulls: dict[str, list] = field(default_factory=dict)
    snr: list = field(default_factory=list)
    share: list = field(default_factory=list)
    rms: list = field(default_factory=list)

    def add(self, family: str, columns: dict, rms: np.ndarray, truth, mag_range) -> None:
        evaluated, model, own = _FAMILY[family]
        keep = ((truth["model"] == model).to_numpy() & truth["mag"].between(*mag_range).to_numpy()
                & (np.asarray(columns[f"{own}status"]) == "converged"))
        if not keep.any():  # (a set of the other family's stamps, whose truth has other columns)
            return
        rows = truth[keep].reset_index(drop=True)
        for spec in evaluated:
            pred = np.asarray(columns[f"ref_{spec.name}"], dtype=float)[keep]
            sigma = np.asarray(columns[f"ref_{spec.name}_err"], dtype=float)[keep]
            true = rows[spec.truth].to_numpy(float)
            pull = np.abs(parameter_errors(pred, true, spec.kind)) / scaled_sigma(sigma, true, spec.kind)
            self.pulls.setdefault(spec.name, []).append(np.where(spec.rows(rows), pull, np.nan))
        self.snr.append(np.asarray(columns[f"{own}flux_snr"], dtype=float)[keep])
        self.share.append(np.asarray(columns[f"{own}mask_share"], dtype=float)[keep])
        self.rms.append(rms[keep])

    def arrays(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        if not self.snr:
            return {}, np.zeros(0), np.zeros(0), np.zeros(0)
        return ({p: np.concatenate(v) for p, v in self.pulls.items()}, np.concatenate(self.snr),
                np.concatenate(self.share), np.concatenate(self.rms))


def factors(pulls: dict[str, np.ndarray], groups: np.ndarray, n_groups: int, min_count: int,
            before: dict[str, np.ndarray] | None = None) -> dict:
    """Per parameter the factor of each group that makes :data:`COVERAGE` of its pulls (|error| / σ) < 1, and the
    coverage before (the share < 1 of ``before``'s pulls, default ``pulls``).

    Parameters
    ----------
    pulls : dict of (N,) float arrays
        Per parameter (NaN: not evaluated).
    groups : (N,) int array
        Each galaxy's group, 0 .. ``n_groups`` - 1 (-1: none).
    n_groups : int
    min_count : int
        A group with fewer pulls takes the factor of the nearest group with enough (the lower of two as near;
        1 if none has).
    before : dict of (N,) float arrays, optional
        The pulls whose coverage is reported as ``coverage_before`` (the uncalibrated ones, where ``pulls`` are
        already divided by another factor).

    Returns
    -------
    dict
        ``scale`` and ``coverage_before`` (per parameter a list over the groups) and ``count`` (galaxies per
        group).
    """
    before = pulls if before is None else before
    scale, coverage = {}, {}
    for p, z_all in pulls.items():
        measured = {}
        for g in range(n_groups):
            z = z_all[(groups == g) & np.isfinite(z_all)]
            if len(z) >= min_count:
                measured[g] = float(np.percentile(z, 100 * COVERAGE))
        near = [min(measured, key=lambda m: (abs(m - g), m)) if measured else None for g in range(n_groups)]
        scale[p] = [round(measured[m], 3) if m is not None else 1.0 for m in near]
        coverage[p] = _coverage(before[p], groups, n_groups)
    return {"scale": scale, "count": [int(np.sum(groups == g)) for g in range(n_groups)],
            "coverage_before": coverage}


def _coverage(pulls: np.ndarray, groups: np.ndarray, n_groups: int) -> list:
    """The share of each group's finite pulls below 1 (None for a group without any)."""
    cover = []
    for g in range(n_groups):
        z = pulls[(groups == g) & np.isfinite(pulls)]
        cover.append(round(float(np.mean(z < 1)), 3) if len(z) else None)
    return cover


def noise_slope(pulls: np.ndarray, groups: np.ndarray, n_groups: int, log_ratio: np.ndarray, min_count: int,
                slopes=SLOPES, significance: float = SLOPE_SIGNIFICANCE) -> tuple[float, dict]:
    """The noise slope ``b`` of one parameter: with the errors scaled by ``ratio ** b`` and then by the group
    factors of those scaled pulls (:func:`factors`), the one of ``slopes`` that brings the coverage of every bin of
    the noise ratio (:data:`NOISE_BINS`) nearest :data:`COVERAGE` (least squares weighted by the bins' counts); 0
    unless two bins hold ``min_count`` galaxies and the slope lowers the bins' χ² by ``significance``.

    Parameters
    ----------
    pulls : (N,) float array
        |error| / σ (NaN: not evaluated).
    groups : (N,) int array
        Each galaxy's group of the factors measured beside the slope: its signal group on stamps
        (:func:`~galsurvey.refine.calibration.signal_group`), its share group on cutouts.
    n_groups : int
    log_ratio : (N,) float array
        ln(background rms / the reference rms).
    min_count : int
        As :func:`factors`', and the fewest galaxies of a noise bin that counts towards the two.
    slopes : sequence of float
    significance : float
        The least drop in the bins' χ² (:data:`SLOPE_SIGNIFICANCE`).

    Returns
    -------
    slope : float
    summary : dict
        ``count``, ``coverage_before`` (with the group factors of the pulls unscaled by the noise) and
        ``coverage_after`` per noise bin.
    """
    bins = signal_group(np.exp(log_ratio), NOISE_BINS)  # grouped by upper edges as the signal is
    n_bins = len(NOISE_BINS) + 1

    def scaled(slope):
        z = pulls / np.exp(slope * log_ratio)
        beside = np.asarray(factors({"z": z}, groups, n_groups, min_count)["scale"]["z"])
        return z / group_factors(beside, groups)

    def cost(slope):
        z = scaled(slope)
        return sum(np.sum(m) * (np.mean(z[m] < 1) - COVERAGE) ** 2
                   for m in ((bins == b) & np.isfinite(z) for b in range(n_bins)) if m.any())

    count = [int(np.sum((bins == b) & np.isfinite(pulls))) for b in range(n_bins)]
    best = 0.0
    if sum(c >= min_count for c in count) >= 2:  # two bins of enough galaxies at least, or no slope
        best = float(min(slopes, key=lambda s: (cost(s), abs(s))))
        # The cost over a bin's binomial variance (times its count) is its χ².
        if (cost(0.0) - cost(best)) / (COVERAGE * (1 - COVERAGE)) < significance:
            best = 0.0
    return best, {"count": count,
                  "coverage_before": _coverage(scaled(0.0), bins, n_bins),
                  "coverage_after": _coverage(scaled(best), bins, n_bins)}


def _fits(models, path: Path, prior: bool, bulge_disk: str):
    """The uncalibrated refined fits of a set (the bulge + disk one on the galaxies ``bulge_disk`` names, none
    where the set holds no bulge + disks), its stamps' background rms and its truth."""
    truth = open_stamps(path).truth()
    settings = RefineSettings(prior=prior, signal_calibration=False, cutout_calibration=False,
                              bulge_disk=bulge_disk if (truth["model"] == "bulge-disk").any() else "none")
    stamps = read_stamp_input(path)
    rms = np.broadcast_to(np.asarray(stamps.background_rms, dtype=float), (len(truth),))
    return infer(models, stamps, refine=settings).columns, rms, truth


def calibrate(stamp_sets, cutout_sets, reference_rms: float, mag_range=(18.0, 23.0), min_count_signal: int = 100,
              min_count_share: int = 30, progress: bool = True, stamp_table: dict | None = None) -> dict:
    """The factors of both families: for the signal and the noise level on ``stamp_sets`` (with the CNN's prior
    and without it), for the mask share and the cutouts' further noise level on ``cutout_sets`` (with the prior;
    their pulls divided by the signal and noise factors first), on the galaxies of ``mag_range`` whose refinement
    converged. The bulge + disk fit's are measured on every bulge + disk of the stamps, and on the cutouts on those
    the CNN classifies ``bulge_disk`` (whose bulge + disk fits the pipeline makes by default).

    Parameters
    ----------
    stamp_sets : list of path-like
        Validation stamps without masks (:func:`simulate_validation_stamps`), not the test sets; none with
        ``stamp_table``.
    cutout_sets : list of path-like
        Validation cutouts (``galsurvey simulate cutouts``, with masks), not the test sets.
    reference_rms : float
        The background rms (e-/s per pixel) the noise ratios are taken over: the configuration's noise section's
        (CANDELS-Wide).
    mag_range : (float, float)
        True magnitudes used.
    min_count_signal, min_count_share : int
        A group with fewer galaxies takes the factor of the nearest group with enough (:func:`factors`).
    stamp_table : dict, optional
        A table made before (``error_scale.json``) whose stamps' factors (signal, noise, the noise ratios' range)
        are kept, so that only the cutouts' are measured again: what changes with the processing of the
        cutouts (their masks, ``RefineSettings.neighbour_margin_px``) does not reach the clean stamps.

    Returns
    -------
    dict
        ``noise_reference_rms``, ``noise_ratio_range`` (the stamps' lowest and highest ratio, to which a stamp's
        is clipped), ``noise_bins``, and per family (:data:`FAMILIES`) ``{"signal": {"prior": F, "no_prior": F},
        "noise": {"prior": N, "no_prior": N}, "share_noise": N, "share": F}``, each ``F`` a :func:`factors`
        result and each ``N`` per parameter its ``slope`` and :func:`noise_slope`'s summary.
    """
    models = ModelSet.load()
    pulls = defaultdict(_Pulls)  # by (family, prior, "stamps" or "cutouts")
    # The bulge + disk fit on every galaxy of the stamps, on the cutouts on those the CNN classifies bulge_disk
    # (the pipeline's default, and a fraction of the cost).
    measured = (("cutouts", cutout_sets, (True,), "classified"),)
    if stamp_table is None:
        measured = (("stamps", stamp_sets, (True, False), "all"), *measured)
    for kind, sets, priors, bulge_disk in measured:
        for path in sets:
            for prior in priors:
                t0 = time.perf_counter()
                columns, rms, truth = _fits(models, Path(path), prior, bulge_disk)
                for family in FAMILIES:
                    pulls[family, prior, kind].add(family, columns, rms, truth, mag_range)
                if progress:
                    print(f"calibrate: {path} fitted {'with' if prior else 'without'} the prior "
                          f"({len(truth)} stamps, {time.perf_counter() - t0:.0f} s)", flush=True)
    if stamp_table is None:
        ratios = np.concatenate([pulls[f, True, "stamps"].arrays()[3] for f in FAMILIES]) / reference_rms
        ratio_range = [round(float(np.nanmin(ratios)), 3), round(float(np.nanmax(ratios)), 3)]
    else:
        if stamp_table["noise_reference_rms"] != reference_rms:
            raise ValueError(f"the stamp table's noise reference ({stamp_table['noise_reference_rms']} e-/s) is not "
                             f"this configuration's ({reference_rms} e-/s)")
        ratio_range = stamp_table["noise_ratio_range"]
    out = {"noise_reference_rms": reference_rms, "noise_ratio_range": ratio_range, "noise_bins": list(NOISE_BINS)}
    for family in FAMILIES:
        if stamp_table is None:
            signal, noise = _stamp_factors(pulls, family, reference_rms, ratio_range, min_count_signal)
        else:
            signal, noise = stamp_table[family]["signal"], stamp_table[family]["noise"]
        z, snr, share, rms = pulls[family, True, "cutouts"].arrays()
        group, ln = signal_group(snr), noise_log_ratio(rms, reference_rms, ratio_range)
        z = {p: v / (group_factors(np.asarray(signal["prior"]["scale"][p]), group)
                     * np.exp(noise["prior"][p]["slope"] * ln)) for p, v in z.items()}
        # The cutouts' own noise slope, found as the stamps' is, with the share groups in place of the signal's.
        by_share = share_group(share)
        fitted = {p: noise_slope(v, by_share, len(SHARE_GROUPS), ln, min_count_share) for p, v in z.items()}
        out[family] = {"signal": signal, "noise": noise,
                       "share_noise": {p: {"slope": slope, **summary} for p, (slope, summary) in fitted.items()},
                       "share": factors({p: v / np.exp(fitted[p][0] * ln) for p, v in z.items()}, by_share,
                                        len(SHARE_GROUPS), min_count_share, before=z)}
    return out


def _stamp_factors(pulls, family: str, reference_rms: float, ratio_range, min_count: int) -> tuple[dict, dict]:
    """:func:`calibrate`'s ``signal`` and ``noise`` entries of a family, with the CNN's prior and without it: the
    noise slopes measured on the stamps' pulls, then the signal factors on the pulls divided by them."""
    n_signal = len(SIGNAL_GROUPS) + 1
    signal, noise = {}, {}
    for prior in (True, False):
        key = "prior" if prior else "no_prior"
        z, snr, _, rms = pulls[family, prior, "stamps"].arrays()
        group, ln = signal_group(snr), noise_log_ratio(rms, reference_rms, ratio_range)
        fitted = {p: noise_slope(v, group, n_signal, ln, min_count) for p, v in z.items()}
        noise[key] = {p: {"slope": slope, **summary} for p, (slope, summary) in fitted.items()}
        signal[key] = factors({p: v / np.exp(fitted[p][0] * ln) for p, v in z.items()}, group, n_signal, min_count,
                              before=z)
    return signal, noise


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="The refined fit's error calibration: its validation stamps and "
                                                 "its factors.")
    commands = parser.add_subparsers(dest="command", required=True)
    stamps = commands.add_parser("stamps", help="simulate the validation stamps of the signal factors")
    stamps.add_argument("out", type=Path)
    stamps.add_argument("--seed", type=int, required=True)
    stamps.add_argument("--conditions", type=int, default=12)
    stamps.add_argument("--n", type=int, default=1000, help="single-Sérsic stamps per condition")
    stamps.add_argument("--n-bulge-disk", type=int, default=400, help="bulge + disk stamps per condition")
    stamps.add_argument("--workers", type=int)
    measure = commands.add_parser("measure", help="measure the factors into the table")
    from_stamps = measure.add_mutually_exclusive_group(required=True)
    from_stamps.add_argument("--stamps", type=Path, nargs="+",
                             help="validation stamp sets, or directories of them (as `stamps` makes)")
    from_stamps.add_argument("--stamps-from", type=Path, metavar="TABLE",
                             help="keep the stamps' factors of this table (error_scale.json) and measure the "
                                  "cutouts' again")
    measure.add_argument("--cutouts", type=Path, nargs="+", required=True, help="validation cutout sets")
    measure.add_argument("-o", "--output", type=Path, default=TABLE_PATH)
    args = parser.parse_args(argv)
    if args.command == "stamps":
        simulate_validation_stamps(args.out, args.seed, args.conditions, args.n, args.n_bulge_disk, args.workers)
        return
    from .. import __version__

    kept = None
    if args.stamps_from:
        kept = json.loads(args.stamps_from.read_text())
        stamp_sets, stamps_command = kept["stamps"], kept["command"].split(" --cutouts ")[0]
    else:
        stamp_sets = [s for path in args.stamps for s in ([path] if (path / "truth.parquet").exists()
                                                          else sorted(t.parent for t in path.glob("*/truth.parquet")))]
        stamps_command = "python -m galsurvey.refine.calibrate measure --stamps " + " ".join(map(str, args.stamps))
    if not stamp_sets:
        parser.error(f"no stamp sets in {', '.join(map(str, args.stamps or [args.stamps_from]))}; make them with "
                     "python -m galsurvey.refine.calibrate stamps OUT --seed S")
    if missing := [str(c) for c in args.cutouts if not (c / "truth.parquet").exists()]:
        parser.error(f"not cutout sets: {', '.join(missing)}; make them with galsurvey simulate cutouts")
    table = {"galsurvey_version": __version__, "date": time.strftime("%Y-%m-%d"),
             "command": stamps_command + " --cutouts " + " ".join(map(str, args.cutouts)),
             **({"cutouts_command": f"python -m galsurvey.refine.calibrate measure --stamps-from {args.stamps_from} "
                                    "--cutouts " + " ".join(map(str, args.cutouts)),
                 "stamps_date": kept.get("stamps_date", kept["date"])} if kept else {}),
             "stamps": [str(s) for s in stamp_sets], "cutouts": [str(s) for s in args.cutouts],
             "signal_groups": list(SIGNAL_GROUPS), "share_groups": list(SHARE_GROUPS),
             "neighbour_margin_px": RefineSettings().neighbour_margin_px,  # the cutouts' fits were made with it
             **calibrate(stamp_sets, args.cutouts, _reference_rms(), stamp_table=kept)}
    args.output.write_text(json.dumps(table, indent=2) + "\n")
    for family in FAMILIES:
        print(family, json.dumps({"signal": table[family]["signal"]["prior"]["scale"],
                                  "noise": {p: v["slope"] for p, v in table[family]["noise"]["prior"].items()},
                                  "share_noise": {p: v["slope"] for p, v in table[family]["share_noise"].items()},
                                  "share": table[family]["share"]["scale"]}))


def _reference_rms() -> float:
    """The default configuration's background rms per pixel (CANDELS-Wide), e-/s: the noise ratios' reference."""
    from ..config import PipelineConfig
    from ..sim.noise import background_rms

    config = PipelineConfig()
    return float(background_rms(config.noise, config.instrument))


if __name__ == "__main__":
    main()
