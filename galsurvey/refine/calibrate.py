"""Measure the refined fit's error scale factors on validation cutout sets (``error_scale.json``).

    galsurvey simulate cutouts data/cut_cal510 --n 5000 --seed 510
    galsurvey simulate cutouts data/cut_cal511 --n 5000 --seed 511
    python -m galsurvey.refine.calibrate data/cut_cal510 data/cut_cal511 [-o galsurvey/refine/error_scale.json]

The shipped factors were measured so with the survey model's seventh stage (2026-12-18). The sets' seeds
must be ones the shipped model never trained on (501 and 503-507 are its training sets, 502 its validation
set; the factors of the third stage came from seed 505, the start of the fourth stage's training set).

:mod:`galsurvey.refine.calibration` says what the factors are and applies them; this module measures
them: the default models and the refinement (uncalibrated) on the sets' stamps, against their truth.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ..evaluate.metrics import BULGE_DISK_EVALUATED, SERSIC_EVALUATED, parameter_errors, scaled_sigma
from ..infer import infer
from ..io.stamp_inputs import read_stamp_input
from ..io.stamps import open_stamps
from ..nets.predict import ModelSet
from .calibration import BULGE_DISK_PARAMETERS, PARAMETERS, SHARE_GROUPS, TABLE_PATH, share_group
from .lm import RefineSettings

__all__ = ["calibrate"]


def _pulls(columns: dict, truth, keep: np.ndarray, evaluated) -> dict[str, np.ndarray]:
    """Per evaluated parameter |error| / σ of the galaxies ``keep``, in the sense of the evaluation
    (:func:`~galsurvey.evaluate.metrics.parameter_errors` and :func:`~galsurvey.evaluate.metrics.scaled_sigma`:
    radii and indices relative to the truth; NaN outside the rows it evaluates, such as the PA of a galaxy
    rounder than q = 0.8 or a component with less than 20% of the light)."""
    pulls = {}
    for spec in evaluated:
        pred = np.asarray(columns[f"ref_{spec.name}"], dtype=float)[keep]
        sigma = np.asarray(columns[f"ref_{spec.name}_err"], dtype=float)[keep]
        true = truth[spec.truth].to_numpy(float)[keep]
        pull = np.abs(parameter_errors(pred, true, spec.kind)) / scaled_sigma(sigma, true, spec.kind)
        pulls[spec.name] = np.where(spec.rows(truth[keep].reset_index(drop=True)), pull, np.nan)
    return pulls


def _factors(pulls: dict, groups: np.ndarray, min_count: int) -> tuple[dict, dict]:
    """Per parameter the factor of each share group that makes 68% of the pulls < 1 (at least 1; a group with
    fewer than ``min_count`` pulls takes the group before it), and the coverage before."""
    scale, before = {}, {}
    for p, z_all in pulls.items():
        factors, cover = [], []
        for g in range(len(SHARE_GROUPS)):
            z = z_all[(groups == g) & np.isfinite(z_all)]
            cover.append(round(float(np.mean(z < 1)), 3) if len(z) else None)
            factors.append(max(1.0, float(np.percentile(z, 68.27))) if len(z) >= min_count
                           else (factors[-1] if factors else 1.0))
        scale[p], before[p] = [round(f, 3) for f in factors], cover
    return scale, before


def calibrate(sets, mag_range=(18.0, 23.0), min_count: int = 30) -> dict:
    """The factors, measured on cutout sets: of the single-Sérsic fit on their single Sérsics, of the bulge + disk
    fit on their bulge + disks, in ``mag_range``, where the refinement converged.

    Parameters
    ----------
    sets : list of path-like
        Cutout sets (``galsurvey simulate cutouts``, with masks), not the test sets.
    mag_range : (float, float)
        True magnitudes used.
    min_count : int
        A group with fewer galaxies takes the factor of the group before it.

    Returns
    -------
    dict
        ``scale`` (per parameter a list over :data:`SHARE_GROUPS`), ``count`` per group and ``coverage_before``,
        and the same for the bulge + disk fit under ``bulge_disk``.
    """
    models = ModelSet.load()
    pulls, groups = {p: [] for p in PARAMETERS}, []
    bd_pulls, bd_groups = {p: [] for p in BULGE_DISK_PARAMETERS}, []
    for path in sets:
        stamps = read_stamp_input(path)
        if stamps.masks is None:
            raise ValueError(f"{path} has no masks; simulate it again with galsurvey simulate cutouts")
        truth = open_stamps(path).truth()
        columns = infer(models, stamps, refine=RefineSettings(cutout_calibration=False, bulge_disk="all")).columns
        in_range = truth["mag"].between(*mag_range).to_numpy()
        keep = (truth["model"] == "sersic").to_numpy() & in_range & (np.asarray(columns["ref_status"]) == "converged")
        for p, pull in _pulls(columns, truth, keep, SERSIC_EVALUATED).items():
            pulls[p].append(pull)
        groups.append(share_group(np.asarray(columns["ref_mask_share"], dtype=float)[keep]))
        keep = (truth["model"] == "bulge-disk").to_numpy() & in_range \
            & (np.asarray(columns["ref_bd_status"]) == "converged")
        for p, pull in _pulls(columns, truth, keep, BULGE_DISK_EVALUATED).items():
            bd_pulls[p].append(pull)
        bd_groups.append(share_group(np.asarray(columns["ref_bd_mask_share"], dtype=float)[keep]))
    out = {}
    for key, family_pulls, group in (("sersic", pulls, groups), ("bulge_disk", bd_pulls, bd_groups)):
        group = np.concatenate(group)
        scale, before = _factors({p: np.concatenate(v) for p, v in family_pulls.items()}, group, min_count)
        out[key] = {"scale": scale, "count": [int(np.sum(group == g)) for g in range(len(SHARE_GROUPS))],
                    "coverage_before": before}
    return {**out.pop("sersic"), **out}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Measure the refined fit's error scale factors on cutout sets.")
    parser.add_argument("sets", nargs="+", type=Path)
    parser.add_argument("-o", "--output", type=Path, default=TABLE_PATH)
    args = parser.parse_args(argv)
    from .. import __version__

    table = {"galsurvey_version": __version__, "date": time.strftime("%Y-%m-%d"),
             "command": "python -m galsurvey.refine.calibrate " + " ".join(map(str, args.sets)),
             "sets": [str(s) for s in args.sets], "share_groups": list(SHARE_GROUPS), **calibrate(args.sets)}
    args.output.write_text(json.dumps(table, indent=2) + "\n")
    print(json.dumps(table["scale"]))


if __name__ == "__main__":
    main()
