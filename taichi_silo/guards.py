"""Guards: refuse a time step that cannot be stable, and stop a run that goes wrong, loudly.

Contract
- ``timestep_report(model, dt)`` gives the numbers a user needs to choose dt for the linear spring-dashpot
  integrated with semi-implicit Euler (PHYSICS.md sections 3-4; derivations in docs/stability.md):

  * ``dt_single_contact``: the exact limit of one isolated contact.  For the damped oscillator
    x'' = -omega_0^2 x - 2 zeta omega_0 x' with an explicit dashpot, semi-implicit Euler is stable iff
    omega_0 dt <= 2 (sqrt(1 + zeta^2) - zeta); at zeta = 0 this is the familiar 2 / omega_0.  Above it a
    contact gains energy every step (a bounce comes back faster than it came in).
  * ``dt_stable``: the limit used to refuse a time step, for a packing.  Each normal mode of a packing is a
    damped oscillator with omega^2 and damping rate gamma = 2 zeta_mode omega bounded by row sums over the
    contacts of one grain (Gershgorin on M^-1/2 K M^-1/2 and M^-1/2 C M^-1/2, each contact term taken for the
    stiffest pair of sizes present); the mode is stable iff dt^2 omega^2 + 2 dt gamma <= 4, so
    dt_stable = (sqrt(gamma^2 + 4 omega^2) - gamma) / omega^2.  The number of contacts that enter the row sum
    is ``Z_PACKING`` = 6 for the smallest grain (scaled by the cap area for larger grains).  The strict bound
    (every grain with the kissing number Z = 12 of contacts, PHYSICS.md section 4) is ``dt_bound``: it is
    reached by no real packing (the densest packing, FCC, has its highest mode at omega^2 = 4 omega_0^2, i.e.
    Z_eff = 4; poured packings measured Z_eff = 4.4-4.8, see docs/stability.md) and would refuse
    dt = t_c / 20 for e <= 0.2, so it is reported, not enforced.
  * ``t_contact`` and ``resolution`` = t_c / dt of the shortest contact; fewer than ``MIN_RESOLUTION`` steps
    per contact is a warning, not an error.

  Every contact type is considered (grain-grain for the sizes present, grain-wall, grain-base), each with its
  own stiffness, effective mass and damping ratio: with a size ratio above about 2.8 the stiffest contact is
  the smallest grain against the largest, not two smallest grains.
- ``check_timestep(model, dt, where)`` raises ``StepTooLarge`` above ``dt_stable`` (the message gives dt, the
  limit and the largest safe dt, rounded down) and returns warnings for a poorly resolved contact.
- ``check_state(run, diag)`` is called every ``fill.check_every`` steps with the engine's diagnostics and
  raises ``UnstableRun`` with one message saying what happened, where (grain, step, time) and what to change:
  non-finite state; kinetic plus potential energy above what the poured grains brought in (gravity converts
  one into the other, the dashpots and friction only remove energy, elastic energy stored in contacts is not
  counted: so E_kin + E_pot can only fall after a pour); an overlap above ``MAX_OVERLAP`` of a radius; grains
  outside the tube; a full history-slot table.
"""
from __future__ import annotations

import math

import numpy as np

Z_PACKING = 6             # contacts of the smallest grain entering the packing bound (see the docstring)
Z_KISSING = 12            # the strict bound: the kissing number of equal spheres
MIN_RESOLUTION = 20
MAX_OVERLAP = 0.35        # of the grain radius
ENERGY_SLACK = 0.05       # allowed rise of E_kin + E_pot above its value at the last pour, relative
SIZE_SAMPLES = 17         # grain sizes (quantiles of the drawn diameters) paired in the contact scan


class UnstableRun(RuntimeError):
    """A run stopped by a guard; the message says what, where and what to change."""


class StepTooLarge(ValueError):
    """A time step above the stability limit; the message gives dt, the limit and the largest safe dt."""


def damped_step_limit(omega: float, gamma: float) -> float:
    """Largest dt for which semi-implicit Euler keeps x'' = -omega^2 x - gamma x' bounded.

    With a = omega dt the amplification matrix has trace 2 - a^2 - gamma dt and determinant 1 - gamma dt;
    its eigenvalues stay in the unit disc iff dt^2 omega^2 + 2 dt gamma <= 4 (and gamma dt <= 2, implied).
    """
    if omega <= 0:
        return 2.0 / gamma if gamma > 0 else math.inf
    return (math.sqrt(gamma * gamma + 4 * omega * omega) - gamma) / (omega * omega)


def contact_time(omega0: float, zeta: float) -> float:
    """Duration of a linear spring-dashpot contact, t_c = pi / (omega_0 sqrt(1 - zeta^2))."""
    return math.pi / (omega0 * math.sqrt(1.0 - zeta * zeta))


def _cap_contacts(r: float, r_min: float) -> float:
    """Upper bound on the neighbours of radius >= r_min that touch a sphere of radius r (cap area)."""
    s = r_min / (r + r_min)
    return 2.0 / (1.0 - math.sqrt(1.0 - s * s))


def _floor_sig(x: float, digits: int = 3) -> float:
    """x rounded down to ``digits`` significant digits (a suggested dt must not round up past the limit)."""
    if not (x > 0 and math.isfinite(x)):
        return x
    e = math.floor(math.log10(x)) - digits + 1
    return float(f"{math.floor(x / 10.0 ** e * (1 + 1e-12)) * 10.0 ** e:.{digits}g}")


def _size_samples(model):
    """(radius, mass) of a few grains spanning the drawn sizes: min, quantiles, max."""
    r = np.asarray(model.radius, float)
    m = np.asarray(model.mass, float)
    order = np.argsort(r, kind="stable")
    idx = np.unique(np.round(np.linspace(0, len(r) - 1, min(SIZE_SAMPLES, len(r)))).astype(int))
    return [(float(r[order[k]]), float(m[order[k]])) for k in idx]


def contact_table(model) -> list[dict]:
    """Every contact type of the scene: label, k_n, m_eff, zeta, omega_0, t_c and the single-contact limit."""
    zeta = {name: p.zeta for name, p in model.pairs.items()}
    sizes = _size_samples(model)
    rows = []

    def add(label, k, m_eff, z, r_i, m_i, m_j):
        w0 = math.sqrt(k / m_eff)
        rows.append({"contact": label, "k_n": k, "m_eff": m_eff, "zeta": z, "omega0": w0,
                     "t_c": contact_time(w0, z), "dt_limit": damped_step_limit(w0, 2 * z * w0),
                     "r_i": r_i, "m_i": m_i, "m_j": m_j})

    for a, (ra, ma) in enumerate(sizes):
        for rb, mb in sizes[a:]:
            add(f"grain-grain (d = {2e3 * ra:.3g} mm and {2e3 * rb:.3g} mm)", model.k_n(ra + rb),
                ma * mb / (ma + mb), zeta["grain_grain"], ra, ma, mb)
        k_w = model.k_n(2 * ra)
        add(f"grain-wall (d = {2e3 * ra:.3g} mm)", k_w, ma, zeta["grain_wall"], ra, ma, math.inf)
        add(f"grain-base (d = {2e3 * ra:.3g} mm)", k_w, ma, zeta["grain_base"], ra, ma, math.inf)
    return rows


def packing_rates(model, z_small: float) -> tuple[float, float]:
    """Bounds (omega_max^2, gamma_max) on the normal modes of a packing with ``z_small`` contacts on the
    smallest grain (a larger grain: scaled by how many more neighbours fit around it, the cap-area bound).

    Row sum of grain i (Gershgorin): each contact adds k (1/m_i + 1/sqrt(m_i m_j)) to omega^2 and
    eta (1/m_i + 1/sqrt(m_i m_j)) to gamma (a wall: m_j infinite); every contact is given the largest term
    over the partners present.
    """
    zeta = {name: p.zeta for name, p in model.pairs.items()}
    sizes = _size_samples(model)
    r_min = sizes[0][0]
    cap0 = _cap_contacts(r_min, r_min)
    w2_max = gamma_max = 0.0
    for r_i, m_i in sizes:
        terms = []
        for r_j, m_j in sizes:
            k = model.k_n(r_i + r_j)
            eta = 2 * zeta["grain_grain"] * math.sqrt(m_i * m_j / (m_i + m_j) * k)
            terms.append((k, eta, 1.0 / m_i + 1.0 / math.sqrt(m_i * m_j)))
        k_w = model.k_n(2 * r_i)
        for wall in ("grain_wall", "grain_base"):
            terms.append((k_w, 2 * zeta[wall] * math.sqrt(m_i * k_w), 1.0 / m_i))
        z_i = z_small * _cap_contacts(r_i, r_min) / cap0
        w2_max = max(w2_max, z_i * max(k * w for k, _, w in terms))
        gamma_max = max(gamma_max, z_i * max(eta * w for _, eta, w in terms))
    return w2_max, gamma_max


def timestep_report(model, dt: float) -> dict:
    rows = contact_table(model)
    single = min(rows, key=lambda r: r["dt_limit"])
    shortest = min(rows, key=lambda r: r["t_c"])
    w2, gam = packing_rates(model, Z_PACKING)
    w2_strict, gam_strict = packing_rates(model, Z_KISSING)
    dt_stable = min(damped_step_limit(math.sqrt(w2), gam), single["dt_limit"])
    dt_bound = min(damped_step_limit(math.sqrt(w2_strict), gam_strict), single["dt_limit"])
    t_c = shortest["t_c"]
    return {"dt": dt, "dt_single_contact": single["dt_limit"], "dt_stable": dt_stable,
            "dt_stable_safe": _floor_sig(dt_stable), "dt_bound": dt_bound,
            "dt_stable_undamped": 2.0 / math.sqrt(w2), "z_packing": Z_PACKING,
            "omega_packing": math.sqrt(w2), "gamma_packing": gam,
            "stiffest_contact": single["contact"], "zeta": single["zeta"],
            "t_contact": t_c, "shortest_contact": shortest["contact"], "resolution": t_c / dt,
            "dt_resolved": _floor_sig(t_c / MIN_RESOLUTION),
            "k_n_max": single["k_n"], "m_min": float(np.min(model.mass)), "m_eff": single["m_eff"],
            "stable": dt <= dt_stable, "resolved": t_c / dt >= MIN_RESOLUTION, **hertz_times(model)}


def hertz_times(model) -> dict:
    """For the Hertz-Mindlin law (PHYSICS.md section 4): the Rayleigh step of the smallest grain,
    dt_R = pi R sqrt(rho / G) / (0.1631 nu + 0.8766) with G = E / (2 (1 + nu)) of the grain material, and the
    Hertz contact time t_H = 2.87 (m*^2 / (R* E*^2 v_max))^(1/5) of the shortest contact (two smallest grains
    or the smallest on a wall) at v_max = pour speed + free fall over the tube height (the worst impact).
    LIGGGHTS warns above 0.1 of either.  Empty for the linear law (its keys above are the linear ones)."""
    scene = model.scene
    if scene.contact.law != "hertz":
        return {}
    gm = scene.grain_material
    r = float(np.min(model.radius))
    m = float(np.min(model.mass))
    shear = gm.youngs_modulus / (2 * (1 + gm.poisson_ratio))
    dt_r = math.pi * r * math.sqrt(gm.density / shear) / (0.1631 * gm.poisson_ratio + 0.8766)
    v_max = scene.fill.pour_speed + math.sqrt(2 * model.gravity * scene.silo.height) or 1.0
    t_h = min(2.87 * (m_eff ** 2 / (r_eff * e_s ** 2 * v_max)) ** 0.2
              for m_eff, r_eff, e_s in ((m / 2, r / 2, model.e_star["grain_grain"]),
                                        (m, r, model.e_star["grain_wall"]), (m, r, model.e_star["grain_base"])))
    return {"law": "hertz", "dt_rayleigh": dt_r, "t_hertz": t_h, "v_max_hertz": v_max,
            "hertz_dt_ok": model.scene.time.dt <= 0.1 * min(dt_r, t_h)}


def report_lines(r: dict) -> list[str]:
    """The report as the lines ``python -m taichi_silo check`` can print."""
    hertz = [f"Hertz: Rayleigh step    {r['dt_rayleigh']:.3g} s, Hertz time {r['t_hertz']:.3g} s at "
             f"{r['v_max_hertz']:.3g} m/s (LIGGGHTS: dt <= 0.1 of either) -> "
             f"{'ok' if r['dt'] <= 0.1 * min(r['dt_rayleigh'], r['t_hertz']) else 'WARNING'}"] if "t_hertz" in r else []
    return hertz + [
        f"dt                      {r['dt']:.3g} s",
        f"stability limit         {r['dt_stable']:.3g} s  (packing of Z = {r['z_packing']} contacts per grain, "
        f"dashpots included) -> {'ok' if r['stable'] else 'REFUSED: use dt <= %.3g s' % r['dt_stable_safe']}",
        f"  single contact        {r['dt_single_contact']:.3g} s  ({r['stiffest_contact']}, zeta = "
        f"{r['zeta']:.3f})",
        f"  strict bound (Z = {Z_KISSING})   {r['dt_bound']:.3g} s  (Gershgorin with the kissing number; no real "
        f"packing reaches it)",
        f"contact time t_c        {r['t_contact']:.3g} s = {r['resolution']:.1f} steps (want >= {MIN_RESOLUTION}"
        f"{'' if r['resolved'] else ': dt <= %.3g s' % r['dt_resolved']}) -> "
        f"{'ok' if r['resolved'] else 'WARNING'}",
    ]


def check_timestep(model, dt: float, where: str) -> list[str]:
    """Raise StepTooLarge for an unstable dt; return warnings for a poorly resolved one."""
    r = timestep_report(model, dt)
    if not r["stable"]:
        raise StepTooLarge(
            f"{where}: [time] dt = {dt:g}: above the stability limit {r['dt_stable']:.3g} s of semi-implicit "
            f"Euler for this scene's contacts (a packing of Z = {Z_PACKING} contacts per grain; the stiffest "
            f"single contact, {r['stiffest_contact']}: k_n = {r['k_n_max']:.4g} N/m, m* = {r['m_eff']:.3g} kg, "
            f"zeta = {r['zeta']:.3f}, limit {r['dt_single_contact']:.3g} s); use dt <= {r['dt_stable_safe']:.3g} s "
            f"(python -m taichi_silo check prints the numbers)")
    warns = []
    if not r["resolved"]:
        warns.append(f"{where}: [time] dt = {dt:g}: a contact lasts {r['t_contact']:.3g} s = "
                     f"{r['resolution']:.1f} steps (fewer than {MIN_RESOLUTION}); results may depend on dt; "
                     f"dt <= {r['dt_resolved']:.3g} s resolves it")
    return warns


def check_state(run, diag: dict):
    """Raise UnstableRun if the diagnostics show a run going wrong (see the module docstring)."""
    where = f"at step {run.step_count}, t = {run.sim_time:.4f} s"
    dt = run.dt
    if diag["nonfinite"]:
        raise UnstableRun(f"unstable: non-finite position or velocity of grain {diag['nonfinite_grain']} "
                          f"({diag['nonfinite']} grains) {where}; reduce [time] dt = {dt:g} or soften the "
                          f"contacts (python -m taichi_silo check SCENE prints the limit)")
    e = diag["e_kin"] + diag["e_pot"]
    ref = getattr(run, "energy_ref", None)
    if ref is not None and e > ref * (1 + ENERGY_SLACK) + 1e-300:
        raise UnstableRun(f"unstable: kinetic + potential energy grew from {ref:.4g} J (at the last pour) to "
                          f"{e:.4g} J without a source {where} (fastest grain {diag['v_max']:.3g} m/s); the "
                          f"integration gains energy: reduce [time] dt = {dt:g} (python -m taichi_silo check "
                          f"SCENE prints the limit)")
    if diag["max_overlap_ratio"] > MAX_OVERLAP:
        raise UnstableRun(f"unstable: grain {diag['max_overlap_grain']} overlaps a neighbour or wall by "
                          f"{diag['max_overlap_ratio']:.2f} of its radius (limit {MAX_OVERLAP}) {where}; "
                          f"the contacts are too soft for the load or the impact speed, or dt = {dt:g} is too "
                          f"large: raise youngs_modulus / k_n, lower pour_height / pour_speed, or lower dt")
    if diag["outside"]:
        raise UnstableRun(f"unstable: grain {diag['outside_grain']} ({diag['outside']} grains) left the tube "
                          f"{where}; reduce [time] dt = {dt:g}, the pour speed, or make the tube taller")
    if diag["slot_overflow"]:
        raise UnstableRun(f"unstable: a grain has more than {run.engine.slots} simultaneous contacts {where} "
                          f"(tangential-history slots full, so contacts would lose their history); this needs "
                          f"very large overlaps or a wide size ratio: narrow the size distribution, stiffen the "
                          f"contacts or lower dt")
    if diag.get("neighbour_overflow"):
        raise UnstableRun(f"unstable: a grain has {diag.get('neighbour_needed', '?')} grains within its Verlet "
                          f"cutoff, more than the list holds ({diag.get('neighbour_capacity', '?')}) {where} "
                          f"(contacts would be missed); this needs grains pressed far into each other: stiffen "
                          f"the contacts or lower dt, or lower [contact] neighbour_skin")
