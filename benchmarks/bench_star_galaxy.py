"""Which galaxies the classifier calls stars on the pipeline's cutouts, by their size (issue 12's star/galaxy target).

    python benchmarks/bench_star_galaxy.py /work/sweep/cutouts_noise*_psf* --label survey-choice

Each argument is a cutout set of the conditions sweep (``benchmarks/conditions_sweep.py``) beside its
``NAME.LABEL.parquet`` measure table. Of the 18–23 mag objects: the stars and galaxies, the galaxies
called ``star`` and the stars called something else, the star/galaxy accuracy, the largest true ``re``
of a galaxy called ``star``, and the accuracy again without the galaxies of ``re`` ≤ ``--unresolved``
arcsec (one pixel at 0.06″: a third of the PSF's FWHM). Not a test.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from galsurvey.evaluate.metrics import MAG_BINS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", nargs="+", type=Path)
    parser.add_argument("--label", default="survey-choice")
    parser.add_argument("--unresolved", type=float, default=0.06, help="re (arcsec) of an unresolved galaxy")
    args = parser.parse_args()
    print("| set | stars / galaxies | galaxies → star | stars → galaxy | star/galaxy accuracy | largest re of a "
          f"galaxy → star (″) | accuracy without galaxies of re ≤ {args.unresolved:g}″ (their number) |")
    print("|---|---|---|---|---|---|---|")
    for stamps in sorted(p for p in args.sets if p.is_dir()):
        pred = pd.read_parquet(stamps.with_name(f"{stamps.name}.{args.label}.parquet"))
        truth = pd.read_parquet(stamps / "truth.parquet").set_index("stamp_index").loc[pred.stamp_index]
        mag, re = truth.mag.to_numpy(float), truth.re.to_numpy(float)
        chosen = (mag >= MAG_BINS[0]) & (mag < MAG_BINS[-1])
        galaxy = truth.model.to_numpy() != "star"
        star_called = pred["class"].to_numpy() == "star"
        right = star_called != galaxy
        to_star, to_galaxy = chosen & galaxy & star_called, chosen & ~galaxy & ~star_called
        unresolved = chosen & galaxy & (re <= args.unresolved)
        largest = f"{re[to_star].max():.3f}" if to_star.any() else "–"
        print(f"| {stamps.name} | {np.sum(chosen & ~galaxy)} / {np.sum(chosen & galaxy)} | {to_star.sum()} | "
              f"{to_galaxy.sum()} | {right[chosen].mean():.3f} | {largest} | "
              f"{right[chosen & ~unresolved].mean():.3f} ({unresolved.sum()}) |")


if __name__ == "__main__":
    main()
