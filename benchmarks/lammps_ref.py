"""LAMMPS reference driver for taichi_silo: same physics, run by LAMMPS, for throughput and cross-checks.

Contract
--------
``run_lammps(case, ranks=1, omp_threads=1, workdir=None) -> dict`` writes a LAMMPS input for ``case``, runs
``mpirun -np ranks lmp -in ...`` in ``workdir`` and returns a dict with
  grain_steps_per_s  n * steps / loop_s of the measured run block(s) (LAMMPS "Loop time of X ... S steps")
  wall_s             wall-clock of the whole LAMMPS process (startup, setup, output included)
  loop_s, steps, n   summed loop time and steps of the measured block(s); grains at the end
  base_force_N       vertical force of the grains on the base plate (>0 = pushing down), time-averaged
                     over the last ``avg_frac`` of the measured steps; ``wall_force_N`` is the upward
                     friction of the side wall on the grains; ``weight_N`` = n m g
  lammps_version, command, log (path of log.lammps), data_file (settled/initial packing, dense/loose)
and in ``fill`` mode also ``batches``: per batch {batch, n, step_settled, step_end, steps, base_force_N,
wall_force_N, weight_N} (step_* are cumulative timesteps; the force is the mean over that batch's window).
Pure Python + numpy + subprocess; no taichi import.  Nothing of the settling (dense) is counted in the timing:
the packing is settled by a separate LAMMPS process, cached as a restart file in workdir (key = hash of the
physics), and the measured process reads it back (shear history included), so 1-rank and N-rank runs time
the same packing.

Executables: ``LAMMPS_BIN`` (else ``<repo>/.venv-lammps/bin/lmp``) and ``LAMMPS_MPIRUN`` (else the venv's
``mpirun``, else ``mpirun`` on PATH).  Install: ``python3 -m venv .venv-lammps &&
.venv-lammps/bin/pip install "lammps[mpi]"`` (tested with LAMMPS 22 Jul 2025 - Update 4, MPICH 5.0.2).

Case keys (aliases in ``ALIASES``): n, d, density, k_n, k_t, e, mu, wall_friction, base_friction, dt, D, H,
packing ("loose" | "dense" | "fill"), steps, seed; optional: g, clamp_normal (False: LAMMPS default, the
normal force may pull at the end of a contact, so the realised e equals the input), avg_frac (0.5),
v0 (initial random speed scale), settle_ratio / settle_max_steps (dense), batch_count, batch_total,
pour_height, fill_ratio, fill_check, fill_max_steps, window (fill), measure (write the force series).

Physics conventions (linear spring-dashpot, Cundall-Strack history), all in SI:
  zeta = -ln e / sqrt(ln^2 e + pi^2).  Grain-grain: ``pair_style gran/hooke/history Kn Kt gn gt mu 1`` with
  Kn = k_n, Kt = k_t; LAMMPS damping force = m_eff * gamma_n * v_n, m_eff = m/2, so gamma_n = eta_n / m_eff
  = 2 zeta sqrt(2 k_n / m) [1/s] (eta_n = 2 zeta sqrt(m_eff k_n)); gamma_t = gamma_n / 2; dampflag 1.
  Walls (side cylinder r = D/2 about x = y = 0, base plane z = 0):
  ``fix wall/gran granular hooke KN GN damping mass_velocity tangential linear_history KT 0.5 MU ...``.
  With ``damping mass_velocity`` the normal dashpot force is GN * m_eff * v_n and for a wall m_eff = m, so
  GN = 2 zeta sqrt(m k_n) / m = 2 zeta sqrt(k_n / m) = gamma_n / sqrt(2); the tangential dashpot is
  0.5 * GN * m (the 0.5 is x_gamma_t, a ratio to the normal prefactor).  The ``damping`` keyword is required:
  the granular default (viscoelastic) multiplies by the contact radius.  Checked with one grain on the base
  and a head-on pair at dt = 1e-6: e = 0.8998 (wall) and 0.9004 (pair) for input 0.9.
  The classic ``fix wall/gran hooke/history`` is not used: in this release its wall tangential spring is
  scaled by the contact radius (documented bug, releases 28Mar23 - Jun26), so a grain pushed below the Coulomb
  limit creeps millimetres; with the granular form it sticks at x = F / k_t (checked).
  Integrator: velocity Verlet (fix nve/sphere), not semi-implicit Euler; fix gravity g along -z;
  ``newton off``, ``comm_modify vel yes``, skin 0.1 d, bin, neighbor check every step.
  Base force: the walls carry the ``contacts`` keyword, whose per-atom column 4 is f_z exerted by the wall;
  compute reduce sum of it is the base reaction, written every 10 steps by fix ave/time and averaged here.
  E_pot (fill settling criterion) = sum m g z with z measured from the base plate; E_kin includes rotation.

Packings: "loose": jittered simple-cubic lattice at ~30 % volume fraction inside the tube (grains never
overlap), random velocities of scale v0, run ``steps`` (a falling cloud).  "dense": the same at ~50 %, settled
until E_kin/E_pot < settle_ratio (checked every 500 steps) or settle_max_steps, then ``steps`` measured on it.
"fill": ``batch_total`` batches of ``batch_count`` grains created at random non-overlapping positions
(``create_atoms random ... overlap d``) in a layer ``pour_height`` above the highest grain, fallen for the
free-fall time, run until E_kin/E_pot < fill_ratio (fix halt, every fill_check steps), then ``window`` steps over
which the base force is averaged; all of it is timed (loop_s and steps sum every run of the protocol).

CLI: ``python benchmarks/lammps_ref.py --n 2000 --packing dense --ranks 1 --steps 2000`` prints one JSON line.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
VENV = REPO / ".venv-lammps"

DEFAULT_CASE = dict(
    n=2000, d=0.004, density=2700.0, k_n=4160.0, k_t=None, e=0.9, mu=0.3,
    wall_friction=0.3, base_friction=0.3, dt=1e-5, D=0.05, H=0.3, packing="dense", steps=2000, seed=1,
    g=9.81, clamp_normal=False, avg_frac=0.5, v0=None, settle_ratio=1e-6, settle_max_steps=200000,
    batch_count=500, batch_total=4, pour_height=0.02, fill_ratio=1e-5, fill_check=200,
    fill_max_steps=200000, window=2000, measure=True,
)
ALIASES = {"diameter": "d", "tube_diameter": "D", "tube_height": "H", "restitution": "e", "friction": "mu",
           "rho": "density", "kn": "k_n", "kt": "k_t", "mu_wall": "wall_friction", "mu_base": "base_friction"}
LOOP_RE = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
VERSION_RE = re.compile(r"LAMMPS \(([^)]*)\)")
FORCE_FILE = "force_series.txt"
# how a dense packing starts before its settle (part of the cache key): "stacked" = stacked_packing; the
# simple-cubic 50 % lattice (the alternative) bounced for the whole settle above 10k (1.4 contacts a grain)
DENSE_INIT = "stacked"


class LammpsNotFound(RuntimeError):
    pass


def find_executables() -> tuple[str, str]:
    """(lmp, mpirun) paths; raises LammpsNotFound with install instructions."""
    lmp = os.environ.get("LAMMPS_BIN") or str(VENV / "bin" / "lmp")
    if not (Path(lmp).is_file() or shutil.which(lmp)):
        raise LammpsNotFound(
            f"LAMMPS executable not found ({lmp}). Set LAMMPS_BIN, or install it with: python3 -m venv "
            f"{VENV} && {VENV}/bin/pip install 'lammps[mpi]'")
    mpirun = os.environ.get("LAMMPS_MPIRUN") or str(VENV / "bin" / "mpirun")
    if not Path(mpirun).is_file():
        mpirun = shutil.which("mpirun") or ""
    if not mpirun:
        raise LammpsNotFound("mpirun not found: set LAMMPS_MPIRUN or install lammps[mpi] into .venv-lammps")
    return lmp, mpirun


def normalise_case(case: dict) -> dict:
    c = dict(DEFAULT_CASE)
    for k, v in case.items():
        c[ALIASES.get(k, k)] = v
    if c["packing"] not in ("loose", "dense", "fill"):
        raise ValueError(f"packing must be loose, dense or fill, not {c['packing']!r}")
    if c["k_t"] is None:
        c["k_t"] = 2.0 / 7.0 * c["k_n"]
    if c["v0"] is None:
        c["v0"] = 0.05 if c["packing"] == "loose" else 0.1
    return c


def derived(c: dict) -> dict:
    """Masses and the LAMMPS damping parameters of the convention in the module docstring."""
    m = c["density"] * math.pi / 6.0 * c["d"] ** 3
    le = math.log(c["e"])
    zeta = -le / math.sqrt(le * le + math.pi ** 2)
    m_eff = m / 2.0
    eta_pp = 2.0 * zeta * math.sqrt(m_eff * c["k_n"])
    eta_pw = 2.0 * zeta * math.sqrt(m * c["k_n"])
    return dict(m=m, zeta=zeta, eta_pp=eta_pp, eta_pw=eta_pw, gamma_n=eta_pp / m_eff,
                gamma_wall=eta_pw / m, R=c["D"] / 2.0, weight_per_grain=m * c["g"])


def lattice_packing(c: dict, phi: float) -> tuple[np.ndarray, np.ndarray]:
    """n jittered simple-cubic lattice sites inside the tube at local volume fraction phi (no overlaps)."""
    d, n = c["d"], int(c["n"])
    rng = np.random.default_rng(int(c["seed"]))
    a = d * (math.pi / (6.0 * phi)) ** (1.0 / 3.0)
    jit = 0.499 * (a - d)
    rmax = c["D"] / 2.0 - d / 2.0 - jit - 1e-3 * d
    k = int(rmax / a) + 1
    g = np.arange(-k, k + 1) * a
    xx, yy = np.meshgrid(g, g, indexing="ij")
    inside = xx ** 2 + yy ** 2 <= rmax ** 2
    layer = np.stack([xx[inside], yy[inside]], axis=1)
    nl = -(-n // len(layer))
    pts = [np.column_stack([layer, np.full(len(layer), d / 2 + jit + 1e-3 * d + i * a)]) for i in range(nl)]
    pos = np.concatenate(pts)
    last = pos[(nl - 1) * len(layer):]
    keep = rng.choice(len(last), n - (nl - 1) * len(layer), replace=False)
    pos = np.concatenate([pos[:(nl - 1) * len(layer)], last[np.sort(keep)]])
    if pos[:, 2].max() + d / 2 > c["H"]:
        raise ValueError(f"{n} grains at phi={phi} need a tube taller than H={c['H']} m")
    pos += rng.uniform(-jit, jit, size=pos.shape)
    vel = rng.uniform(-1.0, 1.0, size=pos.shape) * c["v0"]
    return pos, vel


def stacked_packing(c: dict, gap: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """n grains at rest in square-lattice layers, each layer in the hollows of the one below (offset by half a
    cell), in-layer spacing (1 + gap) d, jittered in x and y, just clear of contact: a dense (volume fraction
    about 0.7), mechanically stable packing that settles under gravity in a few thousand steps (each grain
    rests on up to four below), unlike a simple-cubic lattice, whose vertical stacks bounce and buckle."""
    d, n = c["d"], int(c["n"])
    rng = np.random.default_rng(int(c["seed"]))
    s = d * (1.0 + gap)
    jit = 0.2 * (s - d)
    hmin = s / math.sqrt(2.0) - 2.0 * math.sqrt(2.0) * jit        # closest horizontal approach to a grain below
    h = math.sqrt(d * d - hmin * hmin) + 1e-4 * d
    rmax = c["D"] / 2.0 - d / 2.0 - jit - 1e-3 * d
    k = int(rmax / s) + 2
    g = np.arange(-k, k + 1) * s
    xx, yy = np.meshgrid(g, g, indexing="ij")
    layers = []
    for off in (0.0, s / 2.0):
        ax, ay = xx.ravel() + off, yy.ravel() + off
        inside = ax ** 2 + ay ** 2 <= rmax ** 2
        layers.append(np.stack([ax[inside], ay[inside]], axis=1))
    pts, i, total = [], 0, 0
    while total < n:
        lay = layers[i % 2]
        pts.append(np.column_stack([lay, np.full(len(lay), d / 2 + 1e-3 * d + i * h)]))
        total += len(lay)
        i += 1
    pos = np.concatenate(pts)
    last = pts[-1]
    keep = rng.choice(len(last), n - (total - len(last)), replace=False)
    pos = np.concatenate([pos[:total - len(last)], last[np.sort(keep)]])
    if pos[:, 2].max() + d / 2 > c["H"]:
        raise ValueError(f"{n} stacked grains need a tube taller than H={c['H']} m")
    pos[:, :2] += rng.uniform(-jit, jit, size=(n, 2))
    return pos, np.zeros_like(pos)


def write_data(path: Path, c: dict, pos: np.ndarray, vel: np.ndarray, box: tuple) -> None:
    lines = ["taichi_silo reference packing (units si, atom_style sphere)", "", f"{len(pos)} atoms",
             "1 atom types", f"{box[0]:.9g} {box[1]:.9g} xlo xhi", f"{box[0]:.9g} {box[1]:.9g} ylo yhi",
             f"{box[2]:.9g} {box[3]:.9g} zlo zhi", "", "Atoms # sphere", ""]
    lines += [f"{i + 1} 1 {c['d']:.9g} {c['density']:.9g} {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}"
              for i, p in enumerate(pos)]
    lines += ["", "Velocities", ""]
    lines += [f"{i + 1} {v[0]:.9g} {v[1]:.9g} {v[2]:.9g} 0 0 0" for i, v in enumerate(vel)]
    path.write_text("\n".join(lines) + "\n")


def box_of(c: dict) -> tuple:
    half = c["D"] / 2.0 + c["d"]
    return (-half, half, -c["d"], c["H"])


def setup_lines(c: dict, dv: dict, restart: bool) -> list[str]:
    """Pair (unless read from a restart), walls, integrator, force outputs."""
    clamp = " limit_damping" if c["clamp_normal"] else ""
    out = ["comm_modify vel yes", f"neighbor {0.1 * c['d']:.9g} bin",
           "neigh_modify delay 0 every 1 check yes", f"timestep {c['dt']:.9g}"]
    if not restart:
        out += [f"pair_style gran/hooke/history {c['k_n']:.9g} {c['k_t']:.9g} {dv['gamma_n']:.9g} "
                f"{0.5 * dv['gamma_n']:.9g} {c['mu']:.9g} 1{clamp}", "pair_coeff * *"]
    wall = (f"wall/gran granular hooke {c['k_n']:.9g} {dv['gamma_wall']:.9g} damping mass_velocity "
            f"tangential linear_history {c['k_t']:.9g} 0.5")
    out += [f"fix side all {wall} {c['wall_friction']:.9g}{clamp} zcylinder {dv['R']:.9g} contacts",
            f"fix base all {wall} {c['base_friction']:.9g}{clamp} zplane 0.0 NULL contacts",
            f"fix grav all gravity {c['g']:.9g} vector 0 0 -1", "fix integ all nve/sphere",
            "compute fb all reduce sum f_base[4]", "compute fw all reduce sum f_side[4]",
            "compute ke all ke", "compute rke all erotate/sphere",
            f"variable pe_i atom mass*{c['g']:.9g}*z", "compute pe all reduce sum v_pe_i",
            "variable ratio equal (c_ke+c_rke)/(c_pe+1e-300)", "variable nat equal atoms",
            "variable now equal step",
            "thermo_style custom step atoms c_ke c_rke c_pe v_ratio c_fb c_fw", "thermo_modify norm no"]
    if c["measure"]:
        out.append(f"fix fser all ave/time 10 1 10 c_fb c_fw v_nat file {FORCE_FILE} format ' %.10g'")
    return out


def header(box: tuple) -> list[str]:
    return ["units si", "atom_style sphere", "atom_modify map array", "dimension 3", "boundary f f fm",
            "newton off", "processors * * *"] + ([] if box is None else [
                f"region box block {box[0]:.9g} {box[1]:.9g} {box[0]:.9g} {box[1]:.9g} {box[2]:.9g} "
                f"{box[3]:.9g} units box", "create_box 1 box"])


def physics_key(c: dict) -> str:
    keys = ("n", "d", "density", "k_n", "k_t", "e", "mu", "wall_friction", "base_friction", "dt", "D", "H",
            "seed", "g", "clamp_normal", "v0", "settle_ratio", "settle_max_steps")
    vals = {k: float(f"{c[k]:.10g}") if isinstance(c[k], float) else c[k] for k in keys}
    vals["dense_init"] = DENSE_INIT
    return hashlib.sha1(json.dumps(vals, sort_keys=True).encode()).hexdigest()[:12]


def run_process(script: list[str], workdir: Path, name: str, ranks: int, omp_threads: int) -> dict:
    lmp, mpirun = find_executables()
    inp = workdir / f"{name}.in"
    log = workdir / f"{name}.log"
    inp.write_text("\n".join(script) + "\n")
    cmd = [mpirun, "-np", str(ranks), lmp, "-in", inp.name, "-log", log.name, "-screen", "none", "-nocite"]
    if omp_threads > 1:
        cmd += ["-sf", "omp", "-pk", "omp", str(omp_threads)]
    env = dict(os.environ, OMP_NUM_THREADS=str(omp_threads))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    text = log.read_text() if log.exists() else ""
    if proc.returncode != 0 or "ERROR" in text:
        err = [ln for ln in (text + proc.stdout + proc.stderr).splitlines() if "ERROR" in ln]
        raise RuntimeError(f"LAMMPS failed (rc={proc.returncode}) in {workdir}/{name}: "
                           f"{err[:3] or proc.stderr[-2000:]}")
    loops = [(float(a), int(p), int(s), int(n)) for a, p, s, n in LOOP_RE.findall(text)]
    ver = VERSION_RE.search(text)
    return dict(text=text, loops=loops, wall_s=wall, log=str(log), command=" ".join(cmd),
                version=ver.group(1) if ver else "unknown")


def read_forces(workdir: Path) -> np.ndarray:
    """Rows (step, base f_z on grains, side-wall f_z on grains, atoms)."""
    f = workdir / FORCE_FILE
    return np.loadtxt(f, comments="#", ndmin=2) if f.exists() else np.zeros((0, 4))


def window_mean(ser: np.ndarray, s0: int, s1: int) -> tuple[float, float]:
    sel = ser[(ser[:, 0] > s0) & (ser[:, 0] <= s1)] if len(ser) else ser
    if not len(sel):
        return float("nan"), float("nan")
    return float(sel[:, 1].mean()), float(sel[:, 2].mean())


def settle_dense(c: dict, dv: dict, workdir: Path, ranks: int, omp_threads: int) -> tuple[Path, Path]:
    key = physics_key(c)
    rst, dat = workdir / f"settled_{key}.restart", workdir / f"settled_{key}.data"
    if rst.exists() and dat.exists():
        return rst, dat
    box = box_of(c)
    pos, vel = stacked_packing(c)
    write_data(workdir / f"initial_{key}.data", c, pos, vel, box)
    s = header(None) + [f"read_data initial_{key}.data"] + setup_lines(dict(c, measure=False), dv, False)
    s += [f"thermo 2000", "balance 1.0 shift z 20 1.0",
          f"fix lb all balance 2000 1.05 shift z 10 1.05",
          f"run 2000", f"fix halt all halt 500 v_ratio < {c['settle_ratio']:.9g} error continue",
          f"run {int(c['settle_max_steps'])}", "unfix halt", "unfix lb",
          f"write_restart {rst.name}", f"write_data {dat.name} nocoeff"]
    r = run_process(s, workdir, f"settle_{key}", ranks, omp_threads)
    (workdir / f"settle_{key}.json").write_text(json.dumps(
        {"steps": sum(lp[2] for lp in r["loops"]), "loop_s": sum(lp[0] for lp in r["loops"])}))
    return rst, dat


def fill_script(c: dict, dv: dict) -> list[str]:
    d = c["d"]
    rin = dv["R"] - 0.51 * d
    layer = c["batch_count"] * (math.pi / 6 * d ** 3) / (0.25 * math.pi * rin ** 2)
    est = c["batch_count"] * c["batch_total"] * (math.pi / 6 * d ** 3) / (0.55 * math.pi * dv["R"] ** 2)
    box = box_of(dict(c, H=max(c["H"], est + c["pour_height"] + layer + 2 * d)))
    nmin = int(math.sqrt(2.0 * (c["pour_height"] + layer) / c["g"]) / c["dt"]) + 1
    s = header(box) + setup_lines(c, dv, False)
    s += ["thermo 5000", "fix lb all balance 5000 1.05 shift z 10 1.05",
          "compute zmax all reduce max z", "variable zs equal ternary(c_zmax>0.0,c_zmax,0.0)",
          f"variable b loop {int(c['batch_total'])}", "label batch",
          "run 0 post no",
          f"variable zlo equal ${{zs}}+{c['pour_height'] + d:.9g}",
          f"variable zhi equal ${{zlo}}+{layer:.9g}",
          f"region ins cylinder z 0 0 {rin:.9g} ${{zlo}} ${{zhi}} units box",
          f"variable sd equal {int(c['seed'])}*1000+${{b}}",
          f"create_atoms 1 random {int(c['batch_count'])} ${{sd}} ins overlap {1.001 * d:.9g} maxtry 1000",
          f"set type 1 diameter {d:.9g} density {c['density']:.9g}", "region ins delete",
          f"run {nmin}",
          f"fix halt all halt {int(c['fill_check'])} v_ratio < {c['fill_ratio']:.9g} error continue",
          f"run {int(c['fill_max_steps'])}", "unfix halt",
          'print "FILLMARK ${b} ${nat} ${now}"', f"run {int(c['window'])}",
          'print "FILLEND ${b} ${nat} ${now}"', "next b", "jump SELF batch"]
    return s


def run_lammps(case: dict, ranks: int = 1, omp_threads: int = 1, workdir: Path | None = None) -> dict:
    c = normalise_case(case)
    dv = derived(c)
    workdir = Path(workdir) if workdir else Path(tempfile.gettempdir()) / "taichi_silo_lammps"
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / FORCE_FILE).unlink(missing_ok=True)
    steps = int(c["steps"])
    extra: dict = {}
    if c["packing"] == "fill":
        r = run_process(fill_script(c, dv), workdir, "fill", ranks, omp_threads)
        ser = read_forces(workdir)
        marks = re.findall(r"^FILLMARK (\d+) (\d+) (\d+)", r["text"], re.M)
        ends = re.findall(r"^FILLEND (\d+) (\d+) (\d+)", r["text"], re.M)
        batches = []
        for (b, nat, s0), (_, _, s1) in zip(marks, ends):
            fb, fw = window_mean(ser, int(s0), int(s1))
            batches.append(dict(batch=int(b), n=int(nat), step_settled=int(s0), step_end=int(s1),
                                steps=int(s1) - (batches[-1]["step_end"] if batches else 0), base_force_N=fb,
                                wall_force_N=fw, weight_N=int(nat) * dv["weight_per_grain"]))
        loops = r["loops"]
        extra["batches"] = batches
        fb, fw = (batches[-1]["base_force_N"], batches[-1]["wall_force_N"]) if batches else (math.nan,) * 2
    else:
        if c["packing"] == "dense":
            rst, dat = settle_dense(c, dv, workdir, ranks, omp_threads)
            s = header(None) + [f"read_restart {rst.name}"] + setup_lines(c, dv, True)
            extra["data_file"] = str(dat)
            extra["settle"] = json.loads((workdir / f"settle_{physics_key(c)}.json").read_text())
        else:
            pos, vel = lattice_packing(c, 0.3)
            dat = workdir / f"loose_{physics_key(c)}.data"
            write_data(dat, c, pos, vel, box_of(c))
            s = header(None) + [f"read_data {dat.name}"] + setup_lines(c, dv, False)
            extra["data_file"] = str(dat)
        s += [f"thermo {max(100, steps // 10)}", "balance 1.0 shift z 20 1.0", "run 0 post no",
              'print "MEASURE_START ${now}"']
        if c["packing"] == "loose":
            s += ["fix lb all balance 1000 1.05 shift z 10 1.05"]
        s += [f"run {steps}"]
        r = run_process(s, workdir, c["packing"], ranks, omp_threads)
        loops = [lp for lp in r["loops"] if lp[2] > 0][-1:]  # the measured block only
        s0 = int(re.search(r"^MEASURE_START (\d+)", r["text"], re.M).group(1))
        ser = read_forces(workdir)
        fb, fw = window_mean(ser, s0 + int(round((1.0 - c["avg_frac"]) * steps)), s0 + steps)
    loop_s = sum(lp[0] for lp in loops)
    nsteps = sum(lp[2] for lp in loops)
    n_end = loops[-1][3] if loops else 0
    gsteps = sum(lp[2] * lp[3] for lp in loops)
    return dict(grain_steps_per_s=gsteps / loop_s if loop_s > 0 else math.nan, wall_s=r["wall_s"],
                loop_s=loop_s, steps=nsteps, n=n_end, base_force_N=fb, wall_force_N=fw,
                weight_N=n_end * dv["weight_per_grain"], lammps_version=r["version"], command=r["command"],
                ranks=ranks, omp_threads=omp_threads, packing=c["packing"], log=r["log"],
                gamma_n=dv["gamma_n"], gamma_wall=dv["gamma_wall"], **extra)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Run the LAMMPS reference for one silo case; prints JSON.")
    for k, v in DEFAULT_CASE.items():
        if k in ("clamp_normal", "measure"):
            ap.add_argument(f"--{k.replace('_', '-')}", type=int, default=int(v), help="0 or 1")
        elif k == "packing":
            ap.add_argument("--packing", default=v, choices=("loose", "dense", "fill"))
        elif k in ("v0", "k_t"):
            ap.add_argument(f"--{k.replace('_', '-')}", type=float, default=None, help="default: derived")
        else:
            ap.add_argument(f"--{k.replace('_', '-')}", type=type(v), default=v)
    ap.add_argument("--ranks", type=int, default=1)
    ap.add_argument("--omp", type=int, default=1)
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--case-json", default=None, help="JSON dict of case keys (overrides the flags)")
    a = ap.parse_args(argv)
    case = {k: getattr(a, k) for k in DEFAULT_CASE}
    case["clamp_normal"], case["measure"] = bool(a.clamp_normal), bool(a.measure)
    if a.case_json:
        case.update(json.loads(a.case_json))
    res = run_lammps(case, ranks=a.ranks, omp_threads=a.omp, workdir=a.workdir)
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return {k: clean(x) for k, x in v.items()} if isinstance(v, dict) else (
            [clean(x) for x in v] if isinstance(v, list) else v)
    print(json.dumps(clean(res), default=str))


if __name__ == "__main__":
    main()
