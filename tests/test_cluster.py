"""Batch clusters: the job script a worker job would run."""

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
