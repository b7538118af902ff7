"""--arch gpu never crashes and never takes a software device; a backend asked for by name is that backend or a
one-line error."""
import pytest

from taichi_silo import devices, runtime
from taichi_silo.errors import UsageError


def test_gpu_request_runs_on_a_hardware_gpu_or_falls_back_to_the_cpu_and_says_why(capsys):
    info = runtime.init("gpu", "f64")
    assert info.requested == "gpu"
    assert info.fell_back == (info.arch in ("x64", "arm64"))
    assert info.fell_back == (not runtime.gpu_available())
    pr = devices.probe("gpu")
    if pr.software_only:        # lavapipe alone (the CI machine with mesa-vulkan-drivers): the CPU, and why
        assert info.fell_back and "software renderer" in capsys.readouterr().err
    if info.arch == "vulkan":
        assert not pr.software_only and info.device


def test_software_vulkan_device_is_seen_as_a_cpu():
    """The Vulkan loader's own device list (ctypes): lavapipe reports the CPU type, which --arch gpu skips."""
    devs = devices.vulkan_devices()
    if not devs:
        pytest.skip("no Vulkan loader or device here")
    assert all(isinstance(n, str) and n and t in devices.DEVICE_TYPES.values() for n, t in devs)
    assert devices.Probe("vulkan", tuple(devs)).software_only == all(t == "cpu" for _, t in devs)
    for n, t in devs:
        if "llvmpipe" in n:
            assert t == "cpu"


def test_a_backend_asked_for_by_name_that_is_absent_is_a_one_line_usage_error(monkeypatch):
    monkeypatch.setattr(devices, "probe", lambda arch, timeout=120.0: devices.Probe("x64"))
    with pytest.raises(UsageError, match=r"--arch cuda: Taichi cannot start on cuda here"):
        runtime.init("cuda", "f64")
    with pytest.raises(UsageError, match="--arch tpu: allowed cpu, gpu, cuda, vulkan, metal"):
        runtime.init("tpu", "f64")
    monkeypatch.setattr(devices, "probe", lambda arch, timeout=120.0: devices.Probe("metal"))
    with pytest.raises(UsageError, match="Metal has no 64-bit floats"):
        runtime.init("metal", "f64")


def test_default_threads_leave_the_cores_other_processes_hold(monkeypatch, capsys):
    """Without --threads, a run takes the cores that other running tasks leave free (the step loop's threads
    wait for each other: one busy core slowed a two-thread run 2x, docs/performance.md), says so,
    and never takes fewer than one."""
    import os
    import subprocess
    import sys
    from taichi_silo import runtime
    cores = os.cpu_count() or 1
    monkeypatch.setattr(runtime, "others_running", lambda: 0)
    assert runtime.default_threads() == cores and capsys.readouterr().err == ""
    monkeypatch.setattr(runtime, "others_running", lambda: 1)
    if cores > 1:
        assert runtime.default_threads() == cores - 1
        assert "1 other task running" in capsys.readouterr().err
    monkeypatch.setattr(runtime, "others_running", lambda: 10 * cores)
    assert runtime.default_threads() == 1
    monkeypatch.setattr(runtime, "others_running", lambda: None)     # no /proc/loadavg
    assert runtime.default_threads() == cores
    # the real count sees a busy process beside it
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        import time
        time.sleep(0.3)
        monkeypatch.undo()
        n = runtime.others_running(samples=15)
        assert n is None or n >= 1
    finally:
        busy.kill()
