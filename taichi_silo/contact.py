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
- ``rolling_torque``: elastic-plastic spring-dashpot rolling resistance (Ai et al. 2011, type C): a rolling
  spring k_r = k_t R*^2 on the accumulated relative rolling angle (history per contact, rotated into the
  tangent plane like the tangential spring), a dashpot at damping ratio ETA_R on the relative rolling spin
  (w_i - w_j without its twist part along n), and the plastic limit |M_r| <= mu_r R* F_n.  Rolling, the torque
  is the constant mu_r R* F_n; at rest the spring holds the torque the packing needs (up to the limit), so a
  packing comes to rest instead of chattering as a per-contact constant torque does (docs/stability.md).
"""
import taichi as ti

SQRT_5_6 = 0.9128709291752769
ETA_R = 0.3      # damping ratio of the rolling spring-dashpot (Ai et al. 2011 use 0.3)


@ti.func
def _tangential(n, v_c, v_n, f_n, s, k_t, eta_t, mu, dt):
    v_t = v_c - v_n * n
    # rotate the stored displacement into the current tangent plane, keeping its length (one square root of
    # the ratio of squared lengths instead of two norms)
    s_p = s - s.dot(n) * n
    sp2 = s_p.dot(s_p)
    # selects, not branches (the same values): the lane loop of pass 1 (engine.py) needs straight-line code
    s_p = ti.select(sp2 > 0.0, s_p * ti.sqrt(s.dot(s) / sp2), s_p)
    s_new = s_p + v_t * dt
    f_t = -k_t * s_new - eta_t * v_t
    # Coulomb limit, compared in squares
    ft2 = f_t.dot(f_t)
    f_max = mu * ti.abs(f_n)
    slip = ft2 > f_max * f_max
    f_c = f_t * (f_max / ti.sqrt(ft2))
    s_c = (f_c + eta_t * v_t) * (-1.0 / k_t)
    return ti.select(slip, f_c, f_t), ti.select(slip, s_c, s_new)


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
def rolling_torque(n, w_rel, theta, f_n, mu_r, r_eff, k_t, inv_i_roll, dt):
    """Elastic-plastic spring-dashpot rolling resistance (Ai, Chen, Rotter & Ooi 2011, type C, damping off at
    full mobilisation).

    ``w_rel``: w_i - w_j (a wall: w_i); its twist part along ``n`` is removed, giving w_r.  ``theta``: the
    stored rolling angle of the contact (history, like the tangential spring), rotated into the current
    tangent plane keeping its length, then incremented by w_r dt.  Spring torque M_k = -k_r theta with
    k_r = k_t R*^2, capped at |M_k| <= mu_r R* F_n (at the cap theta is shortened to |theta| = M_max / k_r:
    plastic rolling); dashpot M_d = -c_r w_r, c_r = 2 ETA_R sqrt(k_r I_r) with Ai's rolling inertia
    1/I_r = ``inv_i_roll`` = 1/(I_i + m_i r_i^2) + 1/(I_j + m_j r_j^2) (a wall: the grain's term only), only while
    the spring is below its cap.  Returns (M_k + M_d on grain i, new theta); the partner receives the opposite
    torque (every input changes sign or is symmetric in i and j)."""
    w_r = w_rel - w_rel.dot(n) * n
    th_len = theta.norm()
    th_p = theta - theta.dot(n) * n
    tp_len = th_p.norm()
    if tp_len > 0.0:
        th_p *= th_len / tp_len
    th_new = th_p + w_r * dt
    k_r = k_t * r_eff * r_eff
    m_max = mu_r * r_eff * ti.max(f_n, 0.0)
    torque = -k_r * th_new
    m_len = torque.norm()
    if m_len > m_max:       # full mobilisation: constant torque, no dashpot
        torque *= m_max / m_len
        th_new = -torque / k_r
    else:
        torque -= 2.0 * ETA_R * ti.sqrt(k_r / inv_i_roll) * w_r
    return torque, th_new
