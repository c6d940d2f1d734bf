"""The driver writes the reports of finished runs beside the HATS build, and still hands back their paths and errors."""

import threading

import pytest

from galsurvey.pipeline import driver


def test_reports_run_beside_the_caller_and_end_with_the_block(tmp_path, monkeypatch):
    """submit() returns at once (the report waits for the caller's next step, which would deadlock if it ran in
    line); leaving the block waits for the reports and gives their paths in the order submitted."""
    caller_went_on = threading.Event()

    def write_report(outdir):
        assert caller_went_on.wait(timeout=30), "the report ran in line with the caller"
        return outdir / "report.html"

    monkeypatch.setattr(driver, "write_report", write_report)
    with driver.ReportsBeside() as reports:
        reports.submit(tmp_path / "a")
        reports.submit(tmp_path / "b")
        caller_went_on.set()
    assert reports.paths == [tmp_path / "a" / "report.html", tmp_path / "b" / "report.html"]


def test_a_failing_report_raises_when_the_block_ends(tmp_path):
    """A real report of a directory that holds no run: its error comes out of the ``with`` block."""
    with pytest.raises(FileNotFoundError, match="run.json"):
        with driver.ReportsBeside() as reports:
            reports.submit(tmp_path)
