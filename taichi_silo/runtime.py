"""The one place that calls ``ti.init``.

Contract: ``init(arch, precision)`` initialises Taichi once per call (a second call resets it, which is what
the tests rely on) and returns a ``RuntimeInfo`` naming the arch that was actually obtained.  ``arch="gpu"``
asks Taichi for any GPU backend (cuda, vulkan, metal); if none is found it falls back to the CPU and says so.
Nothing else in the package imports-and-initialises Taichi.  Fast math is off (IEEE arithmetic as written).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass

import taichi as ti

ARCHES = ("cpu", "gpu")
PRECISIONS = ("f32", "f64")


@dataclass(frozen=True)
class RuntimeInfo:
    arch: str          # the arch Taichi runs on: x64, arm64, cuda, vulkan, metal
    requested: str     # what the user asked for: cpu or gpu
    precision: str     # f32 or f64
    fell_back: bool    # asked for a GPU and got the CPU
    cpu_threads: int


_PROBE = ("import sys, taichi as ti; ti.init(arch=ti.gpu, log_level=ti.ERROR); "
          "sys.exit(0 if ti.lang.impl.current_cfg().arch not in (ti.x64, ti.arm64) else 3)")


def gpu_available() -> bool:
    """Whether Taichi finds a GPU backend, probed in a subprocess: on some CPU-only machines ``ti.init(ti.gpu)``
    crashes the interpreter (a segmentation fault) instead of falling back."""
    try:
        return subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def others_running(samples: int = 9, gap: float = 0.005) -> int | None:
    """Tasks of other processes running now: the median over ``samples`` readings, ``gap`` seconds apart, of
    the kernel's count of runnable tasks (/proc/loadavg, fourth field), less this one; None where there is no
    /proc/loadavg.  (The load average itself lags by minutes: a run started right after another, or after a pip
    install, would see their load.)"""
    counts = []
    try:
        for k in range(samples):
            with open("/proc/loadavg") as f:
                counts.append(int(f.read().split()[3].split("/")[0]))
            if k + 1 < samples:
                time.sleep(gap)
    except (OSError, ValueError, IndexError):
        return None
    return max(0, sorted(counts)[len(counts) // 2] - 1)


def default_threads(note: bool = True) -> int:
    """CPU threads when none are asked for: the cores that other running processes leave free.

    The engine's step loop (engine.py ``_steps_team``) has its threads wait for each other twice a step; a core
    that another process holds makes every wait last a time slice: the README's scene ran 179 s on two threads
    with one core busy, 85 s on one thread, 70 s on two threads alone (docs/performance.md, sixth round).  So
    with k other tasks running on C cores this takes C - k threads (at least 1) and says so on stderr;
    ``--threads`` or TAICHI_SILO_THREADS overrides it."""
    cores = os.cpu_count() or 1
    others = others_running() if cores > 1 else 0
    if others is None:
        return cores
    threads = max(1, cores - others)
    if threads < cores and note:
        print(f"taichi_silo: {others} other task{'s' if others > 1 else ''} running on {cores} cores: {threads} "
              f"CPU thread{'s' if threads > 1 else ''}, since the step loop's threads wait for each other and a "
              f"busy core slows them all; --threads N overrides", file=sys.stderr)
    return threads


def init(arch: str = "cpu", precision: str = "f64", debug: bool = False, quiet: bool = True,
         cpu_threads: int | None = None) -> RuntimeInfo:
    """Initialise Taichi.  ``arch`` is ``cpu`` or ``gpu``, ``precision`` is ``f32`` or ``f64``."""
    if arch not in ARCHES:
        raise ValueError(f"arch {arch!r}: allowed {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: allowed {', '.join(PRECISIONS)}")
    fp = ti.f64 if precision == "f64" else ti.f32
    # fast_math off: IEEE arithmetic as written (no reassociation, no contraction into FMAs), so that the serial
    # and the parallel compilation of a loop (engine.SERIAL_BELOW) give the same bits and results do not depend
    # on the thread count; measured cost within the noise (docs/performance.md, fourth round)
    kwargs = dict(default_fp=fp, default_ip=ti.i32, debug=debug, fast_math=False,
                  log_level=ti.WARN if quiet else ti.INFO, offline_cache=True)
    explicit = cpu_threads or int(os.environ.get("TAICHI_SILO_THREADS", "0"))
    want_gpu = arch == "gpu" and gpu_available()
    threads = explicit or (default_threads() if not want_gpu else (os.cpu_count() or 1))
    cores = os.cpu_count() or 1
    if threads > cores and not want_gpu:
        # Taichi's CPU thread pool runs at most one worker a logical CPU; the step loop's threads wait for each
        # other, so more threads than workers would wait for a thread that never starts (engine.py _steps_team)
        print(f"taichi_silo: {threads} CPU threads asked for, {cores} cores: running {cores} (the step loop needs "
              f"all its threads running at once)", file=sys.stderr)
        threads = cores
    ti_arch = ti.gpu if want_gpu else ti.cpu
    if not want_gpu:
        kwargs["cpu_max_num_threads"] = threads
    ti.init(arch=ti_arch, **kwargs)
    got = ti.lang.impl.current_cfg().arch
    got_name = str(got).split(".")[-1]
    fell_back = arch == "gpu" and got in (ti.x64, ti.arm64)
    if fell_back:
        print("taichi_silo: --arch gpu: no GPU backend (cuda, vulkan, metal) was found; running on the CPU",
              file=sys.stderr)
    return RuntimeInfo(arch=got_name, requested=arch, precision=precision, fell_back=fell_back,
                       cpu_threads=threads)
