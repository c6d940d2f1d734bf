"""Progress that suits a batch log: plain lines, no carriage returns, a last line at the end."""

import io

import dask

from galsurvey.progress import Progress, dask_progress


def test_progress_in_a_log_writes_plain_lines_with_the_rate_and_the_count():
    log = io.StringIO()
    with Progress("run", 4, "tiles", stream=log, interval=0.0) as progress:
        for _ in range(4):
            progress.update(1, objects=10)
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert lines[0].startswith("run: 1/4 tiles, 10 objects,") and "min left" in lines[0]
    assert lines[-1].startswith("run: 4/4 tiles, 10 objects,") and lines[-1].endswith(" s")


def test_progress_between_lines_waits_for_the_interval_and_quiet_writes_nothing():
    log = io.StringIO()
    with Progress("fit", 100, "tasks", stream=log, interval=3600.0) as progress:
        progress.update(50)
    assert len(log.getvalue().splitlines()) == 1  # only the final line
    quiet = io.StringIO()
    with Progress("fit", 2, "tasks", stream=quiet, enabled=False) as progress:
        progress.update(2)
    assert quiet.getvalue() == ""


def test_dask_progress_counts_the_tasks_of_a_local_compute(capsys):
    tasks = [dask.delayed(pow)(i, 2) for i in range(5)]
    with dask_progress("simulate stamps", interval=0.0):
        assert dask.compute(*tasks, scheduler="sync") == (0, 1, 4, 9, 16)
    err = capsys.readouterr().err
    assert "\r" not in err and "simulate stamps: 5/5 tasks" in err.splitlines()[-1]
