"""Diagnostics of a settled column that the Janssen assumptions rest on (PHYSICS.md sections 2, 5.8; issue 8).

Contract: ``column_diagnostics(engine, model, n, base_z=None)`` reads the engine's state through its accessors
and fields (positions, velocities, spins, the side wall's tangential springs, the wall and base force sums)
and returns a dict; it never changes the state and never launches a step.

1. Friction mobilisation at the side wall.  For every grain touching the wall, the wall contact force is
   recomputed here in numpy (f64) from the same law as the engine (``[contact] law``: linear spring-dashpot or
   Hertz-Mindlin; Cundall-Strack tangential spring rotated into the tangent plane, incremented by v_t dt and
   truncated at mu_w F_n).  It is the force the engine will exert at its next step, evaluated from the current
   state and stored spring; for a settled column that is the force now.  A contact is *at the Coulomb limit*
   when |F_t| >= ``COULOMB_FRACTION`` mu_w F_n (the truncation leaves |F_t| = mu_w F_n exactly, to round-off);
   its *mobilisation* is |F_t| / (mu_w F_n).  Both are binned by height above the base (``profile``).
   Janssen assumes every wall contact at the limit with friction pointing up.
2. The force balance: weight = base force + vertical wall friction + residual, the residual being the
   inertia sum m a_z (grain-grain forces cancel pairwise).  Reported in N and as a fraction of the weight, with
   the bound a settled column must satisfy: every normal mode of the packing has omega <= omega_max (the
   packing bound of guards.py), so |sum m a_z| <= omega_max sum m |v| <= omega_max sqrt(2 M E_kin)
   (Cauchy-Schwarz).
"""
from __future__ import annotations

import math

import numpy as np

COULOMB_FRACTION = 0.99
SQRT_5_6 = math.sqrt(5.0 / 6.0)
LEVEL_KEYS = ("level", "grains", "fraction_at_coulomb", "mean_mobilisation", "base_share", "wall_share",
              "residual_over_weight")
PROFILE_COLUMNS = ("bin", "z_lo_m", "z_hi_m", "depth_mid_m", "wall_contacts", "at_coulomb",
                   "fraction_at_coulomb", "mean_mobilisation", "upward_fraction", "wall_friction_z_n",
                   "wall_normal_n")


def _f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def wall_contact_forces(engine, model, n: int, dt: float) -> dict:
    """The side wall's force on every grain touching it, recomputed in numpy from the engine's state.

    Returns arrays over the touching grains: ``index``, ``z`` (centre height), ``f_n`` (normal force, N,
    >= 0 unless an attraction cap lets it pull), ``f_t`` ((k, 3) tangential force), ``mu`` (the wall friction
    coefficient) and ``force`` ((k, 3) total force on the grain)."""
    x = _f64(engine.positions(n))
    v = _f64(engine.velocities(n))
    w = _f64(engine.spins(n))
    r = _f64(model.radius[:n])
    m = _f64(model.mass[:n])
    big_r = float(model.tube_radius)
    rho = np.hypot(x[:, 0], x[:, 1])
    delta = r + rho - big_r
    idx = np.nonzero((delta > 0.0) & (rho > 0.0))[0]
    x, v, w, r, m, rho, delta = x[idx], v[idx], w[idx], r[idx], m[idx], rho[idx], delta[idx]
    nrm = np.column_stack([-x[:, 0] / rho, -x[:, 1] / rho, np.zeros(len(idx))])
    v_c = v - r[:, None] * np.cross(w, nrm) if engine.rotation else v
    v_n = (v_c * nrm).sum(1)
    pair = model.pairs["grain_wall"]
    zeta = pair.zeta
    if model.scene.contact.law == "hertz":
        es, gs = model.e_star["grain_wall"], model.g_star["grain_wall"]
        root = np.sqrt(r * delta)
        s_n = 2.0 * es * root
        f_n = 4.0 / 3.0 * es * root * delta - 2.0 * SQRT_5_6 * zeta * np.sqrt(s_n * m) * v_n
        k_t = 8.0 * gs * root
        eta_t = 2.0 * SQRT_5_6 * zeta * np.sqrt(k_t * m)
    else:
        k_n = model.kn_a * 2.0 * r + model.kn_b
        eta_n = 2.0 * zeta * np.sqrt(m * k_n)
        f_n = k_n * delta - eta_n * v_n
        k_t = model.kt_ratio * k_n
        eta_t = model.etat_ratio * eta_n
    cap = model.scene.effects.attraction_cap
    f_n = np.maximum(f_n, -cap if cap > 0 else 0.0)
    mu = pair.friction
    f_t = np.zeros_like(x)
    if getattr(engine, "wall_friction", False):
        s = _f64(engine.grain_field("spring_wall", n))[idx]
        s_len = np.linalg.norm(s, axis=1)
        s_p = s - (s * nrm).sum(1)[:, None] * nrm
        sp_len = np.linalg.norm(s_p, axis=1)
        scale = np.divide(s_len, sp_len, out=np.ones_like(s_len), where=sp_len > 0)
        s_p *= scale[:, None]
        v_t = v_c - v_n[:, None] * nrm
        s_new = s_p + v_t * dt
        f_t = -k_t[:, None] * s_new - eta_t[:, None] * v_t
        ft_len = np.linalg.norm(f_t, axis=1)
        f_max = mu * np.abs(f_n)
        over = (ft_len > f_max) & (ft_len > 0)
        f_t[over] *= (f_max[over] / ft_len[over])[:, None]
    return {"index": idx, "z": x[:, 2], "f_n": f_n, "f_t": f_t, "mu": mu,
            "force": f_n[:, None] * nrm + f_t}


def mobilisation(f_n, f_t, mu):
    """|F_t| / (mu F_n) per contact (nan where mu F_n = 0) and whether it is at the Coulomb limit."""
    ft = np.linalg.norm(np.atleast_2d(f_t), axis=1)
    lim = mu * np.abs(np.atleast_1d(f_n))
    ratio = np.divide(ft, lim, out=np.full(ft.shape, np.nan), where=lim > 0)
    at = np.zeros(ft.shape, bool) if mu <= 0 else (lim > 0) & (ft >= COULOMB_FRACTION * lim)
    return ratio, at


def column_diagnostics(engine, model, n: int, base_z: float | None = None, dt: float | None = None,
                       bin_height: float | None = None) -> dict:
    """Mobilisation profile and force balance of the first ``n`` grains (see the module docstring)."""
    from .guards import Z_PACKING, packing_rates
    dt = model.scene.time.dt if dt is None else dt
    base_z = model.base_z if base_z is None else base_z
    d_mean = float(model.scene.d_mean)
    g = float(model.gravity)
    m = _f64(model.mass[:n])
    wc = wall_contact_forces(engine, model, n, dt)
    ratio, at = mobilisation(wc["f_n"], wc["f_t"], wc["mu"])
    x = _f64(engine.positions(n))
    top = float((x[:, 2] + _f64(model.radius[:n])).max()) if n else base_z
    height = max(top - base_z, 1e-300)
    bin_h = bin_height or 2.0 * d_mean
    nbins = max(1, int(math.ceil(height / bin_h)))
    zb = wc["z"] - base_z
    b = np.clip((zb // bin_h).astype(int), 0, nbins - 1) if len(zb) else np.zeros(0, int)
    profile = []
    for k in range(nbins):
        sel = b == k
        c = int(sel.sum())
        ft_z = wc["f_t"][sel, 2]
        profile.append({
            "bin": k, "z_lo_m": k * bin_h, "z_hi_m": min((k + 1) * bin_h, height),
            "depth_mid_m": height - min((k + 0.5) * bin_h, height), "wall_contacts": c,
            "at_coulomb": int(at[sel].sum()), "fraction_at_coulomb": float(at[sel].mean()) if c else float("nan"),
            "mean_mobilisation": float(np.nanmean(ratio[sel])) if c and np.any(np.isfinite(ratio[sel]))
            else float("nan"),
            "upward_fraction": float((ft_z > 0).mean()) if c else float("nan"),
            "wall_friction_z_n": float(ft_z.sum()), "wall_normal_n": float(wc["f_n"][sel].sum())})
    weight = float(m.sum()) * g
    out = {"grains": int(n), "fill_height_m": height, "bin_height_m": bin_h, "coulomb_fraction": COULOMB_FRACTION,
           "wall_friction_coefficient": wc["mu"], "wall_contacts": int(len(wc["index"])),
           "at_coulomb": int(at.sum()),
           "fraction_at_coulomb": float(at.mean()) if len(at) else float("nan"),
           "mean_mobilisation": float(np.nanmean(ratio)) if np.any(np.isfinite(ratio)) else float("nan"),
           "wall_friction_z_numpy_n": float(wc["f_t"][:, 2].sum()), "weight_n": weight, "profile": profile}
    if getattr(engine, "sensors", False):
        base, wall = engine.wall_forces(n)
        v = _f64(engine.velocities(n))
        e_kin = 0.5 * float((m * (v * v).sum(1)).sum())
        w2, _ = packing_rates(model, Z_PACKING)
        residual = base + wall - weight
        bound = math.sqrt(w2) * math.sqrt(2.0 * float(m.sum()) * e_kin)
        out.update({"base_force_n": base, "wall_friction_z_n": wall, "residual_n": residual,
                    "residual_over_weight": residual / weight if weight > 0 else float("nan"),
                    "base_share": base / weight if weight > 0 else float("nan"),
                    "wall_share": wall / weight if weight > 0 else float("nan"),
                    "e_kin_j": e_kin, "residual_bound_n": bound,
                    "omega_max": math.sqrt(w2)})
    return out


def profile_csv(diag: dict) -> str:
    """The mobilisation profile as CSV text (one row per height bin, PROFILE_COLUMNS)."""
    lines = [",".join(PROFILE_COLUMNS)]
    for row in diag.get("profile", []):
        lines.append(",".join(repr(row[c]) if isinstance(row[c], float) else str(row[c]) for c in PROFILE_COLUMNS))
    return "\n".join(lines) + "\n"
