"""Model: everything constant for one run, derived from a Scene in plain Python.

Contract: ``Model.from_scene(scene, seed)`` resolves materials into per-pair contact parameters (the mixing
rule: a pair value is the geometric mean of the two materials' values unless ``[pairs.*]`` overrides it),
draws every grain's diameter (seeded), and sizes the neighbour grid.  The engine reads these numbers from
Taichi fields, so one compiled kernel serves every scene with the same effects.

Linear spring-dashpot (PHYSICS.md section 3): k_n = a * d_pair + b with d_pair = r_i + r_j (a wall counts as
the grain's own diameter), eta_n = 2 zeta sqrt(m_eff k_n), zeta = -ln e / sqrt(ln^2 e + pi^2),
k_t = k_t_ratio * k_n, eta_t = tangential_damping_ratio * eta_n.

Hertz-Mindlin (PHYSICS.md section 3): per pair, from the two materials' own E and nu (a wall or the base
with its own material), 1/E* = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j and
1/G* = 2 (2 - nu_i)(1 + nu_i)/E_i + 2 (2 - nu_j)(1 + nu_j)/E_j; restitution, friction and rolling friction
follow the mixing rule above (geometric mean, or a [pairs.*] override).

``gravity_dir`` (a unit vector, default (0, 0, -1)) is not a scene key: tests tilt gravity to model an
incline (the engine has a horizontal base plate only).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .schema import Scene, derived_error

G = 9.81
PAIRS = ("grain_grain", "grain_wall", "grain_base")
def neighbour_capacity(size_ratio: float, skin_fraction: float) -> int:
    """Entries per grain of the Verlet list: how many grains of the smallest diameter d_min can have their
    centres within r_i + r_j + skin of a largest grain (d_max), if they fill the ball around those centres at
    the densest packing fraction (0.74): ``0.74 ((R_c + d_min/2) / (d_min/2))^3`` with
    R_c = d_max/2 + d_min/2 + skin, less the grain itself, rounded up to a multiple of 4.  Only grains
    pressed far into each other can exceed it; the engine then raises its overflow flag (a guard stops the
    run), never drops a neighbour silently."""
    r_min = 0.5
    d_max = float(size_ratio)
    r_c = 0.5 * d_max + r_min + skin_fraction * d_max
    cap = int(math.ceil(0.74 * ((r_c + r_min) / r_min) ** 3)) - 1
    return max(8, 4 * int(math.ceil(cap / 4)))


def pairs_per_grain(size_ratio: float, skin_fraction: float) -> int:
    """Pair slots of the half list per grain, on average over all grains (the list is one pool): a quarter of
    ``neighbour_capacity`` (each pair is listed once, and the ball-filling bound counts about twice the
    grains that fit within the cutoff), plus one.  Equal spheres, skin 0.1 d: 7, against at most 6 pairs per
    grain in a crystal (12 neighbours at d, the next at 1.41 d) and 3.5-4 in a random packing."""
    return int(math.ceil(neighbour_capacity(size_ratio, skin_fraction) / 4)) + 1


def zeta_from_restitution(e: float) -> float:
    """Damping ratio of the linear spring-dashpot for restitution e (exact for a contact that may pull)."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(le * le + math.pi * math.pi)


def restitution_from_zeta(zeta: float) -> float:
    return math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta))


def _mix(a: float, b: float) -> float:
    return math.sqrt(a * b)


def e_star(e1: float, nu1: float, e2: float, nu2: float) -> float:
    """Effective Young's modulus of a contact (Hertz)."""
    return 1.0 / ((1 - nu1 * nu1) / e1 + (1 - nu2 * nu2) / e2)


def g_star(e1: float, nu1: float, e2: float, nu2: float) -> float:
    """Effective shear modulus of a contact (Mindlin), as in LIGGGHTS."""
    return 1.0 / (2 * (2 - nu1) * (1 + nu1) / e1 + 2 * (2 - nu2) * (1 + nu2) / e2)


@dataclass(frozen=True)
class PairParams:
    restitution: float
    friction: float
    rolling_friction: float

    @property
    def zeta(self) -> float:
        return zeta_from_restitution(self.restitution)


@dataclass
class Model:
    scene: Scene
    seed: int
    capacity: int
    radius: np.ndarray          # (capacity,) m
    mass: np.ndarray            # (capacity,) kg
    tube_radius: float
    base_z: float
    kn_a: float                 # k_n = kn_a * d_pair + kn_b
    kn_b: float
    kt_ratio: float
    etat_ratio: float
    pairs: dict                 # name -> PairParams
    gravity: float
    cell: tuple                 # grid cell edges (x, y, z), each >= the largest diameter
    dims: tuple                 # (nx, ny, nz)
    origin: tuple               # lower corner of the grid
    e_star: dict = None         # pair name -> E* (Pa), Hertz
    g_star: dict = None         # pair name -> G* (Pa), Hertz
    gravity_dir: tuple = (0.0, 0.0, -1.0)
    skin: float = 0.0           # Verlet skin (m): list cutoff r_i + r_j + skin, rebuilt after skin/2 of motion
    pair_capacity: int = 64     # half-list pair slots of all grains together (capacity x pairs_per_grain)

    @classmethod
    def from_scene(cls, scene: Scene, seed: int = 0) -> "Model":
        n = scene.grain_count
        rng = np.random.default_rng(seed)
        gm = scene.grain_material
        if scene.grains.diameter > 0:
            d = np.full(n, scene.grains.diameter)
        else:
            d = rng.uniform(scene.grains.diameter_min, scene.grains.diameter_max, n)
        radius = 0.5 * d
        mass = gm.density * math.pi / 6 * d ** 3
        c = scene.contact
        if c.stiffness_rule == "E_d":
            kn_a, kn_b = gm.youngs_modulus, 0.0
        elif c.stiffness_rule == "E_r":
            kn_a, kn_b = 0.5 * gm.youngs_modulus, 0.0
        else:
            kn_a, kn_b = 0.0, c.k_n
        wall = scene.materials[scene.silo.wall_material]
        base = scene.materials[scene.silo.base_material or scene.silo.wall_material]
        pairs = {}
        for name, other in zip(PAIRS, (gm, wall, base)):
            ov = getattr(scene.pairs, name)
            pairs[name] = PairParams(
                restitution=ov.restitution if ov.restitution >= 0 else _mix(gm.restitution, other.restitution),
                friction=ov.friction if ov.friction >= 0 else _mix(gm.friction, other.friction),
                rolling_friction=(ov.rolling_friction if ov.rolling_friction >= 0
                                  else _mix(gm.rolling_friction, other.rolling_friction)))
        fx = scene.effects
        for name, on in zip(PAIRS, (fx.grain_friction, fx.wall_friction, fx.base_friction)):
            if not on:   # friction switched off: its coefficient is ignored (rolling friction is kept)
                p = pairs[name]
                pairs[name] = PairParams(p.restitution, 0.0, p.rolling_friction)
        if not fx.rolling_resistance:
            pairs = {k: PairParams(p.restitution, p.friction, 0.0) for k, p in pairs.items()}
        es = {name: e_star(gm.youngs_modulus, gm.poisson_ratio, o.youngs_modulus, o.poisson_ratio)
              for name, o in zip(PAIRS, (gm, wall, base))}
        gs = {name: g_star(gm.youngs_modulus, gm.poisson_ratio, o.youngs_modulus, o.poisson_ratio)
              for name, o in zip(PAIRS, (gm, wall, base))}
        # derived quantities the engine divides by or takes roots of: 0, inf or nan is the scene's one-line error
        if not (np.all(mass > 0) and np.all(np.isfinite(mass))):
            raise derived_error(scene, "grain mass", float(mass[~((mass > 0) & np.isfinite(mass))][0]))
        if not (0 <= kn_a < math.inf and 0 <= kn_b < math.inf and kn_a + kn_b > 0):
            raise derived_error(scene, "normal stiffness k_n", kn_a + kn_b)
        for name in PAIRS:
            for what, v in ((f"effective Young's modulus E* ({name})", es[name]),
                            (f"effective shear modulus G* ({name})", gs[name])):
                if not 0 < v < math.inf:
                    raise derived_error(scene, what, v)
        D, H = scene.silo.diameter, scene.silo.height
        d_max = float(d.max())
        skin = c.neighbour_skin * d_max
        reach = d_max + skin                 # the largest list cutoff r_i + r_j + skin
        nxy = max(1, int(D // reach))        # cells at least one cutoff wide: the 27 cells around a grain
        nz = max(1, int(H // reach))         # hold every grain within its cutoff
        return cls(scene=scene, seed=seed, capacity=n, radius=radius, mass=mass, tube_radius=0.5 * D,
                   base_z=0.0, kn_a=kn_a, kn_b=kn_b, kt_ratio=c.k_t_ratio,
                   etat_ratio=c.tangential_damping_ratio, pairs=pairs,
                   gravity=G if fx.gravity else 0.0, cell=(D / nxy, D / nxy, H / nz),
                   dims=(nxy, nxy, nz), origin=(-0.5 * D, -0.5 * D, 0.0),
                   e_star=es, g_star=gs, skin=skin,
                   pair_capacity=max(16, n * pairs_per_grain(d_max / float(d.min()), c.neighbour_skin)))

    def k_n(self, d_pair):
        """Normal stiffness of a contact whose pair diameter (r_i + r_j, or 2 r for a wall) is d_pair."""
        return self.kn_a * d_pair + self.kn_b
