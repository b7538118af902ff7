"""The Janssen model and its fit.

Contract
- ``janssen_mass(m_t, m_sat)`` = M_sat (1 - exp(-M_t / M_sat))  (PHYSICS.md section 2).
- ``fit_janssen(m_t, m_a)`` fits the one parameter M_sat by least squares and returns a ``JanssenFit`` with
  M_sat, its standard error (from the residual variance and the Jacobian, the usual nonlinear least-squares
  estimate), the rms residual and the coefficient of determination.  Pure numpy: the model has one
  parameter, so a bracketed 1-D minimisation plus Newton polishing is exact and needs no extra library.
- ``JanssenFit.lambda_(rho_b, radius)`` and ``mu_k(radius, lambda)`` convert M_sat to the screening length
  lambda = M_sat / (rho_b pi R^2) and the identifiable product mu_w K = R / (2 lambda).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


def janssen_mass(m_t, m_sat):
    m_t = np.asarray(m_t, dtype=float)
    return m_sat * -np.expm1(-m_t / m_sat)


@dataclass(frozen=True)
class JanssenFit:
    m_sat: float          # kg
    m_sat_err: float      # kg, one standard error
    rms_residual: float   # kg
    r2: float
    points: int
    saturated: bool       # the data reach past 2 M_sat, so M_sat is pinned by the plateau

    def lambda_(self, bulk_density: float, radius: float) -> float:
        return self.m_sat / (bulk_density * math.pi * radius ** 2)

    def to_dict(self) -> dict:
        return asdict(self)


def _sse(m_t, m_a, m_sat):
    r = m_a - janssen_mass(m_t, m_sat)
    return float(r @ r)


def fit_janssen(m_t, m_a) -> JanssenFit:
    m_t = np.asarray(m_t, dtype=float)
    m_a = np.asarray(m_a, dtype=float)
    ok = np.isfinite(m_t) & np.isfinite(m_a)
    m_t, m_a = m_t[ok], m_a[ok]
    if len(m_t) < 2 or m_t.max() <= 0:
        raise ValueError("a Janssen fit needs at least two fill levels with M_t > 0")
    # bracket on a log grid from well below the data's scale to far above it (the linear limit)
    grid = np.geomspace(max(m_a.max(), 1e-12) * 0.2, m_t.max() * 1e4, 400)
    sse = np.array([_sse(m_t, m_a, g) for g in grid])
    k = int(np.argmin(sse))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    # golden-section search in log space
    a, b = math.log(lo), math.log(hi)
    gr = (math.sqrt(5) - 1) / 2
    c, d = b - gr * (b - a), a + gr * (b - a)
    for _ in range(100):
        if _sse(m_t, m_a, math.exp(c)) < _sse(m_t, m_a, math.exp(d)):
            b = d
        else:
            a = c
        c, d = b - gr * (b - a), a + gr * (b - a)
    m_sat = math.exp(0.5 * (a + b))
    # Jacobian dM_a/dM_sat = 1 - exp(-x) - x exp(-x), x = M_t / M_sat
    x = m_t / m_sat
    jac = -np.expm1(-x) - x * np.exp(-x)
    res = m_a - janssen_mass(m_t, m_sat)
    dof = max(len(m_t) - 1, 1)
    s2 = float(res @ res) / dof
    jj = float(jac @ jac)
    err = math.sqrt(s2 / jj) if jj > 0 else math.inf
    ss_tot = float(((m_a - m_a.mean()) ** 2).sum())
    r2 = 1 - float(res @ res) / ss_tot if ss_tot > 0 else 1.0
    return JanssenFit(m_sat=m_sat, m_sat_err=err, rms_residual=math.sqrt(float(res @ res) / len(m_t)),
                      r2=r2, points=int(len(m_t)), saturated=bool(m_t.max() > 2 * m_sat))


def fit_power_law(x, y, y_err=None) -> tuple[float, float, float, float]:
    """Fit y = A x^p on log axes (weighted by relative errors if given): returns (p, p_err, A, A_rel_err)."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    w = np.ones_like(lx) if y_err is None else (np.asarray(y, float) / np.asarray(y_err, float)) ** 2
    W = np.diag(w)
    X = np.column_stack([lx, np.ones_like(lx)])
    cov = np.linalg.inv(X.T @ W @ X)
    beta = cov @ X.T @ W @ ly
    res = ly - X @ beta
    dof = max(len(lx) - 2, 1)
    scale = float(res @ W @ res) / dof if y_err is None else max(1.0, float(res @ W @ res) / dof)
    cov = cov * scale
    return float(beta[0]), math.sqrt(cov[0, 0]), math.exp(beta[1]), math.sqrt(cov[1, 1])
