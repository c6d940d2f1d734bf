"""Clusters: the job script a batch worker job would run, and the local workers' environment."""

import os
import subprocess
import sys

import pytest


def test_job_script_for_a_batch_cluster(tmp_path):
    pytest.importorskip("dask_jobqueue")
    pipeline = tmp_path / "cluster.yaml"
    pipeline.write_text("cluster:\n  cores: 4\n  processes: 2\n  memory: 8GB\n  walltime: '02:00:00'\n"
                        "  job_script_prologue: ['source /opt/venv/bin/activate']\n")
    result = subprocess.run([sys.executable, "-m", "galsurvey.cli", "run", "any.fits", "--config", str(pipeline),
                             "--cluster", "slurm", "--dry-run"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    script = result.stdout
    for line in ("#SBATCH --cpus-per-task=4", "#SBATCH --mem=8G", "#SBATCH -t 02:00:00",
                 "source /opt/venv/bin/activate", "--nworkers 2", "--nthreads 2"):
        assert line in script, script


_WORKER_ENV = """
import os
from galsurvey.cluster import connect
with connect(workers=1, echo=lambda *a: None) as client:
    names = ("MALLOC_TRIM_THRESHOLD_", "MALLOC_MMAP_THRESHOLD_", "MALLOC_ARENA_MAX", "OMP_NUM_THREADS")
    print(list(client.run(lambda: [os.environ.get(k) for k in names]).values()))
"""


def test_local_workers_get_allocation_thresholds_that_reuse_memory():
    """Dask's MALLOC_TRIM_THRESHOLD_ alone would turn every mid-sized array of the CNN and the refined fits into a
    fresh mmap of zeroed pages; the local cluster's workers get both thresholds and Dask's thread settings (a fresh
    process: the nanny writes them into its parent's environment)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    result = subprocess.run([sys.executable, "-c", _WORKER_ENV], capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == str([[str(64 << 20), str(32 << 20), "2", "1"]])


def test_catalog_hats_gets_fresh_workers_only_after_a_large_run_of_its_own_local_cluster():
    from galsurvey.io.hats import PIXEL_THRESHOLD
    from galsurvey.pipeline.driver import hats_on_fresh_workers

    assert hats_on_fresh_workers(None, None, PIXEL_THRESHOLD + 1)
    assert not hats_on_fresh_workers(None, None, PIXEL_THRESHOLD)  # the demo: on the tile workers
    assert not hats_on_fresh_workers("tcp://127.0.0.1:8786", None, 10 * PIXEL_THRESHOLD)
    assert not hats_on_fresh_workers(None, "slurm", 10 * PIXEL_THRESHOLD)
