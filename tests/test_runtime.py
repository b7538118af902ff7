"""--arch gpu never crashes: it runs on a GPU backend when Taichi finds one and falls back to the CPU otherwise."""
from taichi_silo import runtime


def test_gpu_request_runs_on_a_gpu_or_falls_back_to_the_cpu():
    info = runtime.init("gpu", "f64")
    assert info.requested == "gpu"
    assert info.fell_back == (info.arch in ("x64", "arm64"))
    assert info.fell_back == (not runtime.gpu_available())
