"""Where poured grains start: random, non-overlapping positions in the tube's cross-section.

Contract: ``batch_positions(rng, tube_diameter, d_max, count, z_low)`` returns ``count`` centres (an (n, 3)
array) on a square lattice of spacing 1.1 * d_max, jittered by up to 0.04 * d_max, filled layer by layer
upward from ``z_low`` (the lowest centre), each layer a random subset of the sites that keep a grain of
diameter d_max clear of the wall.  Grains of diameter <= d_max placed this way never overlap each other or
the wall.  Pure numpy (host side): it runs once per batch, not per step.
"""
from __future__ import annotations

import numpy as np

SPACING = 1.1
JITTER = 0.04


def lattice_sites(tube_diameter: float, d_max: float) -> np.ndarray:
    """(k, 2) lattice sites whose grains stay clear of the wall even after the jitter."""
    s = SPACING * d_max
    r_ok = 0.5 * tube_diameter - 0.5 * d_max - 2 * JITTER * d_max
    if r_ok < 0:
        return np.zeros((0, 2))
    n = int(np.floor(r_ok / s))
    best = np.zeros((0, 2))
    for off in (0.0, 0.5):  # a lattice through the axis, and one offset by half a cell: keep the larger
        g = (np.arange(-n - 1, n + 2) + off) * s
        xx, yy = np.meshgrid(g, g, indexing="ij")
        pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= r_ok]
        if len(pts) > len(best):
            best = pts
    return best


def batch_positions(rng: np.random.Generator, tube_diameter: float, d_max: float, count: int,
                    z_low: float) -> np.ndarray:
    sites = lattice_sites(tube_diameter, d_max)
    if len(sites) == 0:
        raise ValueError(f"a grain of diameter {d_max} m does not fit in a tube of diameter {tube_diameter} m")
    out = []
    layer = 0
    while sum(len(o) for o in out) < count:
        need = count - sum(len(o) for o in out)
        take = rng.permutation(len(sites))[:min(need, len(sites))]
        xy = sites[take] + rng.uniform(-JITTER, JITTER, (len(take), 2)) * d_max
        z = z_low + layer * SPACING * d_max + rng.uniform(-JITTER, JITTER, len(take)) * d_max
        out.append(np.column_stack([xy, z]))
        layer += 1
    return np.concatenate(out)[:count]


def layers_needed(tube_diameter: float, d_max: float, count: int) -> int:
    return int(np.ceil(count / max(1, len(lattice_sites(tube_diameter, d_max)))))
