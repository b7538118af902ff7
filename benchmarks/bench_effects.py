"""Benchmark (not a test): what each effect costs, in one run, side by side.

Contract: ``python benchmarks/bench_effects.py [--grains 20000] [--steps 150] [--arch cpu] [--precision f64]``
builds one packing of ``--grains`` 4 mm grains in a tube (a square lattice of spacing 0.995 d, so every grain
touches its neighbours and the base or the wall: about 5 contacts per grain, at rest under gravity up to the
small lattice compression), then for each combination of effects in ``COMBOS`` (added one at a time) builds an
Engine from the same positions, runs 20 warm-up steps (compilation excluded); then times ``--steps`` steps of every engine in turn,
``--rounds`` times, and keeps each engine's best round (the machine may be shared).
It prints a Markdown table: steps/s, ns per grain-step, relative cost, and the bytes per grain that the
engine's per-grain fields take (each Taichi field the engine owns, shape x components x dtype size; the
neighbour grid's per-cell arrays are counted apart as grid bytes / grain).  The table goes in
docs/effects.md.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("CI", "1")

SCENE = """
[silo]
diameter = {D}
height = {H}
wall_material = "wall"
[grains]
material = "grain"
diameter = 0.004
count = {n}
[materials.grain]
density = 1200.0
youngs_modulus = 5.0e5
poisson_ratio = 0.3
restitution = 0.5
friction = 0.4
rolling_friction = 0.05
[materials.wall]
density = 1190.0
youngs_modulus = 3.0e9
poisson_ratio = 0.35
restitution = 0.5
friction = 0.4
rolling_friction = 0.05
[contact]
law = "{law}"
[effects]
{effects}
[time]
dt = 1.0e-5
[fill]
batch_count = 1000
pour_height = 0.0
"""

OFF = dict(grain_friction=False, wall_friction=False, base_friction=False, rotation=False)
COMBOS = [
    ("gravity + linear normal (minimal)", "linear", dict(OFF)),
    ("+ grain-grain friction (rotation, per-pair springs)", "linear", dict(OFF, grain_friction=True, rotation=True)),
    ("+ wall and base friction", "linear", dict(rotation=True)),
    ("+ rolling resistance", "linear", dict(rotation=True, rolling_resistance=True)),
    ("+ attraction cap + air drag (all linear)", "linear",
     dict(rotation=True, rolling_resistance=True, attraction_cap=1e-4, air_drag=0.5)),
    ("all, Hertz-Mindlin law", "hertz",
     dict(rotation=True, rolling_resistance=True, attraction_cap=1e-4, air_drag=0.5)),
    ("gravity + Hertz normal (minimal Hertz)", "hertz", dict(OFF)),
]


def lattice(n, d, spacing):
    """n sites of a square lattice (spacing) inside a tube just wide enough, from the base up."""
    per_side = math.ceil(math.sqrt(n / 20 * 4 / math.pi)) + 2   # about 20 layers
    D = per_side * spacing + d
    ij = np.array([(i, j) for i in range(-per_side, per_side + 1) for j in range(-per_side, per_side + 1)])
    xy = ij * spacing
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) <= 0.5 * D - 0.5 * d + 0.001 * d]
    layers = math.ceil(n / len(xy))
    pts = np.concatenate([np.c_[xy, np.full(len(xy), 0.5 * d * 0.999 + k * spacing)] for k in range(layers)])
    return pts[:n], D, layers * spacing + 0.05


def field_bytes(obj) -> int:
    """Bytes of the Taichi fields held as attributes of ``obj``."""
    import taichi as ti
    total = 0
    seen = set()   # aliases (template placeholders) counted once
    for v in vars(obj).values():
        if isinstance(v, (ti.ScalarField, ti.MatrixField)) and id(v) not in seen:
            seen.add(id(v))
            comps = 1 if isinstance(v, ti.ScalarField) else v.n * v.m
            size = 8 if v.dtype in (ti.f64, ti.i64, ti.u64) else 4
            total += int(np.prod(v.shape)) * comps * size
    return total


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grains", type=int, default=20000)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds (best is reported)")
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--precision", default="f64")
    a = ap.parse_args(argv)
    from taichi_silo import runtime
    info = runtime.init(a.arch, a.precision)
    from taichi_silo.engine import Engine
    from taichi_silo.model import Model
    from taichi_silo.scene import parse_scene
    d = 0.004
    x, D, H = lattice(a.grains, d, 0.995 * d)
    n = len(x)
    engines = []
    t_all = time.perf_counter()
    for label, law, fx in COMBOS:
        effects = "\n".join(f"{k} = {str(v).lower()}" for k, v in fx.items())
        scene = parse_scene(SCENE.format(D=D, H=H, n=n, law=law, effects=effects), "bench.toml")
        eng = Engine(Model.from_scene(scene))
        eng.set_state(x, np.zeros_like(x))
        eng.set_active_height(H)
        t0 = time.perf_counter()
        eng.step(n, 1e-5, 20)
        eng.diagnostics(n)
        engines.append((label, eng, time.perf_counter() - t0))
    # interleaved rounds, best of each: the machine is shared, so one slow round does not decide a row
    best = [math.inf] * len(engines)
    for _ in range(a.rounds):
        for k, (_, eng, _) in enumerate(engines):
            t0 = time.perf_counter()
            eng.step(n, 1e-5, a.steps)
            eng.diagnostics(n)              # synchronises
            best[k] = min(best[k], time.perf_counter() - t0)
    rows = [(label, a.steps / el, el / a.steps / n * 1e9, field_bytes(eng) / n, field_bytes(eng.grid) / n, tc)
            for (label, eng, tc), el in zip(engines, best)]
    base = rows[0][1]
    print(f"{n} grains (4 mm, D = {D * 1e3:.0f} mm, {info.arch} {info.precision}, "
          f"{info.cpu_threads} threads), best of {a.rounds} interleaved rounds of {a.steps} steps each; whole run {time.perf_counter() - t_all:.0f} s")
    print()
    print("| effects | steps/s | ns / grain-step | time vs minimal | engine bytes / grain | grid bytes / grain |"
          " warm-up s |")
    print("|---|---|---|---|---|---|---|")
    for label, sps, ns, b, gb, tc in rows:
        print(f"| {label} | {sps:.1f} | {ns:.0f} | {base / sps:.2f}x | {b:.0f} | {gb:.0f} | {tc:.1f} |")


if __name__ == "__main__":
    main()
