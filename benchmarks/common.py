"""Shared by the benchmark scripts: peak memory of a process tree, a machine description, a model's outputs on a
stamp store, and the noise ranges of the per-depth tables."""

from __future__ import annotations

import os
import platform
import subprocess
import threading
import time

import psutil

__all__ = ["NOISE_RANGES", "PeakRSS", "cnn_mask_share", "detection_inputs", "machine", "noise_ranges", "outputs_on"]

#: Ranges of background rms in units of CANDELS-Wide's (``sim.noise.background_rms`` of the default config)
#: by which the per-depth tables split a cutout set (its noise factors run 0.4-3).
NOISE_RANGES = ((0.0, 0.7), (0.7, 1.4), (1.4, 2.5), (2.5, 4.0))


def noise_ranges(background_rms) -> list[tuple[str, object]]:
    """``(label, rows)`` of each of :data:`NOISE_RANGES`: the label ``"lo–hi"`` and the boolean mask of the
    stamps whose ``background_rms`` (e-/s) lies in that range of CANDELS-Wide's."""
    from galsurvey.config import PipelineConfig
    from galsurvey.sim.noise import background_rms as wide_rms

    config = PipelineConfig()
    ratio = background_rms / wide_rms(config.noise, config.instrument)
    return [(f"{lo:g}–{hi:g}", (ratio >= lo) & (ratio < hi)) for lo, hi in NOISE_RANGES]


def cnn_mask_share(table, store):
    """``nets.conditions.centred_mask_share`` of the rows of ``table`` (a ``galsurvey measure`` table of ``store``)
    from the store's masks and the CNN's radii: the CNN's calibration groups by masking. None for a store without
    masks (stamps, not a cutout set)."""
    import numpy as np

    from galsurvey.io.stamps import open_stamps
    from galsurvey.nets.conditions import centred_mask_share

    stamps = open_stamps(store)
    if stamps.masks is None:
        return None
    unusable = np.asarray(stamps.masks[:])[table.stamp_index.to_numpy(int)] != 0
    return centred_mask_share(unusable, table.cnn_re.to_numpy(float) / stamps.pixel_scale_arcsec)


def detection_inputs(mosaic, crop: int, error):
    """``(data, image, rms, bad, config)``: a mosaic (or its central ``crop`` x ``crop`` pixels, 0: all) as float32,
    and what the pipeline's detection takes from it: the background-subtracted image (NaN where bad), the
    background rms, the bad pixels and the default ``DetectionConfig``. ``error(message)`` is called (an argparse
    parser's ``error``) if the crop is larger than the mosaic."""
    import numpy as np
    from astropy.io import fits

    from galsurvey.config import DetectionConfig
    from galsurvey.detect import segment

    data = fits.getdata(mosaic, memmap=True)
    if crop:
        if crop > min(data.shape):
            error(f"--crop {crop} is larger than the {data.shape[1]}x{data.shape[0]} mosaic")
        y0, x0 = (data.shape[0] - crop) // 2, (data.shape[1] - crop) // 2
        data = data[y0:y0 + crop, x0:x0 + crop]
    data = np.asarray(data, dtype=np.float32)
    config = DetectionConfig()
    bad = ~np.isfinite(data)
    bkg, rms = segment.background_maps(data, bad, (0, 0), config)
    image = np.where(bad, np.nan, data - bkg).astype(np.float32)
    return data, image, rms, bad, config


def outputs_on(predictor, store, *more_stores):
    """``(task, data, outputs)``: a loaded model's task, the stamp store ``store`` read for it as its training
    read its validation set (``nets.train.load_training_set`` with the card's ``class_bt_range``; joined with
    ``more_stores`` read alike) and the network's raw outputs on its stamps, in fp32."""
    from galsurvey.nets import train
    from galsurvey.nets.targets import TASKS

    task = TASKS[predictor.card["task"]]
    bt_range = predictor.card.get("training_config", {}).get("class_bt_range", (0.0, 1.0))
    data = train.join_training_sets([train.load_training_set(s, task=task, class_bt_range=tuple(bt_range),
                                                             psf_radii=predictor.psf_radii)
                                     for s in (store, *more_stores)])
    return task, data, train.evaluate_outputs(predictor.net, data.images, False, conditions=data.condition_vectors)


class PeakRSS:
    """Samples the RSS of this process tree (itself and all children) in a thread; ``peak_gib`` after ``stop()``.

    The sum of RSS counts shared pages once per process, so it is an upper bound. ``at_peak`` says where the
    peak sat: GiB per process, keyed by its role (the benchmark itself, a Dask nanny or worker, or the command);
    ``peak_s`` when, in seconds from the start; ``each_peak`` each process's own largest RSS, whenever it was
    (two workers' peaks that fall together make the sum's). ``count_self=False`` leaves this process out (a
    benchmark that runs a command: the command's peak alone).
    """

    def __init__(self, interval: float = 0.2, *, count_self: bool = True):
        self.interval, self.count_self, self.peak, self.at_peak, self.peak_s = interval, count_self, 0, {}, 0.0
        self._each: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        me, start = psutil.Process(), time.perf_counter()
        while not self._stop.is_set():
            sizes = {}
            for p in [me, *me.children(recursive=True)] if self.count_self else me.children(recursive=True):
                try:
                    sizes[f"{_role(p, me)} {p.pid}"] = p.memory_info().rss
                except psutil.Error:
                    pass
            for name, rss in sizes.items():
                self._each[name] = max(rss, self._each.get(name, 0))
            total = sum(sizes.values())
            if total > self.peak:
                self.peak = total
                self.at_peak = {name: round(rss / 2**30, 2) for name, rss in sizes.items()}
                self.peak_s = round(time.perf_counter() - start, 1)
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

    @property
    def each_peak(self) -> dict[str, float]:
        return {name: round(rss / 2**30, 2) for name, rss in self._each.items() if rss >= 2**20}  # (not exiting ones)


def run_command(command: list[str]) -> tuple[float, list]:
    """Run ``command``; its wall seconds and what it printed, each line with the second it came (to place a
    :class:`PeakRSS` peak among a run's steps: tiles, survey catalog, HATS)."""
    printed = []
    t0 = time.perf_counter()
    with subprocess.Popen(command, stdout=subprocess.PIPE, text=True) as process:
        for line in process.stdout:
            printed.append([round(time.perf_counter() - t0, 1), line.strip()])
    if process.returncode:
        raise subprocess.CalledProcessError(process.returncode, command)
    return time.perf_counter() - t0, printed


def _role(process: psutil.Process, me: psutil.Process) -> str:
    if process.pid == me.pid:
        return "benchmark"
    try:
        command = " ".join(process.cmdline())
    except psutil.Error:
        return "process"
    for role in ("nanny", "worker", "scheduler"):
        if f"distributed.cli.dask_{role}" in command or f"dask {role}" in command:
            return role
    if "resource_tracker" in command:
        return "resource tracker"
    if "multiprocessing" in command:  # a nanny's worker process (spawned by multiprocessing)
        return "worker"
    return "command"


def machine() -> str:
    """The CPU (model name from /proc/cpuinfo, AMX / AVX-512 flags), cores and memory of this machine."""
    name, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and name in ("", platform.machine(), platform.processor()):
                    name = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    units = ", ".join(u for u, flag in (("AMX", "amx_bf16"), ("AVX-512", "avx512f")) if flag in flags) or "no AVX-512"
    return (f"{name} ({units}{'' if 'amx_bf16' in flags else ', no AMX'}), {os.cpu_count()} cores, "
            f"{psutil.virtual_memory().total / 2**30:.0f} GiB")
