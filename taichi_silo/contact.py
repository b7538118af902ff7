"""Contact laws as small Taichi functions of the pair geometry (PHYSICS.md section 3).

Contract: each law takes the unit normal ``n`` (pointing into grain i), the overlap ``delta > 0``, the
velocity ``v_c`` of i's contact point relative to the partner's, the effective mass (and radius for Hertz),
the pair parameters, the stored tangential displacement ``s`` and ``dt``; it returns (force on i, new
tangential displacement, F_n).  ``friction`` and ``cap`` are compile-time switches (``ti.template()``):
a law without friction generates no tangential code, and without an attraction cap the normal force is
clamped at zero (no attraction) exactly as in the original linear law.

- ``linear_force``: spring-dashpot, F_n = k_n delta - eta_n v_n, eta_n = 2 zeta sqrt(m* k_n); tangential
  k_t = kt_ratio k_n, eta_t = etat_ratio eta_n (LAMMPS gran/hooke/history).
- ``hertz_force``: Hertz-Mindlin with Tsuji damping (LIGGGHTS granular hertz/mindlin):
  S_n = 2 E* sqrt(R* delta), S_t = 8 G* sqrt(R* delta), F_n = (4/3) E* sqrt(R*) delta^(3/2) - gamma_n v_n,
  gamma_n = 2 sqrt(5/6) zeta sqrt(S_n m*), k_t = S_t, gamma_t = 2 sqrt(5/6) zeta sqrt(S_t m*), with
  zeta = -beta = -ln e / sqrt(ln^2 e + pi^2).
- Tangential history (both laws, Cundall-Strack): the stored displacement is rotated into the current
  tangent plane keeping its length, incremented by v_t dt, and rescaled at the Coulomb limit |F_t| = mu F_n.
- ``rolling_torque``: constant-torque rolling resistance |M_r| = mu_r R* F_n opposing the relative rolling
  angular velocity (w_i - w_j without its twist part along n), limited so that one step cannot reverse that
  velocity (so a grain comes to rest instead of chattering).
"""
import taichi as ti

SQRT_5_6 = 0.9128709291752769


@ti.func
def _tangential(n, v_c, v_n, f_n, s, k_t, eta_t, mu, dt):
    v_t = v_c - v_n * n
    # rotate the stored displacement into the current tangent plane, keeping its length
    s_len = s.norm()
    s_p = s - s.dot(n) * n
    sp_len = s_p.norm()
    if sp_len > 0.0:
        s_p *= s_len / sp_len
    s_new = s_p + v_t * dt
    f_t = -k_t * s_new - eta_t * v_t
    ft_len = f_t.norm()
    f_max = mu * ti.abs(f_n)
    if ft_len > f_max:
        if ft_len > 0.0:
            f_t *= f_max / ft_len
        s_new = -(f_t + eta_t * v_t) / k_t
    return f_t, s_new


@ti.func
def _clamp(f_n, cap_value, cap: ti.template()):
    r = 0.0
    if ti.static(cap):
        r = ti.max(f_n, -cap_value)
    else:
        r = ti.max(f_n, 0.0)   # no attraction at the end of contact
    return r


@ti.func
def linear_force(n, delta, v_c, m_eff, k_n, zeta, kt_ratio, etat_ratio, mu, s, dt, cap_value,
                 friction: ti.template(), cap: ti.template()):
    eta_n = 2.0 * zeta * ti.sqrt(m_eff * k_n)
    v_n = v_c.dot(n)
    f_n = _clamp(k_n * delta - eta_n * v_n, cap_value, cap)
    force = f_n * n
    s_new = ti.Vector([0.0, 0.0, 0.0], dt=float)
    if ti.static(friction):
        f_t, s_new = _tangential(n, v_c, v_n, f_n, s, kt_ratio * k_n, etat_ratio * eta_n, mu, dt)
        force += f_t
    return force, s_new, f_n


@ti.func
def hertz_force(n, delta, v_c, m_eff, r_eff, e_star, g_star, zeta, mu, s, dt, cap_value,
                friction: ti.template(), cap: ti.template()):
    root = ti.sqrt(r_eff * delta)
    s_n = 2.0 * e_star * root
    gamma_n = 2.0 * SQRT_5_6 * zeta * ti.sqrt(s_n * m_eff)
    v_n = v_c.dot(n)
    f_n = _clamp(4.0 / 3.0 * e_star * root * delta - gamma_n * v_n, cap_value, cap)
    force = f_n * n
    s_new = ti.Vector([0.0, 0.0, 0.0], dt=float)
    if ti.static(friction):
        s_t = 8.0 * g_star * root
        gamma_t = 2.0 * SQRT_5_6 * zeta * ti.sqrt(s_t * m_eff)
        f_t, s_new = _tangential(n, v_c, v_n, f_n, s, s_t, gamma_t, mu, dt)
        force += f_t
    return force, s_new, f_n


@ti.func
def rolling_torque(n, w_rel, f_n, mu_r, r_eff, inv_inertia_sum, dt):
    """Torque on grain i; the partner receives the opposite torque."""
    w_r = w_rel - w_rel.dot(n) * n
    w_len = w_r.norm()
    torque = ti.Vector([0.0, 0.0, 0.0], dt=float)
    if w_len > 0.0:
        m_max = mu_r * r_eff * ti.max(f_n, 0.0)
        m_stop = w_len / (inv_inertia_sum * dt)
        torque = -ti.min(m_max, m_stop) / w_len * w_r
    return torque
