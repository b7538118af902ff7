"""Which GPU backends this machine really has (Taichi's own probe plus the Vulkan device types), and how many CPUs
this process may use (``usable_cpus``).

Contract: ``probe(arch)`` starts Taichi on ``arch`` (``gpu``, ``cuda``, ``vulkan``, ``metal``) in a subprocess
(on some CPU-only machines ``ti.init`` on a GPU arch crashes the interpreter instead of falling back) and returns
a ``Probe``: the arch Taichi started on, and for Vulkan the physical devices with their types.  A Vulkan device
of type CPU is a software renderer (Mesa's lavapipe, ``mesa-vulkan-drivers``): a real GPU backend for tests,
several times slower than Taichi's CPU backend, so ``--arch gpu`` does not take it (runtime.py).

The device list comes from the Vulkan loader itself (``vkEnumeratePhysicalDevices`` and
``vkGetPhysicalDeviceProperties`` through ctypes): Taichi 1.7 does not report the device type.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

CPU_MAX = Path("/sys/fs/cgroup/cpu.max")     # cgroup v2: "QUOTA PERIOD" (microseconds) or "max PERIOD"


def usable_cpus(cpu_max: Path = CPU_MAX) -> int:
    """CPUs this process may run on at once: its affinity mask (``taskset``, a batch system's CPU set), less a
    cgroup v2 CPU quota where one is set (``docker --cpus 2`` on a 64-core host: 2), rounded down, at least 1.
    ``os.cpu_count()`` counts the host's CPUs in both cases."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        quota, period = cpu_max.read_text().split()[:2]
        if quota != "max":
            n = min(n, int(quota) // int(period))
    except (OSError, ValueError):
        pass
    return max(1, n)

# VkPhysicalDeviceType
DEVICE_TYPES = {0: "other", 1: "integrated", 2: "discrete", 3: "virtual", 4: "cpu"}


@dataclass(frozen=True)
class Probe:
    arch: str                                   # what Taichi started on: cuda, vulkan, metal, opengl, x64, ...
    vulkan: tuple = field(default_factory=tuple)    # ((name, type), ...) of the Vulkan physical devices
    error: str = ""                             # why the probe itself failed (a crash, a time-out)

    @property
    def software_only(self) -> bool:
        """Taichi is on Vulkan and every Vulkan device is a CPU (a software renderer)."""
        return self.arch == "vulkan" and bool(self.vulkan) and all(t == "cpu" for _, t in self.vulkan)

    def vulkan_text(self) -> str:
        return ", ".join(f"{n} ({t})" for n, t in self.vulkan) or "none"


def vulkan_devices() -> list[tuple[str, str]] | None:
    """[(device name, type)] of every Vulkan physical device, or None where there is no Vulkan loader or it
    fails."""
    name = ctypes.util.find_library("vulkan") or "libvulkan.so.1"
    try:
        vk = ctypes.CDLL(name)
    except OSError:
        return None

    class InstanceCreateInfo(ctypes.Structure):
        _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p), ("flags", ctypes.c_uint32),
                    ("pApplicationInfo", ctypes.c_void_p), ("enabledLayerCount", ctypes.c_uint32),
                    ("ppEnabledLayerNames", ctypes.c_void_p), ("enabledExtensionCount", ctypes.c_uint32),
                    ("ppEnabledExtensionNames", ctypes.c_void_p)]

    info = InstanceCreateInfo(sType=1)      # VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO
    inst = ctypes.c_void_p()
    if vk.vkCreateInstance(ctypes.byref(info), None, ctypes.byref(inst)) != 0:
        return None
    try:
        count = ctypes.c_uint32(0)
        if vk.vkEnumeratePhysicalDevices(inst, ctypes.byref(count), None) != 0:
            return None
        devs = (ctypes.c_void_p * max(count.value, 1))()
        if vk.vkEnumeratePhysicalDevices(inst, ctypes.byref(count), devs) not in (0, 5):   # 5: VK_INCOMPLETE
            return None
        out = []
        for k in range(count.value):
            props = ctypes.create_string_buffer(4096)     # VkPhysicalDeviceProperties is under 1 kB
            vk.vkGetPhysicalDeviceProperties(ctypes.c_void_p(devs[k]), props)
            dev_type = int.from_bytes(props.raw[16:20], "little")     # after 4 uint32 fields
            dev_name = props.raw[20:276].split(b"\0", 1)[0].decode("utf-8", "replace")
            out.append((dev_name, DEVICE_TYPES.get(dev_type, str(dev_type))))
        return out
    finally:
        vk.vkDestroyInstance(inst, None)


_SCRIPT = """
import json, sys, taichi as ti
ti.init(arch=getattr(ti, sys.argv[1]), log_level=ti.ERROR)
arch = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
from taichi_silo.devices import vulkan_devices
print(json.dumps({"arch": arch, "vulkan": vulkan_devices() or []}))
"""


def probe(arch: str = "gpu", timeout: float = 120.0) -> Probe:
    """Start Taichi on ``arch`` in a subprocess and say what it got (``Probe``)."""
    try:
        r = subprocess.run([sys.executable, "-c", _SCRIPT, arch], capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.SubprocessError) as err:
        return Probe(arch="none", error=f"{type(err).__name__}: {err}")
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        tail = (r.stderr.strip().splitlines() or [f"exit code {r.returncode}"])[-1]
        return Probe(arch="none", error=tail[:300])
    d = json.loads(lines[-1])
    return Probe(arch=d["arch"], vulkan=tuple(tuple(v) for v in d["vulkan"]))
