"""The one place that calls ``ti.init``.

Contract: ``init(arch, precision)`` initialises Taichi once per call (a second call resets it, which is what
the tests rely on) and returns a ``RuntimeInfo`` naming the arch that was actually obtained.  ``arch="gpu"``
takes a hardware GPU backend (cuda, metal, or vulkan on a device that is not a CPU: devices.py); where there is
none it runs on the CPU backend and says why in one line.  ``arch="cuda"``, ``"vulkan"`` or ``"metal"`` asks for
that backend by name (a software Vulkan device included) and raises UsageError where Taichi cannot start on it.
Nothing else in the package imports-and-initialises Taichi.  Fast math is off (IEEE arithmetic as written).
"""
from __future__ import annotations

import numbers
import os
import sys
import time
from dataclasses import dataclass

import taichi as ti

from . import devices
from .errors import UsageError

ARCHES = ("cpu", "gpu", "cuda", "vulkan", "metal")
# Taichi's control-flow-graph pass (store-to-load forwarding, dead-store elimination over the whole kernel) took
# 20 of a cold run's 30 s of kernel compilation (the team step: 21.5 -> 6.6 s without it); LLVM's own passes do
# the same work on these kernels: the same bits (benchmarks/state_hash.py, every configuration) and the warm run
# within the noise (docs/performance.md "The main job").  True restores Taichi's default (set before init).
CFG_OPTIMIZATION = False
PRECISIONS = ("f32", "f64")
GPU_ARCHES = ("cuda", "vulkan", "metal")


@dataclass(frozen=True)
class RuntimeInfo:
    arch: str          # the arch Taichi runs on: x64, arm64, cuda, vulkan, metal
    requested: str     # what the user asked for: cpu, gpu, cuda, vulkan or metal
    precision: str     # f32 or f64
    fell_back: bool    # asked for a GPU and got the CPU
    cpu_threads: int
    device: str = ""   # the Vulkan device(s) where Taichi runs on Vulkan, with their types


def gpu_available() -> bool:
    """Whether ``--arch gpu`` finds a hardware GPU backend: CUDA, Metal, or Vulkan on a device that is not a CPU
    (devices.py; probed in a subprocess)."""
    return _gpu_choice(devices.probe("gpu"))[0] is not None


def _gpu_choice(pr: devices.Probe) -> tuple[str | None, str]:
    """(the arch that --arch gpu takes, or None for the CPU; why, when the CPU)."""
    if pr.arch in ("cuda", "metal") or (pr.arch == "vulkan" and not pr.software_only):
        return pr.arch, ""
    if pr.arch == "vulkan":
        return None, (f"the only Vulkan device is {pr.vulkan_text()}, a software renderer on the CPU (slower than "
                      f"the CPU backend); running on the CPU backend (--arch vulkan runs on it anyway)")
    why = f" ({pr.error})" if pr.error else ""
    return None, f"no GPU backend (cuda, vulkan, metal) was found{why}; running on the CPU"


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
    with one core busy, 85 s on one thread, 70 s on two threads alone (docs/performance.md).  So
    with k other tasks running on the host's H CPUs this takes H - k threads, at most the C CPUs this process
    may use (devices.py ``usable_cpus``: its affinity mask and a container's CPU quota) and at least 1, and says
    so on stderr; ``--threads`` or TAICHI_SILO_THREADS overrides it.  The count of running tasks
    (/proc/loadavg) is the host's, also inside a container: a container limited to 2 CPUs on a busy 64-core host
    still takes 2."""
    cores = devices.usable_cpus()
    host = max(os.cpu_count() or 1, cores)
    others = others_running() if cores > 1 else 0
    if others is None:
        return cores
    threads = max(1, min(cores, host - others))
    if threads < cores and note:
        print(f"taichi_silo: {others} other task{'s' if others > 1 else ''} running on {host} cores: {threads} "
              f"CPU thread{'s' if threads > 1 else ''}, since the step loop's threads wait for each other and a "
              f"busy core slows them all; --threads N overrides", file=sys.stderr)
    return threads


def _explicit_threads(cpu_threads: int | None) -> int:
    """The CPU threads asked for: ``cpu_threads`` (the API's ``threads``, the CLI's ``--threads``), else the
    environment's TAICHI_SILO_THREADS, else 0 (none: ``default_threads``).  UsageError for a count below 1 or a
    variable that is not a whole number (Taichi would crash on a negative thread count)."""
    if cpu_threads is not None and cpu_threads != 0:
        if isinstance(cpu_threads, bool) or not isinstance(cpu_threads, numbers.Integral) or cpu_threads < 1:
            raise UsageError(f"threads={cpu_threads!r}: allowed a whole number >= 1 (None: the cores other "
                             f"running processes leave free)")
        return int(cpu_threads)
    env = os.environ.get("TAICHI_SILO_THREADS", "").strip()
    if not env:
        return 0
    try:
        n = int(env)
    except ValueError:
        n = 0
    if n < 1:
        raise UsageError(f"environment TAICHI_SILO_THREADS={env!r}: allowed a whole number >= 1 (unset: the cores "
                         f"other running processes leave free)")
    return n


def init(arch: str = "cpu", precision: str = "f64", debug: bool = False, quiet: bool = True,
         cpu_threads: int | None = None) -> RuntimeInfo:
    """Initialise Taichi.  ``arch``: ``cpu``; ``gpu`` (a hardware GPU backend if there is one, else the CPU with a
    one-line note on stderr; a software Vulkan device does not count); or a backend by name, ``cuda``,
    ``vulkan``, ``metal`` (UsageError if Taichi cannot start on it).  ``precision``: ``f32`` or ``f64``."""
    if arch not in ARCHES:
        raise UsageError(f"--arch {arch}: allowed {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise UsageError(f"--precision {precision}: allowed {', '.join(PRECISIONS)}")
    fp = ti.f64 if precision == "f64" else ti.f32
    # fast_math off: IEEE arithmetic as written (no reassociation, no contraction into FMAs), so that the serial
    # and the parallel compilation of a loop (engine.SERIAL_BELOW) give the same bits and results do not depend
    # on the thread count; measured cost within the noise (docs/performance.md)
    kwargs = dict(default_fp=fp, default_ip=ti.i32, debug=debug, fast_math=False,
                  log_level=ti.WARN if quiet else ti.INFO, offline_cache=True,
                  cfg_optimization=CFG_OPTIMIZATION)
    want, note, device = None, "", ""
    if arch == "gpu":
        pr = devices.probe("gpu")
        want, note = _gpu_choice(pr)
        if note:
            print(f"taichi_silo: --arch gpu: {note}", file=sys.stderr)
    elif arch in GPU_ARCHES:
        pr = devices.probe(arch)
        if pr.arch != arch:
            why = pr.error or f"Taichi fell back to {pr.arch}"
            hint = " (a software one: apt-get install mesa-vulkan-drivers)" if arch == "vulkan" else ""
            raise UsageError(f"--arch {arch}: Taichi cannot start on {arch} here ({why}); a {arch} device is "
                             f"needed{hint}; allowed: {', '.join(ARCHES)}")
        want = arch
    if want == "metal" and precision == "f64":
        raise UsageError("--precision f64: Metal has no 64-bit floats; use --precision f32 on --arch metal")
    if want == "vulkan":
        device = pr.vulkan_text()
    explicit = _explicit_threads(cpu_threads)
    cores = devices.usable_cpus()
    threads = explicit or (default_threads() if want is None else cores)
    if threads > cores and want is None:
        # Taichi's CPU thread pool runs at most one worker a logical CPU, and the step loop's threads wait for each
        # other twice a step: more threads than the CPUs this process may use would wait for a thread that never
        # starts, or for one that the quota or the affinity mask keeps off a CPU (engine.py _steps_team)
        print(f"taichi_silo: {threads} CPU threads asked for, {cores} usable core{'s' if cores > 1 else ''}: "
              f"running {cores} (the step loop needs all its threads running at once)", file=sys.stderr)
        threads = cores
    if want is None:
        kwargs["cpu_max_num_threads"] = threads
    ti.init(arch=getattr(ti, want) if want else ti.cpu, **kwargs)
    got = ti.lang.impl.current_cfg().arch
    got_name = str(got).split(".")[-1]
    if want is not None and got_name != want:
        raise UsageError(f"--arch {arch}: Taichi started on {got_name} instead of {want}")
    return RuntimeInfo(arch=got_name, requested=arch, precision=precision,
                       fell_back=arch == "gpu" and want is None, cpu_threads=threads, device=device)
