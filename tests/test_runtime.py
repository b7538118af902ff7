"""--arch gpu never crashes: it runs on a GPU backend when Taichi finds one and falls back to the CPU otherwise."""
from taichi_silo import runtime


def test_gpu_request_runs_on_a_gpu_or_falls_back_to_the_cpu():
    info = runtime.init("gpu", "f64")
    assert info.requested == "gpu"
    assert info.fell_back == (info.arch in ("x64", "arm64"))
    assert info.fell_back == (not runtime.gpu_available())


def test_default_threads_leave_the_cores_other_processes_hold(monkeypatch, capsys):
    """Without --threads, a run takes the cores that other running tasks leave free (the step loop's threads
    wait for each other: one busy core slowed a two-thread run 2x, docs/performance.md sixth round), says so,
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
