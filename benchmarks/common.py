"""Shared by the benchmark scripts: peak memory of a process tree and a machine description."""

from __future__ import annotations

import os
import platform
import threading
import time

import psutil

__all__ = ["PeakRSS", "machine"]


class PeakRSS:
    """Samples the RSS of this process tree (itself and all children) in a thread; ``peak_gib`` after ``stop()``.

    The sum of RSS counts shared pages once per process, so it is an upper bound.
    """

    def __init__(self, interval: float = 0.2):
        self.interval, self.peak = interval, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        me = psutil.Process()
        while not self._stop.is_set():
            total = 0
            for p in [me, *me.children(recursive=True)]:
                try:
                    total += p.memory_info().rss
                except psutil.Error:
                    pass
            self.peak = max(self.peak, total)
            time.sleep(self.interval)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    @property
    def peak_gib(self) -> float:
        return self.peak / 2**30


def machine() -> str:
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"{psutil.virtual_memory().total / 2**30:.0f} GiB")
