"""Classical fits with a wall-time limit: each fit runs in a child process that is killed if it runs over.

Imfit's C++ minimizer cannot be interrupted from Python, so a runaway fit is stopped the
only sure way: :class:`GuardedFitter` keeps one child Python process (``python -m
galsurvey.fit.guarded``) that fits one stamp at a time; when a fit exceeds the limit the
child is killed, that fit is reported with status ``timed_out`` and the next fit starts a
fresh child. The child is a plain subprocess, so this works inside daemonic Dask workers.
Messages are length-prefixed pickles over the child's stdin and a dedicated pipe.
"""

from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
import time

from .dispatch import fit_or_fail, model_functions

__all__ = ["GuardedFitter", "shared_fitter"]

_HEADER = struct.Struct("<Q")
#: Seconds a fresh fit process may take to import pyimfit and galsurvey.
STARTUP_TIMEOUT_S = 120


def _read_exactly(fd: int, n: int) -> bytes:
    chunks, left = [], n
    while left:
        block = os.read(fd, left)
        if not block:
            raise EOFError("the fit process closed its pipe")
        chunks.append(block)
        left -= len(block)
    return b"".join(chunks)


class GuardedFitter:
    """Runs :func:`~galsurvey.fit.sersic.fit_sersic` or :func:`~galsurvey.fit.bulge_disk.fit_bulge_disk` in a
    child process with a time limit per fit."""

    def __init__(self, time_limit_s: float):
        self.time_limit_s = float(time_limit_s)
        self._proc = None
        self._results_fd = None

    def _start(self) -> None:
        read_fd, write_fd = os.pipe()
        self._proc = subprocess.Popen([sys.executable, "-m", "galsurvey.fit.guarded", str(write_fd)],
                                      stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, pass_fds=(write_fd,))
        os.close(write_fd)
        self._results_fd = read_fd
        # The child says it is ready once its imports are done, so they do not count against a fit's limit.
        ready, _, _ = select.select([read_fd], [], [], STARTUP_TIMEOUT_S)
        if not ready or _read_exactly(read_fd, 1) != b"R":
            self.close()
            raise RuntimeError(f"the fit process did not start within {STARTUP_TIMEOUT_S} s")

    def fit(self, image, model: str = "sersic", **kwargs) -> dict:
        """``fit_sersic(image, **kwargs)`` (or ``fit_bulge_disk`` for ``model="bulge_disk"``); a fit over the
        limit gives status ``timed_out`` and NaN parameters.

        Parameters
        ----------
        image : (S, S) array, e-/s
        model : {"sersic", "bulge_disk"}
        **kwargs
            Those of the model's fit function (``psf``, ``background_rms``, ``zero_point``, ...).
        """
        _, failed = model_functions(model)
        if self._proc is None or self._proc.poll() is not None:
            self.close()
            self._start()
        payload = pickle.dumps((image, model, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
        t0 = time.perf_counter()
        try:
            self._proc.stdin.write(_HEADER.pack(len(payload)) + payload)
            self._proc.stdin.flush()
            ready, _, _ = select.select([self._results_fd], [], [], self.time_limit_s)
            if ready:
                (size,) = _HEADER.unpack(_read_exactly(self._results_fd, _HEADER.size))
                return pickle.loads(_read_exactly(self._results_fd, size))
        except (BrokenPipeError, EOFError) as exc:
            self.close()
            return failed(error=f"the fit process died ({exc})", time_s=time.perf_counter() - t0)
        self.close()  # the fit ran over: stop it
        return failed(status="timed_out", error=f"stopped after {self.time_limit_s:g} s",
                       time_s=time.perf_counter() - t0)

    def close(self) -> None:
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.kill()
            self._proc.wait()
            self._proc.stdin.close()
            self._proc = None
        if self._results_fd is not None:
            os.close(self._results_fd)
            self._results_fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_SHARED: dict = {}


def shared_fitter(time_limit_s: float) -> GuardedFitter:
    """One :class:`GuardedFitter` per process and time limit, kept for the process's life (a Dask worker's
    fits reuse one child instead of starting a Python for every task).

    Parameters
    ----------
    time_limit_s : float
        Wall-time limit of one fit, s.
    """
    if time_limit_s not in _SHARED:
        _SHARED[time_limit_s] = GuardedFitter(time_limit_s)
    return _SHARED[time_limit_s]


def _serve(results_fd: int) -> None:
    """The child's loop: read (image, kwargs), fit, write the result, until stdin closes."""
    stdin = sys.stdin.buffer.fileno()
    with os.fdopen(results_fd, "wb") as out:
        out.write(b"R")
        out.flush()
        while True:
            try:
                (size,) = _HEADER.unpack(_read_exactly(stdin, _HEADER.size))
            except EOFError:
                return
            image, model, kwargs = pickle.loads(_read_exactly(stdin, size))
            result = pickle.dumps(fit_or_fail(model, image, **kwargs), protocol=pickle.HIGHEST_PROTOCOL)
            out.write(_HEADER.pack(len(result)) + result)
            out.flush()


if __name__ == "__main__":
    _serve(int(sys.argv[1]))
