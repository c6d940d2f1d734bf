"""The class column of a ``galsurvey run`` against its simulated mosaic's truth.

    python benchmarks/classes_on_mosaic.py OUTDIR TRUTH.parquet NX NY

Prints, for the truth stars (inside 64 px of the edges) and for the isolated measurement-range
single-Sérsic galaxies (``galsurvey.evaluate.isolated_galaxies``) that were detected, how many
got each class, with the median true magnitude, radius and n and the probabilities per class.
Not a test: CI never runs it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd


def main():
    from galsurvey.evaluate import isolated_galaxies, match_catalog

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("outdir", type=Path)
    parser.add_argument("truth", type=Path)
    parser.add_argument("nx", type=int)
    parser.add_argument("ny", type=int)
    args = parser.parse_args()
    catalog = pd.read_parquet(args.outdir / "catalog.parquet")
    truth = pd.read_parquet(args.truth)
    inside = truth.x.between(64, args.nx - 64) & truth.y.between(64, args.ny - 64)
    samples = {"stars": truth[(truth.type == "star") & inside],
               "isolated single-Sérsic galaxies": truth[isolated_galaxies(truth, args.nx, args.ny,
                                                                          pixel_scale_arcsec=0.06)]}
    pd.set_option("display.width", 200)
    pd.set_option("display.max_columns", None)
    for name, sample in samples.items():
        found = match_catalog(catalog, sample)
        found = found[found.matched]
        print(f"{name}: {len(found)} detected of {len(sample)}")
        columns = ["mag", "re", "n", "p_star_det", "p_sersic_det", "p_bulge_disk_det"]
        print(found.groupby("class_det")[[c for c in columns if c in found]].agg(["count", "median"]), "\n")


if __name__ == "__main__":
    main()
