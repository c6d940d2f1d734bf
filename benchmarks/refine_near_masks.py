"""±1σ coverage of the refined fit on a cutout set, split by how close the nearest masked pixel is.

    python benchmarks/refine_near_masks.py SET TABLE

``SET`` is a cutout set (``galsurvey simulate cutouts``, with its ``masks``), ``TABLE`` the ``measure --refine``
table of it. Single Sérsics of 18-23 mag whose refinement converged, grouped by the share of masked pixels
within 3 re + 5 px of the cutout's centre (none, < 5%, 5-20%, more): the coverage of ``ref_mag_err``,
``ref_re_err``, ``ref_n_err`` and ``ref_q_err`` in each group.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from galsurvey.io.stamps import open_stamps

GROUPS = (-0.01, 0.0, 0.05, 0.2, 1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("set", type=Path)
    parser.add_argument("table", type=Path)
    args = parser.parse_args()
    stamps = open_stamps(args.set)
    truth = stamps.truth()
    data = pd.read_parquet(args.table).merge(truth.add_suffix("_t"), left_on="stamp_index", right_on="stamp_index_t")
    data = data[(data.model_t == "sersic") & data.mag_t.between(18, 23) & (data.ref_status == "converged")]
    size = stamps.images.shape[-1]
    yy, xx = np.mgrid[:size, :size] - size // 2
    radius = 3 * data.re_t.to_numpy() / stamps.pixel_scale_arcsec + 5
    share = [(stamps.masks[int(i)] != 0)[xx**2 + yy**2 < r**2].mean()
             for i, r in zip(data.stamp_index, radius, strict=True)]
    group = pd.Series(pd.cut(np.asarray(share), GROUPS, labels=["none", "<5%", "5-20%", ">20%"]), index=data.index)
    print(f"{args.set.name}: {len(data)} galaxies; masked share within 3 re + 5 px: "
          + ", ".join(f"{g} {n}" for g, n in group.value_counts(sort=False).items()))
    for name, relative in (("mag", False), ("re", True), ("n", True), ("q", False)):
        value, true, err = data[f"ref_{name}"], data[f"{name}_t"], data[f"ref_{name}_err"]
        resid = np.log(value / true) if relative else value - true
        covered = pd.Series(np.abs(resid) < (err / value if relative else err), index=data.index)
        by_group = covered.groupby(group, observed=False).mean()
        print(f"  {name}: all {covered.mean():.2f}; " + ", ".join(f"{g} {c:.2f}" for g, c in by_group.items()))


if __name__ == "__main__":
    main()
