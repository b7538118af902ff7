"""Guards: refuse a time step that cannot be stable, and stop a run that goes wrong, loudly.

Contract
- ``timestep_report(model, dt)`` gives the numbers a user needs to choose dt for the linear spring-dashpot
  (PHYSICS.md section 4): the single-contact limit 2 / omega_0 with omega_0 = sqrt(k_n / m_eff), the packing
  bound 2 / sqrt(2 Z k_n / m) with Z = 12 (the highest frequency of a packing of the smallest grains), the
  contact time t_c and the resolution t_c / dt.  ``dt_stable`` is the packing bound: a dt above it is
  refused (``StepTooLarge``); fewer than ``MIN_RESOLUTION`` steps per contact is a warning.
- ``check_state(run, diag)`` is called every ``fill.check_every`` steps with the engine's diagnostics and
  raises ``UnstableRun`` with one message saying what happened, where (grain, step, time) and what to change:
  non-finite state, an overlap above ``MAX_OVERLAP`` of a radius, grains outside the tube, a full history
  slot table, or kinetic plus potential energy above what the poured grains brought in.
"""
from __future__ import annotations

import math

Z_PACKING = 12
MIN_RESOLUTION = 20
MAX_OVERLAP = 0.35        # of the grain radius
ENERGY_SLACK = 0.05       # allowed rise of E_kin + E_pot above its value at the last pour, relative


class UnstableRun(RuntimeError):
    """A run stopped by a guard; the message says what, where and what to change."""


class StepTooLarge(ValueError):
    pass


def timestep_report(model, dt: float) -> dict:
    st = model.stiffest()
    m, k = st["mass"], max(st["k_wall"], st["k_pair"])
    omega_single = max(math.sqrt(st["k_pair"] / st["m_pair"]), math.sqrt(st["k_wall"] / m))
    dt_single = 2.0 / omega_single
    dt_packing = 2.0 / math.sqrt(2 * Z_PACKING * k / m)
    t_c = min(st["t_c_pair"], st["t_c_wall"])
    return {"dt": dt, "dt_single_contact": dt_single, "dt_stable": dt_packing, "t_contact": t_c,
            "resolution": t_c / dt, "k_n_max": k, "m_min": m,
            "stable": dt <= dt_packing, "resolved": t_c / dt >= MIN_RESOLUTION}


def check_timestep(model, dt: float, where: str) -> list[str]:
    """Raise StepTooLarge for an unstable dt; return warnings for a poorly resolved one."""
    r = timestep_report(model, dt)
    if not r["stable"]:
        raise StepTooLarge(
            f"{where}: [time] dt = {dt:g}: above the stability limit {r['dt_stable']:.3g} s of the stiffest "
            f"contact (k_n = {r['k_n_max']:.4g} N/m, m = {r['m_min']:.3g} kg, packing bound 2/sqrt(2 Z k/m), "
            f"Z = {Z_PACKING}); use dt <= {r['dt_stable']:.3g} s")
    warns = []
    if not r["resolved"]:
        warns.append(f"{where}: [time] dt = {dt:g}: a contact lasts {r['t_contact']:.3g} s = "
                     f"{r['resolution']:.1f} steps (fewer than {MIN_RESOLUTION}); results may depend on dt; "
                     f"dt <= {r['t_contact'] / MIN_RESOLUTION:.3g} s resolves it")
    return warns


def check_state(run, diag: dict):
    where = f"at step {run.step_count}, t = {run.sim_time:.4f} s"
    dt = run.dt
    if diag["nonfinite"]:
        raise UnstableRun(f"unstable: non-finite position or velocity of grain {diag['nonfinite_grain']} "
                          f"({diag['nonfinite']} grains) {where}; reduce [time] dt = {dt:g} or soften the "
                          f"contacts (python -m taichi_silo check SCENE prints the limit)")
    if diag["max_overlap_ratio"] > MAX_OVERLAP:
        raise UnstableRun(f"unstable: grain {diag['max_overlap_grain']} overlaps a neighbour or wall by "
                          f"{diag['max_overlap_ratio']:.2f} of its radius (limit {MAX_OVERLAP}) {where}; "
                          f"the contacts are too soft for the load or dt = {dt:g} is too large: raise "
                          f"youngs_modulus / k_n or lower dt")
    if diag["outside"]:
        raise UnstableRun(f"unstable: grain {diag['outside_grain']} ({diag['outside']} grains) left the tube "
                          f"{where}; reduce [time] dt = {dt:g}, the pour speed, or make the tube taller")
    if diag["slot_overflow"]:
        raise UnstableRun(f"unstable: a grain has more than {run.engine.slots} simultaneous contacts {where} "
                          f"(tangential-history slots full); this needs very large overlaps or a wide size "
                          f"ratio: lower dt or stiffen the contacts")
    e = diag["e_kin"] + diag["e_pot"]
    ref = getattr(run, "energy_ref", None)
    if ref is not None and e > ref * (1 + ENERGY_SLACK):
        raise UnstableRun(f"unstable: kinetic + potential energy grew from {ref:.4g} J to {e:.4g} J without a "
                          f"source {where}; reduce [time] dt = {dt:g}")
