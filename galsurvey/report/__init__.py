"""The report of a run: :mod:`.html` writes ``OUTDIR/report.html``, :mod:`.figures` draws its figures."""

from .html import write_report

__all__ = ["write_report"]
