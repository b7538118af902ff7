"""Test setup: CPU backend, rerun analytics off, a fresh Taichi runtime per test that asks for one.

Fields do not survive ``ti.init``, so engines are built inside tests (never at import).  ``ti_f64`` and
``ti_f32`` re-initialise Taichi through taichi_silo.runtime, the one place that calls ``ti.init``.
"""
import os
from pathlib import Path

import pytest

os.environ.setdefault("CI", "1")                     # rerun analytics off; never spawn a viewer
os.environ.setdefault("TAICHI_SILO_THREADS", "2")

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"


@pytest.fixture
def ti_f64():
    from taichi_silo import runtime
    return runtime.init("cpu", "f64")


@pytest.fixture
def ti_f32():
    from taichi_silo import runtime
    return runtime.init("cpu", "f32")


@pytest.hookimpl(optionalhook=True)      # a run without pytest-xdist (-p no:xdist) does not know the hook
def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (the README's test command): one pytest-xdist worker a usable CPU, at most 8 (each worker holds
    its own Taichi runtime, about 350 MB).  xdist's own count (psutil's physical cores) sees a container's host;
    taichi_silo's own count (devices.py ``usable_cpus``: the affinity mask and a cgroup CPU quota) does not."""
    from taichi_silo.devices import usable_cpus
    return min(usable_cpus(), 8)


def scene_text(name: str) -> str:
    return (SCENES / f"{name}.toml").read_text()


@pytest.fixture(scope="session")
def poured():
    """200 grains of 4 mm poured in two batches into a 25 mm tube and settled (about 3 s on 2 cores)."""
    from taichi_silo import runtime
    from taichi_silo.protocol import FillRun
    from helpers import PACK, engine_for, make_scene
    runtime.init("cpu", "f64")
    scene = make_scene(**PACK)
    model, engine = engine_for(scene)
    res = FillRun(scene, engine, model).run()
    assert res.status == "complete", res.reason
    n = model.capacity
    return {"x": engine.positions(n), "v": engine.velocities(n), "w": engine.spins(n), "n": n}
