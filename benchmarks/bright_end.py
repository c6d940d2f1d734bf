"""Where the CNN's bright-end magnitude bias on the independent Moffat stamps comes from: the renderer, the noise
or the PSF (issue 12; docs/results.md, "The bright end of the independent Moffat stamps").

    python benchmarks/bright_end.py renders                     # independent renderer / GalSim, noise-free
    python benchmarks/bright_end.py make DATA [--n 2000]        # galsurvey's own stamps: default, the Moffat
    python benchmarks/bright_end.py measure DATA NAME [MODEL_DIR] # galsurvey measure --no-refine of every set
    python benchmarks/bright_end.py report DATA NAME [NAME ...] [--independent INDEP]

``renders`` draws the same galaxies (19 mag, from compact to large, n 1 to 6) with
``benchmarks/independent_stamps.py``'s renderer and with galsurvey's (GalSim), both with the independent sets'
Moffat PSF (β = 2.5, FWHM 0.145″ before the pixel) and no noise, and prints their flux within the stamp and
within 3 and 10 px. ``make`` simulates galsurvey stamps at the CANDELS-Wide condition (``default``) and with that
Moffat PSF and galsurvey's own noise at the same depth (``moffat``, 1.2 × the Wide rms: the narrower PSF makes
the point-source depth deeper). ``report`` gives, at 18-19.5 mag and per size bin, the CNN's median magnitude
error, its median σ and the share of truths within ±1σ, for galsurvey's sets and (``--independent``, the DATA of
``independent_stamps.py``) for its Moffat sets at 1 and 2 × Wide. Not a test.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import independent_stamps as independent
import numpy as np
import pandas as pd

GALSURVEY = (sys.executable, "-m", "galsurvey.cli")
MOFFAT = {"instrument": {"psf_model": "moffat", "moffat_fwhm_arcsec": 0.145, "moffat_beta": 2.5}}
SETS = {"default": ({}, 32), "moffat": (MOFFAT, 33)}  # name: (config, seed)
RE_BINS = (0.03, 0.1, 0.3, 0.8, 1.9)  # arcsec, semi-major
BRIGHT = (18.0, 19.5)


def renders() -> None:
    from galsurvey.config import config_from_dict
    from galsurvey.conventions import mag_to_flux
    from galsurvey.sim.stamps import render_stamp

    config = config_from_dict(MOFFAT)
    blur = independent._Blur("moffat")
    width, margin = independent.SIZE + 2 * independent.MARGIN, independent.MARGIN
    inner = slice(margin, margin + independent.SIZE)
    r = np.hypot(*np.mgrid[-64:64, -64:64])
    print("re''  n    flux in stamp: independent  galsurvey   independent / galsurvey: r < 3 px  r < 10 px")
    for re, n in ((0.03, 1.0), (0.03, 4.0), (0.06, 2.0), (0.3, 2.0), (1.0, 1.0), (1.5, 4.0), (1.8, 6.0)):
        flux = float(mag_to_flux(19.0, independent.ZERO_POINT))
        a = independent.galaxy_model({"flux": flux, "re": re, "n": n, "q": 0.5, "pa": 30.0}, blur, width,
                                     64 + margin, 64 + margin)[inner, inner]
        b = render_stamp("sersic", {"mag": 19.0, "re": re, "n": n, "q": 0.5, "pa": 30.0, "dx": 0.0, "dy": 0.0},
                         config, None)
        print(f"{re:4.2f} {n:4.1f}  {a.sum() / flux:27.4f} {b.sum() / flux:10.4f}  "
              f"{a[r < 3].sum() / b[r < 3].sum():31.4f} {a[r < 10].sum() / b[r < 10].sum():10.4f}")


def make(data: Path, n: int) -> None:
    import yaml

    data.mkdir(parents=True, exist_ok=True)
    for name, (config, seed) in SETS.items():
        path = data / f"{name}.yaml"
        path.write_text(yaml.safe_dump(config or {"noise": {}}))
        if not (data / name).exists():
            subprocess.run([*GALSURVEY, "simulate", "stamps", str(data / name), "--n", str(n), "--seed", str(seed),
                            "--config", str(path), "--quiet"], check=True)


def measure(data: Path, label: str, model_dir: str | None) -> None:
    for name in SETS:
        out = data / f"{name}.{label}.parquet"
        if not out.exists():
            subprocess.run([*GALSURVEY, "measure", str(data / name), "-o", str(out), "--no-refine", "--quiet",
                            *(["--model", model_dir] if model_dir else [])], check=True)


def bright_by_size(catalog: Path, truth: Path) -> pd.DataFrame:
    """Per size bin at 18-19.5 mag: N, the median magnitude error, median σ and ±1σ coverage of the CNN's mag."""
    d = pd.read_parquet(catalog).merge(pd.read_parquet(truth), on="stamp_index", suffixes=("", "_true"))
    d = d[(d["mag"] >= BRIGHT[0]) & (d["mag"] < BRIGHT[1])]
    error = d["cnn_mag"] - d["mag"]
    bins = pd.cut(d["re"], RE_BINS)
    return pd.DataFrame({"N": error.groupby(bins, observed=True).size(),
                         "bias": error.groupby(bins, observed=True).median(),
                         "sigma": d["cnn_mag_err"].groupby(bins, observed=True).median(),
                         "coverage": (error.abs() < d["cnn_mag_err"]).groupby(bins, observed=True).mean()})


def report(data: Path, labels: list[str], indep: Path | None) -> None:
    rows = [(f"galsurvey {name}", data / f"{name}.{label}.parquet", data / name / "truth.parquet", label)
            for label in labels for name in SETS]
    if indep is not None:
        rows += [(f"independent {s}", indep / f"{s}.{label}.parquet", indep / s / "truth.parquet", label)
                 for label in labels for s in ("noise1_moffat", "noise2_moffat")]
    print(f"CNN magnitude at {BRIGHT[0]:g}-{BRIGHT[1]:g} mag per semi-major re (arcsec): N, median error, "
          "median σ, ±1σ coverage")
    for title, catalog, truth, label in rows:
        if catalog.exists():
            table = bright_by_size(catalog, truth)
            cells = "  ".join(f"{str(b):12s} {int(r.N):3d} {r.bias:+.3f} {r.sigma:.3f} {r.coverage:.2f}"
                              for b, r in table.iterrows())
            print(f"{label:10s} {title:28s} {cells}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("renders")
    p = sub.add_parser("make")
    p.add_argument("data", type=Path)
    p.add_argument("--n", type=int, default=2000)
    p = sub.add_parser("measure")
    p.add_argument("data", type=Path)
    p.add_argument("label")
    p.add_argument("model_dir", nargs="?")
    p = sub.add_parser("report")
    p.add_argument("data", type=Path)
    p.add_argument("labels", nargs="+")
    p.add_argument("--independent", type=Path)
    args = parser.parse_args(argv)
    if args.command == "renders":
        renders()
    elif args.command == "make":
        make(args.data, args.n)
    elif args.command == "measure":
        measure(args.data, args.label, args.model_dir)
    else:
        report(args.data, args.labels, args.independent)


if __name__ == "__main__":
    main()
