"""Galaxies outside the magnitudes and sizes the survey model was trained on: how many of them the domain flag
catches, and how many inside it flags (issue 12; docs/results.md, "Galaxies outside the trained magnitudes and
sizes").

    python benchmarks/galaxy_domain.py make DATA [--n 300]          # four sets outside, CANDELS-Wide condition
    python benchmarks/galaxy_domain.py measure DATA NAME [--model MODEL_DIR]  # galsurvey measure (refined)
    python benchmarks/galaxy_domain.py mix DATA INSIDE [--n 1000] [--each 100]  # a survey-like mixture
    python benchmarks/galaxy_domain.py report PRED:TRUTH [PRED:TRUTH ...] [--model MODEL_DIR]

``make`` simulates single-Sérsic stamps at the CANDELS-Wide condition outside the shipped survey model's
training galaxies (17 mag to each field's depth, re 0.03-1.9″): ``bright`` (14.5-18 mag), ``faint`` (24.5-28
mag, past the Wide training galaxies' faint end at 27.2), ``large`` (re 2.2-5″, 18-20.5 mag) and ``small``
(re 0.006-0.03″, 18-22 mag). ``measure`` runs ``galsurvey measure --force-domain`` (refined fits on) into
``DATA/SET.NAME.parquet``, with ``--model`` another model directory (e.g. a copy of the shipped one with its
card as it was before it recorded the galaxy ranges). ``mix`` writes ``DATA/mixed.fits``, a FITS cube of the first
``--n`` stamps of an in-domain stamp store (the 2,000 Wide stamps of ``cutout_gap.py``) followed by the first
``--each`` of every set above, with ``DATA/mixed_truth.parquet``: outside galaxies among many inside, as in a
survey, where they are too few to make the PSF's judgement fail (measure it with ``galsurvey measure
DATA/mixed.fits -o OUT --psf INSIDE/psf.fits --background-rms 0.00464 --pixel-scale 0.06 --zero-point 25.9463
[--model DIR]``). ``report`` reads measure tables and their truths and
gives, of the galaxies (by their truth) outside the model card's galaxy ranges and of those inside, the share
flagged ``cnn_flags`` 8 (for any reason; and flagged or classified a star, which gets no galaxy parameters),
and how the PSFs were judged; in-domain sets (e.g. the 2,000-cutout and 2,000-stamp Wide sets of
``cutout_gap.py``) give the false flags. Not a test.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

GALSURVEY = (sys.executable, "-m", "galsurvey.cli")
SETS = {  # name: (sersic priors, seed)
    "bright": ({"mag_range": [14.5, 18.0]}, 77),
    "faint": ({"mag_range": [24.5, 28.0]}, 78),
    "large": ({"mag_range": [18.0, 20.5], "re_range_arcsec": [2.2, 5.0]}, 79),
    "small": ({"mag_range": [18.0, 22.0], "re_range_arcsec": [0.006, 0.03]}, 80),
}


def make(data: Path, n: int) -> None:
    import yaml

    data.mkdir(parents=True, exist_ok=True)
    for name, (sersic, seed) in SETS.items():
        config = data / f"{name}.yaml"
        config.write_text(yaml.safe_dump({"sersic": sersic}))
        subprocess.run([*GALSURVEY, "simulate", "stamps", str(data / name), "--n", str(n), "--seed", str(seed),
                        "--config", str(config), "--workers", "1", "--quiet", "--overwrite"], check=True)


def measure(data: Path, label: str, model: str | None) -> None:
    for name in SETS:
        subprocess.run([*GALSURVEY, "measure", str(data / name), "-o", str(data / f"{name}.{label}.parquet"),
                        "--force-domain", "--overwrite", "--quiet", *(["--model", model] if model else [])],
                       check=True)


def mix(data: Path, inside: Path, n: int, each: int) -> None:
    from astropy.io import fits

    from galsurvey.io.stamps import open_stamps

    images, truths = [], []
    for name, count in ((inside, n), *((data / s, each) for s in SETS)):
        stamps = open_stamps(name)
        images.append(np.asarray(stamps.images[:count], np.float32))
        truths.append(stamps.truth().iloc[:count].assign(source=Path(name).name))
    truth = pd.concat(truths, ignore_index=True)
    truth["stamp_index"] = np.arange(len(truth))
    fits.PrimaryHDU(np.concatenate(images)).writeto(data / "mixed.fits", overwrite=True)
    truth.to_parquet(data / "mixed_truth.parquet")
    print(f"wrote {data / 'mixed.fits'}: {n} stamps of {inside.name}, {each} of each of {', '.join(SETS)}")


def truly_inside(truth: pd.DataFrame, domain, zero_point: float) -> np.ndarray:
    """Where each galaxy's true magnitude and radius lie inside the domain's galaxy ranges."""
    re = truth["re"] if "re" in truth else truth["total_re"]
    return domain.galaxies_inside(truth["mag"], re, truth["background_rms"], zero_point)


def report(pairs: list[str], model: str | None) -> None:
    from galsurvey.io.catalog import CnnFlag
    from galsurvey.io.tables import read_table_metadata
    from galsurvey.nets.cards import ModelCards

    cards = ModelCards.load(model)
    domain, zero_point = cards.domain, cards.sersic["zero_point_ab"]
    if domain.re_arcsec is None:
        raise SystemExit(f"{model}: its card records no galaxy ranges (cards before 2026-12-24): nothing to judge by")
    print(f"domain: brightest {domain.brightest_mag_ab:.2f} mag, flux/rms >= {domain.faintest_flux_to_rms:.1f} "
          f"(at the Wide rms 0.00464: {zero_point - 2.5 * np.log10(domain.faintest_flux_to_rms * 0.00464):.2f} "
          f"mag), re {domain.re_arcsec[0]:.4f}-{domain.re_arcsec[1]:.3f} arcsec\n")
    print("| set | galaxies | outside (truth) | flagged of those | flagged or called a star | inside (truth) | "
          "flagged of those | the PSF's judgement |")
    print("|---|---|---|---|---|---|---|---|")
    for pair in pairs:
        pred_path, truth_path = pair.split(":")
        pred, truth = pd.read_parquet(pred_path), pd.read_parquet(truth_path)
        truth = truth.set_index("stamp_index").loc[pred["stamp_index"]].reset_index()
        galaxy = (truth["model"] != "star").to_numpy()
        if "background_rms" not in truth:
            truth["background_rms"] = pred["background_rms"].to_numpy()
        inside = truly_inside(truth, domain, zero_point)
        flagged = (pred["cnn_flags"].to_numpy() & int(CnnFlag.DOMAIN)) != 0
        out, ins = galaxy & ~inside, galaxy & inside
        judged = read_table_metadata(pred_path).get("cnn_ref_disagreement") or {}
        verdict = (f"{len(judged)} PSF(s): {sum(v['flagged'] for v in judged.values())} flagged, on "
                   f"{sum(v['galaxies'] for v in judged.values())} galaxies, at most "
                   f"{max(v['fraction'] for v in judged.values()):.0%} disagreeing" if judged else "not judged")
        no_numbers = flagged | (pred["class"] == "star").to_numpy()  # a star gets no galaxy parameters
        share = [f"{f[m].mean():.3f}" if m.any() else "–" for f, m in ((flagged, out), (no_numbers, out),
                                                                          (flagged, ins))]
        print(f"| {Path(pred_path).name} | {galaxy.sum()} | {out.sum()} | {share[0]} | {share[1]} | {ins.sum()} | "
              f"{share[2]} | {verdict} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("make")
    p.add_argument("data", type=Path)
    p.add_argument("--n", type=int, default=300)
    p = sub.add_parser("measure")
    p.add_argument("data", type=Path)
    p.add_argument("label")
    p.add_argument("--model", help="a model directory (default: the shipped survey model)")
    p = sub.add_parser("mix")
    p.add_argument("data", type=Path)
    p.add_argument("inside", type=Path)
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--each", type=int, default=100)
    p = sub.add_parser("report")
    p.add_argument("pairs", nargs="+", help="PRED.parquet:TRUTH.parquet")
    p.add_argument("--model", help="the model directory whose card gives the domain (default: the shipped one)")
    args = parser.parse_args()
    if args.command == "make":
        make(args.data, args.n)
    elif args.command == "measure":
        measure(args.data, args.label, args.model)
    elif args.command == "mix":
        mix(args.data, args.inside, args.n, args.each)
    else:
        report(args.pairs, args.model)


if __name__ == "__main__":
    main()
