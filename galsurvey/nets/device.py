"""CPU facts for the networks: bf16 support, thread counts, and float32 weights from shipped bf16 ones."""

from __future__ import annotations

import functools
import os

import torch

__all__ = ["autocast", "bf16_available", "float32_state", "set_threads"]


@functools.lru_cache(maxsize=1)
def bf16_available() -> bool:
    """True where the CPU has bf16 matrix units (Intel AMX or AVX512-BF16)."""
    try:
        with open("/proc/cpuinfo") as fh:
            flags = fh.read()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def use_bf16(setting: str) -> bool:
    """Resolve a ``bf16`` setting (``auto``, ``on``, ``off``)."""
    return setting == "on" or (setting == "auto" and bf16_available())


def autocast(enabled: bool):
    """bf16 autocast on the CPU, or a no-op context.

    Parameters
    ----------
    enabled : bool
        Run the block under bf16 autocast; False gives a context that changes nothing.

    Returns
    -------
    torch.autocast
        The context manager.
    """
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=enabled)


def set_threads(threads: int = 0) -> int:
    """Set torch's intra-op threads (0 = the cores this process may use); returns the count.

    Parameters
    ----------
    threads : int
        Number of threads; 0 uses the cores of this process's CPU affinity.

    Returns
    -------
    int
        The number of threads set.
    """
    n = threads or len(os.sched_getaffinity(0))
    torch.set_num_threads(n)
    return n


def float32_state(state: dict) -> dict:
    """A state dict with its floating-point tensors as float32 (weights are shipped in bf16).

    Parameters
    ----------
    state : dict of str to torch.Tensor
    """
    return {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
