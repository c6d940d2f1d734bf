"""Proof that a change left the pipeline's catalog unchanged, on a fixed simulated mosaic.

``run WORKDIR`` simulates a 1024x1024 mosaic (seed 11, 256-px tiles, a weight map, the sky
of the pipeline tests), runs ``galsurvey run`` on it with ``--baseline sample`` on a local
cluster of two workers, and prints one SHA-256 per catalog column (rows in object_id order;
the fits' wall times left out). ``compare A B`` compares two such runs' catalogs (or those of any
two run directories) value by value and names every column that differs, with the largest
difference of a numeric one, leaving out only the objects whose classical fit was stopped by
the wall-time limit (``run.fit_time_limit_s``) in either run: whether a fit finishes in 55 s or
is stopped at 60 s depends on the machine's load, not the code::

    python benchmarks/catalog_fingerprint.py run /tmp/before      # on the old checkout
    python benchmarks/catalog_fingerprint.py run /tmp/after       # on the new one
    python benchmarks/catalog_fingerprint.py compare /tmp/before /tmp/after

Uses only the command line, so it runs unchanged on either side of a refactoring.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

PIPELINE_YAML = """\
mosaic:
  block_size_px: 256
  galaxy_density_per_arcmin2: 80.0
  faint_density_per_arcmin2: 30.0
  star_density_per_arcmin2: 12.0
detection:
  background_box_px: 64
run:
  tile_size_px: 256
  halo_px: 128
  max_sources_per_tile: 512
  baseline_fraction: 0.05
"""
NOT_DETERMINISTIC = ("fit_time_s", "fit_bd_time_s")



def _galsurvey(*args: str) -> None:
    subprocess.run(["galsurvey", *args], check=True, stdout=subprocess.DEVNULL)


def _config_option() -> str:
    """The option that names the pipeline YAML of ``galsurvey run`` (``--pipeline`` before it became ``--config``)."""
    help_text = subprocess.run(["galsurvey", "run", "--help"], check=True, capture_output=True, text=True).stdout
    return "--config" if "--config" in help_text else "--pipeline"


def fingerprint(catalog: pd.DataFrame) -> dict:
    catalog = catalog.sort_values("object_id").reset_index(drop=True)
    columns = {}
    for name in catalog.columns:
        if name in NOT_DETERMINISTIC:
            continue
        values = catalog[name].to_numpy()
        text = "\n".join(repr(v) for v in values.tolist()) if values.dtype == object else None
        data = text.encode() if text is not None else np.ascontiguousarray(values).tobytes()
        columns[name] = hashlib.sha256(data).hexdigest()[:16]
    return {"rows": len(catalog), "columns": columns}


def compare(a: Path, b: Path) -> None:
    """Print the columns whose values differ between two runs, outside the objects with a timed-out fit."""
    x, y = (pd.read_parquet(_catalog_of(d)).sort_values("object_id").reset_index(drop=True) for d in (a, b))
    if list(x.object_id) != list(y.object_id):
        print(f"different objects: {len(x)} and {len(y)} rows")
        sys.exit(1)
    timed_out = np.zeros(len(x), bool)
    for table in (x, y):
        timed_out |= ((table.fit_status == "timed_out") | (table.fit_bd_status == "timed_out")).to_numpy()
    keep = ~timed_out
    differ = [c for c in x.columns if c not in NOT_DETERMINISTIC and not x.loc[keep, c].equals(y.loc[keep, c])]
    print(f"{len(x)} objects; {int(timed_out.sum())} left out (a fit timed out in either run: "
          f"{x.object_id[timed_out].tolist()}); columns that differ elsewhere: {differ or 'none'}")
    for c in differ:
        u, v = x.loc[keep, c], y.loc[keep, c]
        if pd.api.types.is_numeric_dtype(u) and pd.api.types.is_numeric_dtype(v):
            with np.errstate(invalid="ignore"):  # inf - inf
                delta = np.abs(u.to_numpy(float) - v.to_numpy(float))
            relative = delta / np.maximum(np.abs(u.to_numpy(float)), 1e-300)
            nan_differ = int((np.isnan(u.to_numpy(float)) != np.isnan(v.to_numpy(float))).sum())
            print(f"  {c}: {int(np.nansum(delta > 0))} values differ, max |diff| {np.nanmax(delta, initial=0):.3g} "
                  f"(relative {np.nanmax(relative, initial=0):.3g}), NaN in one only: {nan_differ}")
        else:
            print(f"  {c}: {int((~((u == v) | (u.isna() & v.isna()))).sum())} values differ")
    sys.exit(1 if differ else 0)


def _catalog_of(directory: Path) -> Path:
    """The catalog of a fingerprint work directory (its ``run/``) or of a run directory itself."""
    own = directory / "catalog.parquet"
    return own if own.exists() else directory / "run" / "catalog.parquet"


def main(workdir: Path) -> None:
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "pipeline.yaml").write_text(PIPELINE_YAML)
    mosaic = workdir / "sky.fits"
    _galsurvey("simulate", "mosaic", str(mosaic), "--size", "1024", "1024", "--seed", "11", "--noise-map",
               "weight", "--config", str(workdir / "pipeline.yaml"), "--workers", "2", "--overwrite", "--quiet")
    out = workdir / "run"
    _galsurvey("run", str(mosaic), "-o", str(out), "--weight", str(workdir / "sky_wht.fits"), _config_option(),
               str(workdir / "pipeline.yaml"), "--workers", "2", "--baseline", "sample", "--overwrite", "--quiet")
    print(json.dumps(fingerprint(pd.read_parquet(out / "catalog.parquet")), indent=1, sort_keys=True))


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "run":
        main(Path(sys.argv[2]))
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        sys.exit("usage: catalog_fingerprint.py run WORKDIR | compare WORKDIR_A WORKDIR_B")
