"""Bulge + disk galaxies that galsurvey's simulator did not make: the two-component outputs and the classifier.

    python benchmarks/independent_bulge_disk.py make DATA [--n 500]    # Moffat PSF at 0.5-3 x Wide, Airy at 1 x
    python benchmarks/independent_bulge_disk.py measure DATA survey    # galsurvey measure, the defaults
    python benchmarks/independent_bulge_disk.py report DATA survey -o docs/results/independent

The stamps, PSFs and noise are ``independent_stamps.py``'s; each galaxy is two astropy ``Sersic2D`` profiles
sharing a centre, drawn from the training priors (galsurvey's ``BulgeDiskPriors``: total 18-23 mag, B/T uniform
in 0-1, an exponential disk of re 0.15-1.9'' and q 0.2-0.8, a bulge of n 2-6.2, re 0.1-1 x the disk's and at
least 0.03'', q 0.5-0.95, PA within 5 deg of the disk's). ``total_re`` from ``galsurvey.conventions`` (the
definition, docs/conventions.md). ``report``: the CNN's bulge + disk errors per magnitude bin
(``conditions_sweep``'s statistics), B/T σ68 at 18-21 mag (issue 12's target ≤ 0.1), and the share of the
galaxies with 0.2 ≤ B/T ≤ 0.8 called ``bulge_disk`` by the CNN and by ``ref_class`` (target ≥ 0.9). Not a test.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
from independent_stamps import SIZE, WIDE_RMS, ZERO_POINT, measure, write_set

SETS = (*((f, "moffat") for f in (0.5, 1.0, 2.0, 3.0)), (1.0, "airy"))


def _set_name(noise: float, psf: str) -> str:
    return f"bd_noise{noise:g}_{psf}"


def draw_truth(n: int, rng: np.random.Generator) -> pd.DataFrame:
    """Bulge + disks drawn from the training priors, in galsurvey's conventions."""
    from galsurvey.conventions import bulge_disk_total_re_many

    mag, bt = rng.uniform(18.0, 23.0, n), rng.uniform(0.0, 1.0, n)
    disk_re = np.exp(rng.uniform(np.log(0.15), np.log(1.9), n))
    disk_pa = rng.uniform(0.0, 180.0, n)
    flux = 10 ** (-0.4 * (mag - ZERO_POINT))
    truth = pd.DataFrame({
        "stamp_index": np.arange(n), "model": "bulge-disk", "mag": mag, "flux": flux, "bt": bt,
        "bulge_n": rng.uniform(2.0, 6.2, n),
        "bulge_re": np.maximum(disk_re * np.exp(rng.uniform(np.log(0.1), 0.0, n)), 0.03),
        "bulge_q": rng.uniform(0.5, 0.95, n), "bulge_pa": (disk_pa + rng.normal(0.0, 5.0, n)) % 180.0,
        "disk_re": disk_re, "disk_q": rng.uniform(0.2, 0.8, n), "disk_pa": disk_pa,
        "x": SIZE // 2 + rng.uniform(-0.5, 0.5, n), "y": SIZE // 2 + rng.uniform(-0.5, 0.5, n)})
    with np.errstate(divide="ignore"):
        truth["bulge_mag"] = ZERO_POINT - 2.5 * np.log10(flux * bt)
        truth["disk_mag"] = ZERO_POINT - 2.5 * np.log10(flux * (1 - bt))
    truth["total_re"] = bulge_disk_total_re_many({
        "bt": bt, "bulge_re": truth.bulge_re.to_numpy(), "bulge_n": truth.bulge_n.to_numpy(),
        "bulge_q": truth.bulge_q.to_numpy(), "bulge_pa": truth.bulge_pa.to_numpy(), "disk_re": disk_re,
        "disk_n": np.ones(n), "disk_q": truth.disk_q.to_numpy(), "disk_pa": disk_pa})
    return truth


def bulge_disk_components(row: dict) -> list[dict]:
    """The bulge and the disk of a truth row (a component with no light left out), as single Sérsics."""
    parts = (("bulge", row["bt"], row["bulge_n"]), ("disk", 1 - row["bt"], 1.0))
    return [{"flux": row["flux"] * fraction, "re": row[f"{part}_re"], "n": n, "q": row[f"{part}_q"],
             "pa": row[f"{part}_pa"]} for part, fraction, n in parts if fraction > 0]


def make(data: Path, n: int, seed: int, workers: int) -> None:
    for k, (noise, psf) in enumerate(SETS):
        out = data / _set_name(noise, psf)
        if (out / "stamps.fits").exists():
            continue
        truth = draw_truth(n, np.random.default_rng(seed + k))
        truth["background_rms"] = noise * WIDE_RMS
        write_set(out, truth, psf, noise, seed * 1000 + k * 100, workers, bulge_disk_components)
        print(f"{out}: {n} bulge + disk stamps, noise {noise:g} x Wide, {psf} PSF", flush=True)


def report(data: Path, label: str, out: Path) -> None:
    from conditions_sweep import _BD_NAMES, parameter_stats

    from galsurvey.evaluate.metrics import BULGE_DISK_EVALUATED, dispersion
    from galsurvey.io.catalog import CnnFlag

    result = {}
    for noise, psf in SETS:
        name = _set_name(noise, psf)
        path = data / f"{name}.{label}.parquet"
        if not path.exists():
            continue
        d = pd.read_parquet(path).merge(pd.read_parquet(data / name / "truth.parquet"), on="stamp_index",
                                        suffixes=("", "_true"))
        d = d[d.mag.between(18.0, 23.0, inclusive="left")]
        two = d.bt.between(0.2, 0.8)
        bright = d.mag < 21.0
        result[name] = {
            "n": int(len(d)), "flagged": float(np.mean((d["cnn_flags"] & int(CnnFlag.DOMAIN)) != 0)),
            "bulge_disk": parameter_stats(d, BULGE_DISK_EVALUATED, _BD_NAMES),
            "bt_sigma68_below_21": float(dispersion((d.cnn_bt - d.bt)[bright].dropna().to_numpy())),
            "two_component": int(two.sum()),
            "called_bulge_disk": float(np.mean(d["class"][two] == "bulge_disk")),
            "called_bulge_disk_by_ref_class": float(np.mean(d["ref_class"][two] == "bulge_disk"))
            if "ref_class" in d else np.nan,
            "classes": {str(k): int(v) for k, v in d["class"].value_counts().items()}}
    out.mkdir(parents=True, exist_ok=True)
    (out / "bulge_disk.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = ["# Bulge + disk stamps not made by galsurvey's simulator", "",
             "`benchmarks/independent_bulge_disk.py`; 18-23 mag; errors of the CNN's bulge + disk outputs (B/T as a",
             "difference, radii relative), B/T σ68 at 18-21 mag, and the classes of the 0.2 ≤ B/T ≤ 0.8 galaxies.", "",
             "| set | N | bias bd_mag / bt / disk_re / bulge_re | σ68 | coverage | B/T σ68, 18-21 mag | 0.2-0.8 B/T "
             "called bulge_disk: CNN / ref_class | flagged |", "|---|---|---|---|---|---|---|---|"]
    for name, e in result.items():
        s = e["bulge_disk"]
        cells = [" / ".join(f"{s[p]['all'][key]:{fmt}}" for p in ("bd_mag", "bt", "disk_re", "bulge_re"))
                 for key, fmt in (("bias", "+.3f"), ("dispersion", ".3f"), ("coverage", ".2f"))]
        lines.append(f"| {name} | {e['n']} | " + " | ".join(cells) + f" | {e['bt_sigma68_below_21']:.3f} | "
                     f"{e['called_bulge_disk']:.2f} / {e['called_bulge_disk_by_ref_class']:.2f} "
                     f"(of {e['two_component']}) | {e['flagged']:.2f} |")
    (out / "bulge_disk.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bulge_disk.json'} and {out / 'bulge_disk.md'}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("make", "measure", "report"))
    parser.add_argument("data", type=Path)
    parser.add_argument("label", nargs="?", default="survey")
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1500)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("-o", "--out", type=Path)
    args, rest = parser.parse_known_args(argv)
    if args.command == "make":
        make(args.data, args.n, args.seed, args.workers)
    elif args.command == "measure":
        measure(args.data, args.label, rest, names=[_set_name(f, p) for f, p in SETS])
    else:
        report(args.data, args.label, args.out)


if __name__ == "__main__":
    main()
