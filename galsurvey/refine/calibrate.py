"""Measure the refined fit's error scale factors on validation cutout sets (``error_scale.json``).

    galsurvey simulate cutouts data/cut_cal --n 5000 --seed 505
    python -m galsurvey.refine.calibrate data/cut_cal [-o galsurvey/refine/error_scale.json]

:mod:`galsurvey.refine.calibration` says what the factors are and applies them; this module measures
them: the default models and the refinement (uncalibrated) on the sets' stamps, against their truth.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ..infer import infer
from ..io.stamp_inputs import read_stamp_input
from ..io.stamps import open_stamps
from ..nets.predict import ModelSet
from .calibration import PARAMETERS, SHARE_GROUPS, TABLE_PATH, share_group
from .lm import RefineSettings

__all__ = ["calibrate"]


def _residuals(ref: dict, truth) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per parameter (residual, error) in the same units: magnitudes, log re and n, q, PA in degrees."""
    pa = (ref["ref_pa"] - truth["pa"].to_numpy() + 90.0) % 180.0 - 90.0
    return {"mag": (ref["ref_mag"] - truth["mag"].to_numpy(), ref["ref_mag_err"]),
            "re": (np.log(ref["ref_re"] / truth["re"].to_numpy()), ref["ref_re_err"] / ref["ref_re"]),
            "n": (np.log(ref["ref_n"] / truth["n"].to_numpy()), ref["ref_n_err"] / ref["ref_n"]),
            "q": (ref["ref_q"] - truth["q"].to_numpy(), ref["ref_q_err"]),
            "pa": (pa, ref["ref_pa_err"])}


def calibrate(sets, mag_range=(18.0, 23.0), min_count: int = 30) -> dict:
    """The factors, measured on cutout sets (their single Sérsics in ``mag_range`` whose refinement converged).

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
        ``scale`` (per parameter a list over :data:`SHARE_GROUPS`), ``count`` per group and ``coverage_before``.
    """
    models = ModelSet.load()
    residuals, groups = {p: [] for p in PARAMETERS}, []
    for path in sets:
        stamps = read_stamp_input(path)
        if stamps.masks is None:
            raise ValueError(f"{path} has no masks; simulate it again with galsurvey simulate cutouts")
        truth = open_stamps(path).truth()
        columns = infer(models, stamps, refine=RefineSettings(cutout_calibration=False)).columns
        keep = ((truth["model"] == "sersic") & truth["mag"].between(*mag_range)).to_numpy() \
            & (np.asarray(columns["ref_status"]) == "converged")
        ref = {k: np.asarray(v, dtype=float)[keep] for k, v in columns.items() if k.startswith("ref_")
               and k not in ("ref_status", "ref_iterations")}
        for p, (resid, err) in _residuals(ref, truth[keep]).items():
            residuals[p].append(np.abs(resid) / err)
        groups.append(share_group(ref["ref_mask_share"]))
    groups = np.concatenate(groups)
    count = [int(np.sum(groups == g)) for g in range(len(SHARE_GROUPS))]
    scale, before = {}, {}
    for p in PARAMETERS:
        pulls = np.concatenate(residuals[p])
        factors, cover = [], []
        for g in range(len(SHARE_GROUPS)):
            z = pulls[(groups == g) & np.isfinite(pulls)]
            cover.append(round(float(np.mean(z < 1)), 3) if len(z) else None)
            factors.append(max(1.0, float(np.percentile(z, 68.27))) if len(z) >= min_count
                           else (factors[-1] if factors else 1.0))
        scale[p], before[p] = [round(f, 3) for f in factors], cover
    return {"scale": scale, "count": count, "coverage_before": before}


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
