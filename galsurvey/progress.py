"""Progress of long commands, readable on a terminal and in a batch job's log.

On a terminal (stderr is a TTY) :class:`Progress` draws a tqdm bar. Anywhere else (a SLURM log,
a pipe, a file) it writes one plain line at most every ``interval`` seconds and one at the end,
never a carriage return::

    run: 12/40 tiles, 2310 objects, 0.41 tiles/s, 1.1 min left

:func:`dask_progress` gives the same for the tasks of a local ``dask.compute``.
"""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

__all__ = ["LOG_INTERVAL_S", "Progress", "dask_progress"]

#: Seconds between two progress lines in a log (not on a terminal).
LOG_INTERVAL_S = 10.0


class Progress:
    """Count done units of work and show it: a bar on a terminal, a line every ``interval`` seconds elsewhere.

    Parameters
    ----------
    label : str
        What is running (the start of each line): ``run``, ``simulate stamps``.
    total : int
        Units of work in all.
    unit : str
        Their name, plural (``tiles``, ``tasks``).
    enabled : bool
        Show anything at all (``--quiet`` turns it off).
    stream : file, optional
        Where to write (default: stderr).
    interval : float
        Seconds between lines in a log.
    bar : bool
        Draw a bar on a terminal (False: lines there too, e.g. from inside Dask workers beside the driver's bar).
    """

    def __init__(self, label: str, total: int, unit: str, *, enabled: bool = True, stream=None,
                 interval: float = LOG_INTERVAL_S, bar: bool = True):
        self.label, self.total, self.unit, self.interval = label, total, unit, interval
        self.stream = stream or sys.stderr
        self.done, self.extra, self._shown = 0, {}, None
        self.enabled = enabled
        self._t0 = self._last = time.perf_counter()
        self._bar = None
        if enabled and bar and getattr(self.stream, "isatty", lambda: False)():
            self._bar = tqdm(total=total, desc=label, unit=unit.rstrip("s") or unit, file=self.stream,
                             dynamic_ncols=True)

    def update(self, n: int = 1, **extra) -> None:
        """Count ``n`` more units done; ``extra`` (e.g. ``objects=2310``) is shown beside the count."""
        self.done += n
        self.extra.update(extra)
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n)
            if extra:
                self._bar.set_postfix(self.extra)
        elif time.perf_counter() - self._last >= self.interval:
            self._write()

    def line(self) -> str:
        """The current progress line (without a newline)."""
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        rate = self.done / elapsed
        extra = "".join(f", {v} {k.replace('_', ' ')}" for k, v in self.extra.items())
        left = (f", {(self.total - self.done) / rate / 60:.1f} min left" if 0 < self.done < self.total
                else f", {elapsed:.0f} s" if self.done >= self.total else "")
        speed = f"{rate:.2f} {self.unit}/s" if rate >= 0.1 else f"{60 * rate:.2f} {self.unit}/min"
        return f"{self.label}: {self.done}/{self.total} {self.unit}{extra}, {speed}{left}"

    def _write(self) -> None:
        self._last = time.perf_counter()
        self._shown = (self.done, dict(self.extra))
        print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar, or write the final line."""
        if self._bar is not None:
            self._bar.close()
        elif self.enabled and self._shown != (self.done, self.extra):  # not the line just written again
            self._write()
        self.enabled = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def dask_progress(label: str, *, enabled: bool = True, interval: float = LOG_INTERVAL_S):
    """A dask local-scheduler callback (use it as a context manager around ``dask.compute``) that shows
    the computation's tasks with :class:`Progress`."""
    from dask.callbacks import Callback

    class _Callback(Callback):
        def _start_state(self, dsk, state):
            total = sum(len(state[k]) for k in ("ready", "waiting", "running", "finished"))
            self.progress = Progress(label, total, "tasks", enabled=enabled, interval=interval)

        def _posttask(self, key, result, dsk, state, worker_id):
            self.progress.update(1)

        def _finish(self, dsk, state, errored):
            if hasattr(self, "progress"):
                self.progress.close()

    return _Callback()
