"""Quality presets for ``python -m taichi_silo scene --quality fast|balanced|accurate`` (docs/accuracy.md).

Contract
- ``PRESETS`` is the one table of preset numbers; the CLI and the accuracy study (taichi_silo/study/accuracy.py)
  both read it, so the measured table in docs/accuracy.md is measured on exactly what ``--quality`` runs.
- ``balanced`` is the scene as written.  ``fast`` and ``accurate`` are scene overrides relative to it, applied
  through the same ``--set`` mechanism (``load_scene(path, overrides)``), so the summary's provenance holds the
  effective scene with every preset value:

  * ``time.dt``: a fraction of the packing stability limit ``dt_stable`` (guards.timestep_report), rounded down
    to three digits; fast never runs a smaller step than the scene, accurate never a larger one.
  * ``fill.settle_ratio`` (E_kin / E_pot at which a batch counts as settled) and ``fill.average_window`` (the
    base-force averaging window): multiplied by a factor.

- ``preset_overrides(scene, name, seed)`` returns those overrides as ``{"time.dt": ..., ...}``; keys the user
  set explicitly are left to the user (an explicit ``--set time.dt=...`` wins over the preset's dt).
- Precision is not part of a preset: f32 saves 5-10 % on the CPU (../shared/PRACTICE.md) and the study measures
  its error separately.
"""
from __future__ import annotations

import math

NAMES = ("fast", "balanced", "accurate")
DEFAULT = "balanced"

# dt_fraction: dt = fraction * dt_stable (None: the scene's dt); the factors multiply the scene's values.
PRESETS = {
    "fast": {"dt_fraction": 0.75, "settle_ratio_factor": 10.0, "average_window_factor": 0.5},
    "balanced": {"dt_fraction": None, "settle_ratio_factor": 1.0, "average_window_factor": 1.0},
    "accurate": {"dt_fraction": 0.05, "settle_ratio_factor": 0.1, "average_window_factor": 2.0},
}

# What --help says of each preset, measured by `python -m taichi_silo study accuracy` (docs/accuracy.md): time
# relative to balanced, M_a per fill level against accurate (rms; seed spread), the collision check's error.
MEASURED = {
    "fast": "dt 0.75 x the stability limit, settle_ratio x10, averaging window x0.5; soybean_50mm, 8 seeds: 0.29x "
            "the steps of balanced, M_sat -2.2 +- 2.1 %; the 4 mm scene's earlier protocol, 4 seeds: 0.14-0.15x the "
            "steps, M_sat +4 % (within the seed spread); collision restitution error 6-9 %",
    "balanced": "the scene as written (default); soybean_50mm: 2.2 % collision error, M_sat seed spread 2.9 % over "
                "8 seeds",
    "accurate": "dt 0.05 x the limit, settle_ratio x0.1, window x2: collision error 0.1-0.4 %; soybean_50mm, 4 "
                "seeds: 7.7x the steps of balanced, M_sat +0.3 +- 4.2 %; halving dt from it moves M_sat -3.5 % "
                "(z -0.7), less than its standard error",
}


def floor_sig(x: float, digits: int = 3) -> float:
    """x rounded down to ``digits`` significant digits, so a dt derived from the limit stays below it."""
    if not (x > 0 and math.isfinite(x)):
        return x
    e = math.floor(math.log10(x)) - digits + 1
    return float(f"{math.floor(x / 10.0 ** e * (1 + 1e-12)) * 10.0 ** e:.{digits}g}")


def dt_stable(scene, seed: int = 0) -> float:
    """The packing stability limit of a scene (guards.timestep_report)."""
    from .guards import timestep_report
    from .model import Model
    return timestep_report(Model.from_scene(scene, seed), scene.time.dt)["dt_stable"]


def dt_at_fraction(scene, fraction: float, seed: int = 0) -> float:
    return floor_sig(fraction * dt_stable(scene, seed))


def preset_overrides(scene, name: str, seed: int = 0, explicit=()) -> dict:
    """Overrides that turn ``scene`` (already carrying the user's own ``--set`` values) into preset ``name``.

    ``explicit``: dotted keys the user set; the preset leaves them alone."""
    if name not in PRESETS:
        raise ValueError(f"--quality {name!r}: allowed {', '.join(NAMES)}")
    p = PRESETS[name]
    out = {}
    if p["dt_fraction"] is not None:
        dt = dt_at_fraction(scene, p["dt_fraction"], seed)
        dt = max(dt, scene.time.dt) if name == "fast" else min(dt, scene.time.dt)
        out["time.dt"] = dt
    if p["settle_ratio_factor"] != 1.0:
        out["fill.settle_ratio"] = float(f"{scene.fill.settle_ratio * p['settle_ratio_factor']:.6g}")
    if p["average_window_factor"] != 1.0:
        out["fill.average_window"] = float(f"{scene.fill.average_window * p['average_window_factor']:.6g}")
    return {k: v for k, v in out.items() if k not in set(explicit)}


def help_text() -> str:
    """The presets for ``--help`` (argparse formats help with %, so a literal % is doubled)."""
    return " | ".join(f"{n}: {MEASURED[n]}" for n in NAMES).replace("%", "%%")
