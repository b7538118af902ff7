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


def scene_text(name: str) -> str:
    return (SCENES / f"{name}.toml").read_text()
