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
    cores = devices.usable_cpus()
    host = max(os.cpu_count() or 1, cores)     # the running tasks counted are the host's
    monkeypatch.setattr(runtime, "others_running", lambda: 0)
    assert runtime.default_threads() == cores and capsys.readouterr().err == ""
    monkeypatch.setattr(runtime, "others_running", lambda: 1)
    if cores > 1:
        assert runtime.default_threads() == min(cores, host - 1)
        if host == cores:
            assert "1 other task running" in capsys.readouterr().err
    monkeypatch.setattr(runtime, "others_running", lambda: 10 * host)
    assert runtime.default_threads() == 1
    monkeypatch.setattr(runtime, "others_running", lambda: None)     # no /proc/loadavg
    assert runtime.default_threads() == cores
    # a container limited to 2 CPUs on a 64-core host
    monkeypatch.setattr(devices, "usable_cpus", lambda: 2)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    for others, want in ((0, 2), (40, 2), (62, 2), (63, 1), (200, 1)):
        monkeypatch.setattr(runtime, "others_running", lambda k=others: k)
        assert runtime.default_threads(note=False) == want, others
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


def test_usable_cpus_are_the_affinity_mask_less_a_container_quota(tmp_path):
    """``docker --cpus 1.5`` on a larger host writes "150000 100000" to cpu.max: one CPU, not the host's count."""
    import os
    mask = len(os.sched_getaffinity(0))
    f = tmp_path / "cpu.max"
    assert devices.usable_cpus(tmp_path / "absent") == mask
    for text, want in (("max 100000", mask), ("150000 100000", 1), ("50000 100000", 1),
                       (f"{(mask + 3) * 100000} 100000", mask), ("2x0 100000", mask), ("", mask)):
        f.write_text(text + "\n")
        assert devices.usable_cpus(f) == want, text


def test_a_run_pinned_to_one_cpu_takes_one_thread_and_caps_a_request_with_a_note():
    """A process limited to one CPU (taskset, a batch system's CPU set) on a larger machine: its team loop's two
    threads would wait for each other through time slices; the default is one thread, and --threads 2 is capped
    to one with the note."""
    import os
    import subprocess
    import sys
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("one usable CPU here: nothing to pin")
    code = (f"import os; os.sched_setaffinity(0, {{{cpus[0]}}}); from taichi_silo import runtime; "
            "print(runtime.init('cpu', 'f64').cpu_threads, runtime.init('cpu', 'f64', cpu_threads=2).cpu_threads)")
    env = {k: v for k, v in os.environ.items() if k != "TAICHI_SILO_THREADS"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[-2:] == ["1", "1"]
    assert "2 CPU threads asked for, 1 usable core: running 1" in p.stderr
