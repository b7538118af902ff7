"""Engine: the Taichi state and kernels for one settling column.

Contract
- ``Engine(model)`` allocates the per-grain state (SoA fields) for ``model.capacity`` grains; only the first
  ``n_active`` grains take part in a step.  Rotation fields and tangential-history slots exist only when the
  scene's effects need them.
- ``step(n_active, dt, steps)`` advances ``steps`` times, each: rebuild the Verlet half list if some grain
  has moved more than skin/2 since its last build (taichi_silo/neighbours.py: a separate kernel, launched
  by the host only then), evaluate each listed pair once, by its owner (the lower id), and store its force
  in the pair's slot (pass 1), then let each grain add the negated forces of the pairs it receives and the
  wall forces, and integrate with semi-implicit (symplectic) Euler: v += a dt, then x += v dt, then
  omega += alpha dt (pass 2).  No atomics: each grain sums its own forces, in ascending partner id, so every
  run is reproducible and Newton's third law holds exactly.  The positions live in two buffers used
  in turn (``x``, ``x_old``; ``_xr``): pass 2 writes the buffer the step did not read, so that it may move the
  grains it has finished; ``x`` holds them between launches.  A grain's total force,
  torque, overlap ratio and wall forces (``f``, ``tq``, ``overlap``, ``base_fz``, ``wall_fz``) are stored at the
  last step of each launch only: between launches (where the host reads them) they are the last step's.
- On the CPU each parallel loop costs a thread-pool round trip (50-120 us on these machines).  With several
  threads and at least ``SERIAL_BELOW`` active grains, many steps run inside one parallel loop of one block per
  thread (``_steps_team``): in each pass every block takes ranges of grains as it comes free (``_take``), and
  spin barriers on an atomic counter separate the passes (two round trips a step become two barriers; a
  barrier that waits too long stops the run with an error, never a silent wrong answer).  The blocks must all
  run at once: Taichi's pool has one worker a logical CPU, so the engine never plans more blocks than cores
  (runtime.init caps the threads).  With one thread, or fewer than ``SERIAL_BELOW`` active grains, the loops
  run serially on the calling thread, both passes chunk by chunk (``_fused``): the same arithmetic in the same
  order, and with fast math off (runtime.py) the same bits, so a run does not depend on its thread count.
  Serial steps run many to a launch (``_steps_serial``, up to the next list rebuild): a launch and its return
  value cost 20-30 us here, a tenth of a 2k-grain step.
- Positions ``x`` are f64 in both precisions; everything else (velocities, forces, springs, parameters) is in
  the working precision.  Relative vectors (grain to grain, grain to wall) are formed in f64 and then cast,
  so f32 resolves a contact's overlap as well far from the origin as near it.
- Walls exert forces through the same contact law: the cylinder's inner surface and the base plate.  Each
  grain stores the vertical force the base and the wall exert on it; ``wall_forces()`` sums them in f64 in a
  serial loop (reproducible).
- Spatial sort: from ``SORT_FROM`` active grains, a list rebuild that finds the active count changed or
  ``SORT_EVERY`` steps passed since the last sort first renumbers the active grains into the order of thin
  cell layers (``_sort``), so that grains close in space are close in memory (a settled 50k packing listed in
  random order steps 2.4x faster sorted; docs/performance.md).  Slot k then holds grain ``ident[k]``; the
  accessors (``positions``, ``velocities``, ``spins``, ``forces``, ``grain_field``, ``neighbour_pairs``,
  ``pair_history``, the grain numbers of ``diagnostics``) speak grain ids, so no caller sees the slots; the
  fields themselves (``x``, ``v``, ...) are in slot order.  Pair histories follow their pairs under the old
  numbers (negated where the pair's owner changed).  After a sort only new grains may be inserted (the fill
  appends), and ``set_state`` puts every grain back into its own slot.
- CPU lane loop (``_pairs_lanes``, every law and effect but rolling resistance): pass 1 lists each block's
  touching pairs, then evaluates the law ``LANES`` (4; ``TEAM_LANES``, 8, in the team loop) contacts at a time in
  straight-line code whose results go to consecutive per-thread scratch slots, which LLVM's SLP vectorizer packs
  into SIMD registers; the same
  arithmetic and sum order as the scalar loop (``_pair_one``, used on a GPU and with rolling resistance), so the
  same bits.  It also stores each pair's torque factor for pass 2 (``rfac``: no root there).  Two Taichi facts it
  depends on: ``+=`` on a field is an atomic add in a parallel loop (a compare-and-swap loop for f64), so sums
  are written as ``a[i] = a[i] + x``; and a non-static loop reading back the scratch that the unrolled law had just
  written returned zeros in our first version (cause not isolated), so the read-back is unrolled too.
- Overflow of the Verlet list's pair pool raises a flag that ``diagnostics()`` reports (the guards stop
  the run); nothing is dropped silently.  The tangential spring and rolling angle of a contact live in its
  pair slot (one copy per pair, kept by the owner; a list rebuild moves it to the pair's new slot).  ``diagnostics()`` also reports the list
  rebuilds so far and the mean interval between them.

Contact laws (taichi_silo/contact.py, PHYSICS.md section 3): ``[contact] law`` picks linear spring-dashpot or
Hertz-Mindlin with Tsuji damping at compile time; both share the Cundall-Strack tangential history (rotated
into the current tangent plane each step, truncated at the Coulomb limit).  Effects (docs/effects.md) are
Python attributes read with ``ti.static``: friction per contact type, rotation (only when something exerts a
torque), rolling resistance (elastic-plastic rolling spring, a rolling angle per contact slot), an
attraction cap, background drag, a tilted gravity (tests) and the wall-force sensors; an effect that is off
generates no code and allocates no field.
"""

import os

import numpy as np
import taichi as ti

from .contact import hertz_force, linear_force, rolling_torque
from .grid import Grid
from .model import PAIRS, Model
from .neighbours import S_BUILDS, S_LAST, S_MAX, S_NEED, S_OVERFLOW, PairList

# indices into the parameter field
P_GZ, P_R, P_ZB, P_KNA, P_KNB, P_KT, P_ETAT, P_TOP, P_GX, P_GY, P_CAP, P_DRAG = range(12)
NP = len(PAIRS)
P_ZETA = 12                 # + pair index
P_MU = P_ZETA + NP          # + pair index
P_MUR = P_MU + NP           # rolling friction, + pair index
P_ESTAR = P_MUR + NP        # Hertz E*, + pair index
P_GSTAR = P_ESTAR + NP      # Hertz G*, + pair index
P_COUNT = P_GSTAR + NP
GG, GW, GB = range(3)
TINY = 1e-30    # floor of a squared distance in pass 2 (coincident centres carry zero force; f32-safe)

# CPU, more than one thread: below this many active grains a step runs its loops serially, many steps to a launch
# (_steps_serial).  With the team step loop two threads beat one from about 1,000 grains here (a settled packing,
# interleaved: 1.2-1.6x at 1,000, 1.8-1.9x at 2,000, 0.7-1.05x at 500; docs/performance.md, sixth round)
SERIAL_BELOW = 1000
# CPU, several threads: many steps run inside one parallel loop of one block per thread (_steps_team), the passes
# separated by spin barriers instead of thread-pool round trips.  Taichi 1.7's CPU backend splits a range-for
# into one contiguous block of max(ceil(len / threads), CPU_BLOCK) iterations per thread, so a loop of
# threads x CPU_BLOCK iterations gives each block exactly CPU_BLOCK iterations, and the first of each does the work.
CPU_BLOCK = 512
SPIN_MAX = 1 << 30      # a barrier that waits longer than this many polls (tens of seconds) stops the run
# Spatial sort: from this many active grains, the grains are renumbered into cell order at a list rebuild when
# the active count has changed or SORT_EVERY steps have passed since the last renumbering, so that grains close
# in space are close in memory (a 50k packing in random order steps 2x slower than in cell order here;
# docs/performance.md).  Below SORT_FROM everything fits in the caches and slots keep their ids.
SORT_FROM = 4096
H_WALL = 1 | 4              # whist bits (_gather_one): the wall's spring and rolling angle may be non-zero
H_BASE = 2 | 8              # the same for the base
PARALLEL_BUILD = None       # None: list rebuild's binning and scans in parallel loops off the CPU only
# None: one launch a step (_step: parallel loops, no lanes, no spatial sort, no serial loops) off the CPU only, the
# CPU running many steps a launch (_steps_serial, _steps_team); True: the CPU too, so that tests run the GPU's
# step path on the CPU (tests/test_neighbours.py)
KERNEL_STEPS = None
# one launch a step (off the CPU): the host launches this many steps and then reads back once how many ran and
# whether a list rebuild is due (a read-back waits for the device; steps after the one that makes a rebuild due
# run over an empty range).  Measured on Vulkan's software device: docs/performance.md, GPU backends
STEP_BATCH = 16
# team loop: a thread that has finished its range of a pass takes the next, 1 / TEAM_GUIDE of the grains not yet
# taken (at least TEAM_CHUNK_MIN), so that no thread waits long at the barrier after it whatever the grains'
# contacts or the machine's load (_take; a static split measured 3-5 % slower on the settled 50k packing)
TEAM_GUIDE = 4
TEAM_CHUNK_MIN = 64
TAKE_ENDS = True            # two threads take their ranges from the two ends of the id range (False: tests)
T_BAR, T_DONE, T_TIMEOUT, T_GO = 0, 1, 2, 3      # slots of the team field
T_CHUNK1, T_CHUNK2 = 8, 16              # slots of the taken field: a cache line each, padding around them
# one thread: both passes of a step over chunks of this many grains in turn (_fused: 1.04-1.05x on the settled
# 50k packing, the data of a chunk still in cache for pass 2)
FUSE_CHUNK = 2048
SORT_EVERY = 1000
LANE_CAP = 1024             # contacts listed per block of grains (thread scratch of _pairs_lanes)
LANES = 4                   # contacts per chunk of the CPU lane loop of pass 1 (_pairs_lanes); 0: the scalar loop
TEAM_LANES = 8              # the same in the team loop (several threads): 1.1-1.16x faster there than 4, 0.95x on one
                            # thread, and twice the compile time (13.5 s against 6.8 s for the team kernel, cold)

# diagnostics slots
(D_EK, D_EP, D_NONFINITE, D_OUTSIDE, D_OVERLAP, D_OVERLAP_I, D_VMAX, D_ZTOP, D_NONFINITE_I, D_OUTSIDE_I,
 D_COUNT) = range(11)


@ti.func
def contact_force(n, delta, v_c, m_eff, k_n, zeta, kt_ratio, etat_ratio, mu, s, dt,
                  friction: ti.template()):
    """The linear law without attraction cap (kept for callers of the original signature)."""
    return linear_force(n, delta, v_c, m_eff, k_n, zeta, kt_ratio, etat_ratio, mu, s, dt, 0.0, friction, False)


@ti.data_oriented
class Engine:
    def __init__(self, model: Model, sensors: bool = True):
        """``sensors``: keep the per-grain vertical base and wall forces that ``wall_forces()`` sums (the
        fill protocol needs them; a benchmark or a test may leave them out)."""
        self.model = model
        fx = model.scene.effects
        # compile-time switches (read with ti.static; frozen at the first compile of this engine's kernels)
        self.grain_friction = bool(fx.grain_friction)
        self.wall_friction = bool(fx.wall_friction)
        self.base_friction = bool(fx.base_friction)
        self.rolling = bool(fx.rolling_resistance)
        # rotation only where something can turn a grain: a normal force alone exerts no torque on a sphere
        self.rotation = bool(fx.rotation) and (self.grain_friction or self.wall_friction or self.base_friction
                                               or self.rolling)
        self.gravity_on = bool(fx.gravity)
        self.hertz = model.scene.contact.law == "hertz"
        self.cap = fx.attraction_cap > 0
        self.drag = fx.air_drag > 0
        self.tilted = tuple(model.gravity_dir) != (0.0, 0.0, -1.0)
        self.sensors = bool(sensors)
        on_cpu = ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
        # many steps a launch: on the CPU unless KERNEL_STEPS (the GPU's path) says otherwise
        self.step_loops = on_cpu if KERNEL_STEPS is None else (on_cpu and not KERNEL_STEPS)
        # pass 1 in lanes (_pair_lanes): in the CPU's step loops, for the linear law without rolling resistance
        self.lanes = LANES > 0 and self.step_loops and not self.rolling
        # frozen per engine: lanes of the serial loop and of the team loop, scratch size, the split's weight
        self.nlanes, self.team_lanes = max(LANES, 1), max(TEAM_LANES if LANES > 0 else 1, 1)
        self.lane_cap = LANE_CAP
        self.take_ends = TAKE_ENDS
        self.step_batch = STEP_BATCH
        n = model.capacity
        self.capacity = n
        npairs = model.pair_capacity
        self.x = ti.Vector.field(3, ti.f64, n)      # f64 in both precisions (module docstring)
        self.x_old = ti.Vector.field(3, ti.f64, n)  # the positions' second buffer (_xr); scratch between launches
        self.v = ti.Vector.field(3, float, n)
        self.f = ti.Vector.field(3, float, n)
        self.radius = ti.field(float, n)
        self.mass = ti.field(float, n)
        if self.sensors:
            self.base_fz = ti.field(ti.f64, n)
            self.wall_fz = ti.field(ti.f64, n)
        self.overlap = ti.field(float, n)
        if self.rotation:
            self.w = ti.Vector.field(3, float, n)
            self.tq = ti.Vector.field(3, float, n)
            self.inv_inertia = ti.field(float, n)
        # per pair slot of the half list: the force on the owner this step, the history (neighbours.py)
        self.fpair = ti.Vector.field(3, float, npairs)
        if self.grain_friction:
            self.spring = ti.Vector.field(3, float, npairs)
        if self.rolling:       # rolling angle per contact (elastic-plastic rolling spring, contact.py)
            self.roll = ti.Vector.field(3, float, npairs)
            self.mpair = ti.Vector.field(3, float, npairs)     # rolling torque on the owner this step
            self.roll_wall = ti.Vector.field(3, float, n)
            self.roll_base = ti.Vector.field(3, float, n)
        if self.wall_friction:
            self.spring_wall = ti.Vector.field(3, float, n)
        if self.base_friction:
            self.spring_base = ti.Vector.field(3, float, n)
        # per grain: which of its wall histories may be non-zero (H_WALL, H_BASE bits; set where unsure)
        self.wall_history = self.wall_friction or self.base_friction or self.rolling
        if self.wall_history:
            # a byte a grain on the CPU; i32 off it: on Vulkan (lavapipe) a u8 field's stores overwrote the low word
            # of an f64 field (mass[0] came back rounded as if through f32; docs/performance.md, GPU backends)
            self._hist_t = ti.u8 if on_cpu else ti.i32
            self.whist = ti.field(self._hist_t, n)
        # template arguments of _wall; read only where the matching friction switch is on
        self._spring_wall = self.spring_wall if self.wall_friction else self.x
        self._spring_base = self.spring_base if self.base_friction else self.x
        self._roll_wall = self.roll_wall if self.rolling else self.x
        self._roll_base = self.roll_base if self.rolling else self.x
        self._spring = self.spring if self.grain_friction else self.x
        self._roll = self.roll if self.rolling else self.x
        self._mpair = self.mpair if self.rolling else self.x
        self.par = ti.field(float, P_COUNT)
        self.diag = ti.field(ti.f64, D_COUNT)
        self.sums = ti.field(ti.f64, 4)
        self.pos64 = ti.field(ti.f64, 3)           # tube radius, base z, tube top: compared with x in f64
        cfg = ti.lang.impl.current_cfg()
        self.on_cpu = on_cpu
        self._bits = ti.i64 if cfg.default_fp == ti.f64 else ti.i32     # a float's bits (_forget)
        # binning and scans in parallel loops off the CPU (a serial loop on a GPU is one thread); PARALLEL_BUILD
        # overrides (tests run the GPU variant on the CPU)
        parallel = (not on_cpu) if PARALLEL_BUILD is None else bool(PARALLEL_BUILD)
        self.grid = Grid(n, model.dims, model.cell, model.origin, parallel=parallel)
        # CPU: the list's rows filled in one scan, one id range per thread (neighbours.py _fill_regions)
        regions = 0 if parallel else (int(cfg.cpu_max_num_threads) if on_cpu else 1)
        self.nl = PairList(n, npairs, model.skin, self.grid, regions=regions, block=CPU_BLOCK)
        self.nz = model.dims[2]
        self._list_n = -1            # active count of the last step (a new count forces a list rebuild)
        self._need = True            # host side: rebuild the list before the next step
        # CPU: below this many active grains the loops run serially on the calling thread (module docstring)
        self.serial_below = (0 if not self.step_loops else
                             (1 << 30) if min(cfg.cpu_max_num_threads, os.cpu_count() or 1) <= 1 else SERIAL_BELOW)
        # Taichi's CPU pool runs at most one worker a logical CPU (std::thread::hardware_concurrency): the team
        # loop's blocks must all run at once (runtime.init caps the threads there too)
        self.threads = min(int(cfg.cpu_max_num_threads), os.cpu_count() or 1) if on_cpu else 1
        if self.lanes:      # per CPU thread: each lane's results of a chunk (_pair_lanes)
            # thread t's rows are 2t + 1 (buf) and t + 1 (q, i): rows between and around them are padding, so that
            # no cache line is written by two threads or shared with another field (the barrier counter)
            self.lane_buf = ti.field(float, (2 * self.threads + 1) * 11 * max(self.nlanes, self.team_lanes))
            self.lane_q = ti.field(ti.i32, (self.threads + 2, self.lane_cap + 16))
            self.lane_i = ti.field(ti.i32, (self.threads + 2, self.lane_cap + 16))
            self.lane_dv = ti.field(float, (self.threads + 2, 3, self.lane_cap + 16))   # d of each listed contact
            self.ncon = ti.field(ti.i32, n)              # contacts each grain owned in its last pass 1
            if self.rotation:   # per pair: -r_j / |d| of the partner's torque, so that pass 2 takes no root
                self.rfac = ti.field(float, npairs)
        self.team = ti.field(ti.i32, 4)     # barrier count, steps done, barrier timeout, go (_steps_team, _step)
        self.taken = ti.field(ti.i64, 24)   # grains taken so far in each pass of a team step (_take)
        # spatial sort (SORT_FROM): slot k holds grain ident[k]; perm[k] = the slot it came from at the last sort
        self.ident = ti.field(ti.i32, n)
        self.perm = ti.field(ti.i32, n)
        self.sort_count = ti.field(ti.i32, 2 * self.grid.cell_count_total + 1)   # bins of _sort, + 1
        # the sort's counting sort is serial: one thread on a GPU, every SORT_EVERY steps; off there until a
        # parallel one is built and measured (no GPU was lent to measure either)
        self.sort_from = SORT_FROM if self.step_loops else 1 << 30
        self.sort_every = SORT_EVERY
        self._sorted_n = 0          # slots below this may hold other grains than their own (0: identity)
        self._sorted_at = 0         # steps_done at the last sort
        self.sorts = 0
        # the per-grain state that lives from step to step, renumbered by a sort (the rest each step recomputes)
        self._sorted_vec = [self.x, self.v] + [getattr(self, a) for a in (
            "w", "spring_wall", "spring_base", "roll_wall", "roll_base") if hasattr(self, a)]
        self._sorted_scalar = [self.radius, self.mass] + ([self.inv_inertia] if self.rotation else [])
        self.steps_done = 0
        self._upload(model)

    def _upload(self, m: Model):
        par = np.zeros(P_COUNT)
        gdir = np.asarray(m.gravity_dir, float)
        par[P_GX], par[P_GY] = m.gravity * gdir[0], m.gravity * gdir[1]
        par[P_GZ] = -m.gravity if not self.tilted else m.gravity * gdir[2]
        par[P_CAP] = m.scene.effects.attraction_cap
        par[P_DRAG] = m.scene.effects.air_drag
        par[P_R] = m.tube_radius
        par[P_ZB] = m.base_z
        par[P_TOP] = m.base_z + m.scene.silo.height
        par[P_KNA], par[P_KNB] = m.kn_a, m.kn_b
        par[P_KT], par[P_ETAT] = m.kt_ratio, m.etat_ratio
        for k, name in enumerate(PAIRS):
            par[P_ZETA + k] = m.pairs[name].zeta
            par[P_MU + k] = m.pairs[name].friction
            par[P_MUR + k] = m.pairs[name].rolling_friction
            par[P_ESTAR + k] = m.e_star[name]
            par[P_GSTAR + k] = m.g_star[name]
        self.par.from_numpy(par.astype(self.par.to_numpy().dtype))
        self.pos64.from_numpy(np.array([par[P_R], par[P_ZB], par[P_TOP]], dtype=np.float64))
        self.ident.from_numpy(np.arange(self.capacity, dtype=np.int32))
        self._sorted_n = 0
        if self.wall_history:
            self.whist.fill(H_WALL | H_BASE)
        self.radius.from_numpy(m.radius.astype(self.radius.to_numpy().dtype))
        self.mass.from_numpy(m.mass.astype(self.mass.to_numpy().dtype))
        if self.rotation:
            self.inv_inertia.from_numpy((1.0 / (0.4 * m.mass * m.radius ** 2)).astype(
                self.inv_inertia.to_numpy().dtype))

    # ------------------------------------------------------------------ host API
    def set_base_z(self, z: float):
        self.par[P_ZB] = z
        self.pos64[1] = z

    def insert(self, start, pos, vel):
        """Place grains start .. start+len(pos)-1 at rest-spin with the given positions and velocities.  After a
        spatial sort, only new grains may be inserted (start at or above the sorted ones); ``set_state``
        renumbers everything back first."""
        if start < self._sorted_n:
            raise ValueError(f"insert at grain {start}: grains below {self._sorted_n} are renumbered by the "
                             f"spatial sort; insert new grains from {self._sorted_n} on, or use set_state")
        self._insert(start, len(pos), np.ascontiguousarray(pos, dtype=np.float64),
                     np.ascontiguousarray(vel, dtype=np.float64))
        self._need = True

    @ti.kernel
    def _insert(self, start: ti.i32, count: ti.i32, pos: ti.types.ndarray(), vel: ti.types.ndarray()):
        for k in range(count):
            i = start + k
            self.x[i] = ti.Vector([pos[k, 0], pos[k, 1], pos[k, 2]], dt=ti.f64)
            self.v[i] = ti.Vector([vel[k, 0], vel[k, 1], vel[k, 2]], dt=float)
            if ti.static(self.rotation):
                self.w[i] = ti.Vector([0.0, 0.0, 0.0], dt=float)
            if ti.static(self.rolling):
                self.roll_wall[i] = ti.Vector([0.0, 0.0, 0.0], dt=float)
                self.roll_base[i] = ti.Vector([0.0, 0.0, 0.0], dt=float)
            if ti.static(self.wall_friction):
                self.spring_wall[i] = ti.Vector([0.0, 0.0, 0.0], dt=float)
            if ti.static(self.base_friction):
                self.spring_base[i] = ti.Vector([0.0, 0.0, 0.0], dt=float)
        self.nl.forget(start, count, self.capacity)

    def set_state(self, x, v, w=None):
        """Overwrite the whole state (tests and benchmarks); history is cleared and the grains take their own
        slots again (no spatial sort in effect until the next)."""
        n = len(x)
        if self._sorted_n:
            self._upload(self.model)     # radius, mass, inertia back in id order; ident the identity
        self.insert(0, x, v)
        if w is not None and self.rotation:
            wf = self.w.to_numpy()
            wf[:n] = w
            self.w.from_numpy(wf)

    def set_active_height(self, z_top: float):
        """Grains are expected below z_top: the grid is built over the cell layers up to there only."""
        self.nz = self.grid.layers_below(z_top)

    def step(self, n_active: int, dt: float, steps: int = 1):
        nz = self.nz
        if n_active != self._list_n:
            self._need = True
            self._list_n = n_active
        serial = n_active < self.serial_below
        if serial and self.step_loops:      # many steps per launch, up to the next rebuild (_steps_serial)
            left = steps
            while left > 0:
                if self._need:
                    self._build_list(n_active, nz, True, steps - left)
                r = self._steps_serial(n_active, dt, left)
                left -= r >> 1
                self._need = (r & 1) != 0
        elif self.step_loops:               # one parallel loop for many steps (_steps_team)
            left = steps
            while left > 0:
                if self._need:
                    self._build_list(n_active, nz, False, steps - left)
                r = self._steps_team(n_active, dt, left)
                if r & 2:
                    raise RuntimeError(f"a thread barrier of the step loop waited more than {SPIN_MAX} polls "
                                       f"for the other {self.threads - 1} CPU thread(s); rerun with --threads 1")
                left -= r >> 2
                self._need = (r & 1) != 0
        else:                               # one launch a step, read back once a batch (_step)
            done = 0
            while done < steps:
                if self._need:
                    self._build_list(n_active, nz, serial, done)
                batch = min(self.step_batch, steps - done)
                for k in range(batch):
                    self._step(n_active, dt, serial, 1 if k == 0 else 0)
                r = self._step_result()
                done += r >> 1
                self._need = (r & 1) != 0
        self.steps_done += steps

    def _build_list(self, n: int, nz: int, serial: bool, done: int):
        """Rebuild the Verlet list (due now), renumbering the grains into cell order first when a sort is due
        (SORT_FROM); ``done``: steps of the current ``step`` call so far."""
        now = self.steps_done + done
        if n >= self.sort_from and (n != self._sorted_n or now - self._sorted_at >= self.sort_every):
            self._sort(n, nz)
            self._rebuild_sorted(n, nz, serial)
            self._sorted_n = max(self._sorted_n, n)
            self._sorted_at = now
            self.sorts += 1
        else:
            self._rebuild(n, nz, serial)

    def rebuild_neighbours(self):
        """Rebuild the Verlet list at the next step whatever the grains' motion (tests)."""
        self._need = True

    def _owned(self, n: int):
        """(owner, partner, absolute slot) of every pair of the current list, as numpy arrays; owner and
        partner are the grains' slots (``_ids()`` maps them to grain ids)."""
        start, cnt = self.nl.own_start.to_numpy()[:n], self.nl.own_cnt.to_numpy()[:n]
        pj = self.nl.pj.to_numpy()
        owner = np.repeat(np.arange(n), cnt)
        slot = np.concatenate([np.arange(s, s + c) for s, c in zip(start, cnt)] or [np.zeros(0, int)])
        return owner, pj[slot], slot

    def neighbour_pairs(self, n: int) -> set:
        """{(i, j)} of the current Verlet list, both orders, in grain ids (tests)."""
        owner, partner, _ = self._owned(n)
        ids = self._ids()
        owner, partner = ids[owner], ids[partner]
        return {(int(i), int(j)) for i, j in zip(owner, partner)} | {(int(j), int(i)) for i, j in zip(owner, partner)}

    def pair_history(self, n: int, name: str = "spring") -> dict:
        """{(i, j): the pair's tangential spring (``spring``) or rolling angle (``roll``), i < j}, for the listed
        pairs where it is not zero (tests); {} when the effect is off.  In grain ids, seen from grain i (the
        owner slot keeps it seen from itself: the other way round it changes sign)."""
        if not hasattr(self, name):
            return {}
        owner, partner, slot = self._owned(n)
        ids = self._ids()
        h = getattr(self, name).to_numpy()
        out = {}
        for a, b, q in zip(ids[owner], ids[partner], slot):
            if np.any(h[q] != 0):
                out[(int(a), int(b)) if a < b else (int(b), int(a))] = h[q] if a < b else -h[q]
        return out

    def _ids(self) -> np.ndarray:
        """ident: the grain in each slot (the identity unless a spatial sort is in effect)."""
        return self.ident.to_numpy() if self._sorted_n else np.arange(self.capacity)

    def grain_field(self, name: str, n: int) -> np.ndarray:
        """A per-grain field (``x``, ``v``, ``spring_wall``, ...) of grains 0 .. n-1, in grain id order whatever
        the spatial sort has done to the slots."""
        a = getattr(self, name).to_numpy()
        if not self._sorted_n:
            return a[:n]
        out = np.empty_like(a)
        out[self.ident.to_numpy()] = a
        return out[:n]

    def positions(self, n: int) -> np.ndarray:
        return self.grain_field("x", n)

    def velocities(self, n: int) -> np.ndarray:
        return self.grain_field("v", n)

    def spins(self, n: int) -> np.ndarray:
        return self.grain_field("w", n) if self.rotation else np.zeros((n, 3))

    def forces(self, n: int) -> np.ndarray:
        return self.grain_field("f", n)

    def wall_forces(self, n):
        """(vertical force of the base on the grains, vertical force of the side wall on the grains), N."""
        if not self.sensors:
            raise RuntimeError("this Engine was built with sensors=False: no wall forces are kept")
        self._sum_wall(n)
        s = self.sums.to_numpy()
        return float(s[0]), float(s[1])

    def diagnostics(self, n: int) -> dict:
        self._diagnose(n)
        d = self.diag.to_numpy()
        ids = self._ids()
        for k in (D_OVERLAP_I, D_NONFINITE_I, D_OUTSIDE_I):     # slots -> grain ids
            d[k] = ids[int(d[k])]
        return {"e_kin": d[D_EK], "e_pot": d[D_EP], "nonfinite": int(d[D_NONFINITE]),
                "outside": int(d[D_OUTSIDE]), "max_overlap_ratio": d[D_OVERLAP],
                "max_overlap_grain": int(d[D_OVERLAP_I]), "v_max": d[D_VMAX],
                "z_top": d[D_ZTOP],
                "nonfinite_grain": int(d[D_NONFINITE_I]), "outside_grain": int(d[D_OUTSIDE_I]),
                **self.neighbour_stats()}

    def neighbour_stats(self) -> dict:
        """Verlet-list counters: rebuilds so far, steps per rebuild, overflow (more pairs within the cutoff
        than the list holds: the guards stop the run), its capacity in pairs, the most pairs needed so far and
        the pairs of the last build."""
        st = self.nl.state.to_numpy()
        builds = int(st[S_BUILDS])
        return {"neighbour_rebuilds": builds, "steps": self.steps_done,
                "neighbour_interval": self.steps_done / builds if builds else float("nan"),
                "neighbour_overflow": int(st[S_OVERFLOW]), "neighbour_capacity": self.nl.pairs,
                "neighbour_needed": int(st[S_MAX]), "neighbour_pairs": int(st[S_LAST]),
                "neighbour_skin": self.nl.skin}

    # ------------------------------------------------------------------ kernels
    @ti.kernel
    def _sum_wall(self, n: ti.i32):
        """Sums in local f64 accumulators in a serial loop (exact order, any backend: on Vulkan an f64 ``+=`` on a
        field is an atomic add that rounds the addend to f32, serial loop or not; docs/performance.md)."""
        for k in range(4):
            self.sums[k] = 0.0
        if ti.static(self.sensors):
            ti.loop_config(serialize=True)
            for _ in range(1):
                base = ti.f64(0.0)
                wall = ti.f64(0.0)
                for i in range(n):
                    base += self.base_fz[i]
                    wall += self.wall_fz[i]
                self.sums[0] = base
                self.sums[1] = wall

    @ti.kernel
    def _diagnose(self, n: ti.i32):
        """Energies, counts and extremes of the first n grains, in one serial loop with local accumulators (see
        ``_sum_wall``): the same order, the same bits, on every backend."""
        ti.loop_config(serialize=True)
        for _ in range(1):
            e_kin = ti.f64(0.0)
            e_pot = ti.f64(0.0)
            nonfinite = ti.f64(0.0)
            nonfinite_i = ti.f64(0.0)
            outside = ti.f64(0.0)
            outside_i = ti.f64(0.0)
            ovl_max = ti.f64(0.0)
            ovl_i = ti.f64(0.0)
            v_max = ti.f64(0.0)
            z_top = ti.f64(0.0)
            for i in range(n):
                xi = self.x[i]
                vi = self.v[i]
                m = self.mass[i]
                ek = 0.5 * m * vi.dot(vi)
                if ti.static(self.rotation):
                    wi = self.w[i]
                    ek += 0.5 * wi.dot(wi) / self.inv_inertia[i]
                e_kin += ek
                e_pot += m * (-self.par[P_GZ]) * (xi[2] - self.pos64[1])
                finite = 1
                for c in ti.static(range(3)):
                    if not (ti.abs(xi[c]) < 1e30 and ti.abs(vi[c]) < 1e30):  # NaN compares false
                        finite = 0
                if finite == 0:
                    if nonfinite == 0.0:
                        nonfinite_i = i
                    nonfinite += 1.0
                rho = ti.sqrt(xi[0] * xi[0] + xi[1] * xi[1])
                if rho > self.pos64[0] or xi[2] < self.pos64[1] - self.radius[i] or xi[2] > self.pos64[2]:
                    if outside == 0.0:
                        outside_i = i
                    outside += 1.0
                if self.overlap[i] > ovl_max:
                    ovl_max = self.overlap[i]
                    ovl_i = i
                sp = vi.norm()
                if sp > v_max:
                    v_max = sp
                top = xi[2] + self.radius[i]
                if top > z_top:
                    z_top = top
            self.diag[D_EK] = e_kin
            self.diag[D_EP] = e_pot
            self.diag[D_NONFINITE] = nonfinite
            self.diag[D_NONFINITE_I] = nonfinite_i
            self.diag[D_OUTSIDE] = outside
            self.diag[D_OUTSIDE_I] = outside_i
            self.diag[D_OVERLAP] = ovl_max
            self.diag[D_OVERLAP_I] = ovl_i
            self.diag[D_VMAX] = v_max
            self.diag[D_ZTOP] = z_top

    @ti.kernel
    def _rebuild(self, n: ti.i32, nz: ti.i32, serial: ti.template()):
        self.nl.rebuild(self.x, self.radius, n, nz, self._spring, self._roll, self.fpair, self._mpair,
                        self.grain_friction, self.rolling, serial, self.perm, False)

    @ti.kernel
    def _rebuild_sorted(self, n: ti.i32, nz: ti.i32, serial: ti.template()):
        """The rebuild after ``_sort``: each pair's history is looked up under the slots its grains had before."""
        self.nl.rebuild(self.x, self.radius, n, nz, self._spring, self._roll, self.fpair, self._mpair,
                        self.grain_friction, self.rolling, serial, self.perm, True)

    @ti.kernel
    def _sort(self, n: ti.i32, nz: ti.i32):
        """Renumber the first n grains in the order of thin layers: bins one cell wide in x and y and half a
        cell high, x fastest, then y, then z (a serial counting sort, stable: the same on any thread count);
        slot k takes the state of slot perm[k].  Half-cell layers measured 5-20 % faster than whole cells on a
        settled 50k packing (docs/performance.md).  The pair list still refers to the old slots;
        ``_rebuild_sorted`` follows at once.  Copies go through x_old (scratch between steps)."""
        nx = self.grid.shape[0]
        ny = self.grid.shape[1]
        bins = nx * ny * 2 * nz
        z0 = self.grid.geom[2]
        inv_half = 2.0 * self.grid.geom[5]
        ti.loop_config(serialize=True)
        for b in range(bins + 1):
            self.sort_count[b] = 0
        ti.loop_config(serialize=True)
        for i in range(n):
            c = self.grid.cell_coords(self.x[i])
            zs = ti.min(ti.max(ti.cast(ti.floor((self.x[i][2] - z0) * inv_half), ti.i32), 0), 2 * nz - 1)
            key = (zs * ny + c[1]) * nx + c[0]
            self.grid.cell_of[i] = key
            self.sort_count[key + 1] += 1
        ti.loop_config(serialize=True)
        for b in range(bins):
            self.sort_count[b + 1] += self.sort_count[b]
        ti.loop_config(serialize=True)
        for i in range(n):
            key = self.grid.cell_of[i]
            self.perm[self.sort_count[key]] = i
            self.sort_count[key] += 1
        for a in ti.static(self._sorted_vec):
            for k in range(n):
                self.x_old[k] = ti.cast(a[self.perm[k]], ti.f64)
            for k in range(n):
                a[k] = ti.cast(self.x_old[k], a.dtype)
        for a in ti.static(self._sorted_scalar):
            for k in range(n):
                self.x_old[k][0] = ti.cast(a[self.perm[k]], ti.f64)
            for k in range(n):
                a[k] = ti.cast(self.x_old[k][0], a.dtype)
        for k in range(n):
            self.nl.new_cnt[k] = self.ident[self.perm[k]]
            if ti.static(self.wall_history):      # not renumbered: every history may be non-zero
                self.whist[k] = ti.cast(H_WALL | H_BASE, self._hist_t)
        for k in range(n):
            self.ident[k] = self.nl.new_cnt[k]

    @ti.kernel
    def _step(self, n: ti.i32, dt: float, serial: ti.template(), first: ti.i32):
        """One step in parallel loops (off the CPU), unless a list rebuild is due: then nothing (the loops run
        over an empty range).  ``first``: the first launch of a batch, which zeroes the count of steps done.
        The host launches up to STEP_BATCH of these and reads the count and the rebuild flag once
        (``_step_result``), not after every step: a read-back waits for the device."""
        if first != 0:
            self.team[T_DONE] = 0
        self.team[T_GO] = 1 - self.nl.state[S_NEED]
        m = n * self.team[T_GO]
        self._pairs(m, dt, serial, 0)
        self._gather_integrate(m, dt, serial, 1, 0)
        ti.loop_config(serialize=serial)
        for i in range(m):      # the step's positions, from the buffer pass 2 wrote (see _xr)
            self.x[i] = self.x_old[i]
        self.team[T_DONE] += self.team[T_GO]

    @ti.kernel
    def _step_result(self) -> ti.i32:
        """2 x the steps the batch of ``_step`` launches did + 1 if a list rebuild is due."""
        return self.team[T_DONE] * 2 + self.nl.state[S_NEED]

    @ti.kernel
    def _steps_team(self, n: ti.i32, dt: float, count: ti.i32) -> ti.i32:
        """Up to ``count`` steps in one parallel loop: one block per CPU thread, each taking ranges of grains
        (``_take``: contiguous, smaller as fewer are left) through pass 1 until none is left, a barrier, pass 2
        likewise, a barrier, and so on, until the step that makes a list rebuild due (every block reads the flag
        after the barrier: they stop together).  Which thread steps a grain never changes its arithmetic: the
        same per-grain arithmetic as ``_step``, the same bits.  Returns 4 x steps done + 2 (a barrier timed
        out) + 1 (a rebuild is due)."""
        for c in ti.static((T_BAR, T_DONE, T_TIMEOUT)):
            self.team[c] = 0
        for c in ti.static((T_CHUNK1, T_CHUNK2)):
            self.taken[c] = ti.i64(0)
        for k in range(self.threads * CPU_BLOCK):
            if k % CPU_BLOCK == 0:
                t = k // CPU_BLOCK
                lo = t * n // self.threads
                hi = (t + 1) * n // self.threads
                kna = self.par[P_KNA]
                knb = self.par[P_KNB]
                big_r = self.pos64[0]
                z_base = self.pos64[1]
                gz = self.par[P_GZ]
                target = 0
                done = 0
                go = 1
                while go == 1 and done < count:
                    # pass 1, range by range: a thread slowed down (more contacts in its grains, or the machine's
                    # other load) takes fewer grains
                    g0, g1 = self._take(T_CHUNK1, t, n)
                    while g0 < g1:
                        if ti.static(self.lanes):
                            # one copy per thread with its scratch row a constant: with a run-time row LLVM's
                            # SLP vectorizer does not see the scratch stores as consecutive (measured: scalar)
                            self._pairs_lanes(g0, g1, dt, kna, knb, t, self.team_lanes, done % 2)
                        else:
                            for i in range(g0, g1):
                                self._pair_one(i, dt, kna, knb, done % 2)
                        g0, g1 = self._take(T_CHUNK1, t, n)
                    target += self.threads
                    self._barrier(target)
                    if t == 0:      # nobody takes a pass-1 range again before the next barrier
                        ti.atomic_and(self.taken[T_CHUNK1], ti.i64(0))
                    keep = ti.select(done == count - 1, 1, 0)     # the launch's last step (see _gather_one)
                    g0, g1 = self._take(T_CHUNK2, t, n)
                    while g0 < g1:
                        for i in range(g0, g1):
                            self._gather_one(i, dt, big_r, z_base, gz, keep, done % 2)
                        g0, g1 = self._take(T_CHUNK2, t, n)
                    target += self.threads
                    self._barrier(target)
                    if t == 0:
                        ti.atomic_and(self.taken[T_CHUNK2], ti.i64(0))
                    done += 1
                    if self.nl.state[S_NEED] != 0 or self.team[T_TIMEOUT] != 0:
                        go = 0
                if done % 2 == 1:       # the positions are in x_old: back to x (this block's grains; see _xr)
                    for i in range(lo, hi):
                        self.x[i] = self.x_old[i]
                if t == 0:
                    self.team[T_DONE] = done
        return self.team[T_DONE] * 4 + self.team[T_TIMEOUT] * 2 + self.nl.state[S_NEED]

    @ti.func
    def _take(self, slot, t, n):
        """The next range of grains g0..g1-1 for thread t in this pass (empty when none is left), from the grains
        taken so far (``taken[slot]``, zero at the pass's start): a quarter of what is left, at least
        TEAM_CHUNK_MIN.  Two threads: thread 0 takes from the front of the id range, thread 1 from the back, the
        two counts in one word (one atomic add sees both, so a range is cut back to what the other has not
        taken): each keeps to its end, where its cache holds the grains of the pass before, and they meet where
        the work is split evenly.  More threads: in turn from the front."""
        left = n - self._front(self.taken[slot]) - self._back(self.taken[slot])
        size = ti.max(TEAM_CHUNK_MIN, left // TEAM_GUIDE)
        g0 = 0
        g1 = 0
        if ti.static(self.threads == 2 and self.take_ends):
            old = ti.atomic_add(self.taken[slot], ti.select(t == 0, ti.i64(size), ti.i64(size) << 32))
            f = self._front(old)
            b = self._back(old)
            if t == 0:
                g0 = f
                g1 = ti.min(f + size, n - b)
            else:
                g0 = ti.max(n - b - size, f)
                g1 = n - b
        else:
            g0 = ti.cast(ti.atomic_add(self.taken[slot], ti.i64(size)), ti.i32)
            g1 = ti.min(g0 + size, n)
        return g0, ti.max(g0, g1)

    @ti.func
    def _front(self, w):
        return ti.cast(w & ti.i64(0xFFFFFFFF), ti.i32)

    @ti.func
    def _back(self, w):
        return ti.cast(w >> 32, ti.i32)

    @ti.func
    def _barrier(self, target):
        """Wait until every block has arrived ``target / threads`` times (atomics: sequentially consistent, so
        the stores of the pass before are visible to every block after it)."""
        ti.atomic_add(self.team[T_BAR], 1)
        polls = 0
        while ti.atomic_add(self.team[T_BAR], 0) < target and polls < SPIN_MAX:
            polls += 1
        if polls >= SPIN_MAX:
            self.team[T_TIMEOUT] = 1

    @ti.kernel
    def _steps_serial(self, n: ti.i32, dt: float, count: ti.i32) -> ti.i32:
        """Up to ``count`` steps on the calling thread in one launch (a launch and its return cost 20-30 us
        here, a tenth of a 2k-grain step), stopping after the step that makes a list rebuild due.  Returns
        2 x steps done + (1 if a rebuild is due).  The same loops in the same order as ``_step``: the same bits."""
        done = 0
        need = 0
        ti.loop_config(serialize=True)
        for _ in range(1):
            while done < count and need == 0:
                self._fused(n, dt, ti.select(done == count - 1, 1, 0), done % 2)
                done += 1
                need = self.nl.state[S_NEED]
            if done % 2 == 1:        # the positions are in x_old: back to x (see _xr)
                for i in range(n):
                    self.x[i] = self.x_old[i]
        return done * 2 + need

    @ti.func
    def _fused(self, n, dt, keep, p):
        """One step on the calling thread, both passes chunk by chunk: pass 1 of grains c .. c + FUSE_CHUNK - 1,
        then pass 2 of the same grains while their data are in cache (two sweeps over every grain's data before:
        at 1M loose grains the step is limited by memory traffic).  Valid in this order because a grain receives
        only pairs owned by lower ids (their pass 1 is done: this chunk or an earlier one), and pass 1 reads the
        velocity, spin and position of higher ids only (not yet moved; pass 2 writes the other position buffer).
        The same arithmetic in the same order per grain as ``_pairs`` then ``_gather_integrate``: the same bits."""
        kna = self.par[P_KNA]
        knb = self.par[P_KNB]
        big_r = self.pos64[0]
        z_base = self.pos64[1]
        gz = self.par[P_GZ]
        c = 0
        while c < n:
            e = ti.min(c + FUSE_CHUNK, n)
            if ti.static(self.lanes):
                self._pairs_lanes(c, e, dt, kna, knb, 0, self.nlanes, p)
            else:
                for i in range(c, e):
                    self._pair_one(i, dt, kna, knb, p)
            for i in range(c, e):
                self._gather_one(i, dt, big_r, z_base, gz, keep, p)
            c = e

    @ti.func
    def _law(self, nrm, delta, v_c, m_eff, r_eff, k_n, pair: ti.template(), s_old, dt, friction: ti.template()):
        """The scene's contact law for one contact of pair type ``pair`` (GG, GW or GB)."""
        force = ti.Vector([0.0, 0.0, 0.0], dt=float)
        s_new = ti.Vector([0.0, 0.0, 0.0], dt=float)
        f_n = 0.0
        if ti.static(self.hertz):
            force, s_new, f_n = hertz_force(nrm, delta, v_c, m_eff, r_eff, self.par[P_ESTAR + pair],
                                            self.par[P_GSTAR + pair], self.par[P_ZETA + pair],
                                            self.par[P_MU + pair], s_old, dt, self.par[P_CAP], friction,
                                            self.cap)
        else:
            force, s_new, f_n = linear_force(nrm, delta, v_c, m_eff, k_n, self.par[P_ZETA + pair],
                                             self.par[P_KT], self.par[P_ETAT], self.par[P_MU + pair], s_old,
                                             dt, self.par[P_CAP], friction, self.cap)
        return force, s_new, f_n

    @ti.func
    def _k_t(self, delta, r_eff, k_n, pair: ti.template()):
        """Tangential stiffness of the scene's law (the rolling spring is k_t R*^2)."""
        k_t = 0.0
        if ti.static(self.hertz):
            k_t = 8.0 * self.par[P_GSTAR + pair] * ti.sqrt(r_eff * delta)
        else:
            k_t = self.par[P_KT] * k_n
        return k_t

    @ti.func
    def _wall(self, i, nrm, delta, vi, wi, ri, mi, pair: ti.template(), spring: ti.template(),
              friction: ti.template(), roll: ti.template(), dt):
        """Force and torque on grain i from a wall (side or base) it overlaps by delta > 0."""
        kna = self.par[P_KNA]
        knb = self.par[P_KNB]
        v_c = vi
        if ti.static(self.rotation):
            v_c -= ri * wi.cross(nrm)
        s_old = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if ti.static(friction):
            s_old = spring[i]
        k_n = kna * 2.0 * ri + knb
        force, s_new, f_n = self._law(nrm, delta, v_c, mi, ri, k_n, pair, s_old, dt, friction)
        if ti.static(friction):
            spring[i] = s_new
        tq = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if ti.static(self.rotation):
            tq = (-ri * nrm).cross(force)
            if ti.static(self.rolling):
                m_r, th_new = rolling_torque(nrm, wi, roll[i], f_n, self.par[P_MUR + pair], ri,
                                             self._k_t(delta, ri, k_n, pair),
                                             1.0 / (1.0 / self.inv_inertia[i] + mi * ri * ri), dt)
                roll[i] = th_new
                tq += m_r
        return force, tq

    @ti.func
    def _grain(self, i):
        """Velocity, radius, mass and spin (zero without rotation) of grain i."""
        wi = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if ti.static(self.rotation):
            wi = self.w[i]
        return self.v[i], self.radius[i], self.mass[i], wi

    @ti.func
    def _pairs(self, n, dt, serial: ti.template(), p):
        """Pass 1: each grain evaluates the pairs it owns, keeps their forces in the pair slots, and sums them
        (with their torques) as the first part of its own force."""
        kna = self.par[P_KNA]
        knb = self.par[P_KNB]
        if ti.static(self.lanes and serial):     # one thread: lane scratch 0
            ti.loop_config(serialize=True)
            for _ in range(1):
                self._pairs_lanes(0, n, dt, kna, knb, 0, self.nlanes, p)
        else:
            ti.loop_config(serialize=serial)
            for i in range(n):
                self._pair_one(i, dt, kna, knb, p)

    @ti.func
    def _pair_one(self, i, dt, kna, knb, p):
        """Pass 1 for grain i (positions in buffer ``p``, see ``_xr``)."""
        xi = self._xr(p, i)
        vi, ri, mi, wi = self._grain(i)
        fi = ti.Vector([0.0, 0.0, 0.0], dt=float)
        ti_ = ti.Vector([0.0, 0.0, 0.0], dt=float)
        ovl = 0.0
        ncon = 0
        lo = self.nl.own_start[i]
        for q in range(lo, lo + self.nl.own_cnt[i]):
            j = self.nl.pj[q]
            d = ti.cast(xi - self._xr(p, j), float)      # relative vector in f64, then cast
            dist2 = d.dot(d)
            rj = self.radius[j]
            rs = ri + rj
            if dist2 < rs * rs and dist2 > 0.0:
                ncon += 1
                dist = ti.sqrt(dist2)
                nrm = d * (1.0 / dist)
                delta = rs - dist
                ovl = ti.max(ovl, delta / ti.min(ri, rj))   # the pair's ratio, for both grains
                mj = self.mass[j]
                m_eff = mi * mj / (mi + mj)
                k_n = kna * rs + knb
                v_c = vi - self.v[j]
                if ti.static(self.rotation):
                    v_c -= (ri * wi + rj * self.w[j]).cross(nrm)
                s_old = ti.Vector([0.0, 0.0, 0.0], dt=float)
                if ti.static(self.grain_friction):
                    s_old = self.spring[q]
                r_eff = ri * rj / rs
                force, s_new, f_n = self._law(nrm, delta, v_c, m_eff, r_eff, k_n, GG, s_old, dt,
                                              self.grain_friction)
                if ti.static(self.grain_friction):
                    self.spring[q] = s_new
                self.fpair[q] = force
                if ti.static(self.lanes and self.rotation):     # pass 2's factor (see _lanes_law)
                    self.rfac[q] = -rj / dist         # = pass 2's -r / sqrt(max(d.d, TINY)): d.d > TINY here
                fi += force
                if ti.static(self.rotation):
                    ti_ += (-ri * nrm).cross(force)
                if ti.static(self.rolling):
                    m_r, th_new = rolling_torque(nrm, wi - self.w[j], self.roll[q], f_n,
                                                 self.par[P_MUR + GG], r_eff, self._k_t(delta, r_eff, k_n, GG),
                                                 1.0 / (1.0 / self.inv_inertia[i] + mi * ri * ri)
                                                 + 1.0 / (1.0 / self.inv_inertia[j] + mj * rj * rj), dt)
                    self.roll[q] = th_new
                    self.mpair[q] = m_r
                    ti_ += m_r
            else:       # not touching: the contact (if there was one) has ended and forgets its history
                self.fpair[q] = ti.Vector([0.0, 0.0, 0.0], dt=float)   # pass 2 adds it unread
                if ti.static(self.lanes and self.rotation):
                    self.rfac[q] = 0.0
                if ti.static(self.grain_friction):
                    self.spring[q] = ti.Vector([0.0, 0.0, 0.0], dt=float)
                if ti.static(self.rolling):
                    self.roll[q] = ti.Vector([0.0, 0.0, 0.0], dt=float)
                    self.mpair[q] = ti.Vector([0.0, 0.0, 0.0], dt=float)
        self.f[i] = fi
        self.overlap[i] = ovl
        if ti.static(self.rotation):
            self.tq[i] = ti_
        if ti.static(self.lanes):       # pass 2 reads the sums only of a grain that owned a contact
            self.ncon[i] = ncon

    @ti.func
    def _pairs_lanes(self, g0, g1, dt, kna, knb, t, w: ti.template(), p):
        """Pass 1 for grains g0..g1-1 on CPU thread t, the contact law ``w`` contacts at a time.  Blocks of
        grains: (1) each grain's owned pairs are tested for contact in order and the touching ones listed
        (``lane_q``/``lane_i``, thread t's scratch; a pair not touching gets zero force and loses its history);
        (2) the listed contacts, ``w`` at a time: the loads of all lanes, each lane's law in straight-line code
        (selects for branches) with its results stored to consecutive scratch slots (``lane_buf``: LLVM's SLP
        vectorizer packs such stores and the expression trees behind them into SIMD registers), then each
        contact's force and history to its pair slot and its force, torque and overlap ratio to its owner's sums,
        in list order.  The same arithmetic per pair and the same order of the sums as ``_pair_one``: the same
        bits."""
        zero = ti.Vector([0.0, 0.0, 0.0], dt=float)
        zeta = self.par[P_ZETA + GG]
        kt_r = self.par[P_KT]
        et_r = self.par[P_ETAT]
        mu = self.par[P_MU + GG]
        cap_v = self.par[P_CAP]
        e_star = self.par[P_ESTAR + GG]
        g_star = self.par[P_GSTAR + GG]
        # thread t's scratch: 11 rows of w slots; t bounded so that LLVM sees b + k as consecutive slots
        b = (ti.min(ti.max(t, 0), 1023) * 2 + 1) * (11 * w)
        g = g0
        while g < g1:
            m = 0
            # whole rows into the block while they fit; a row longer than half the scratch (no packing of
            # sane grains has one) takes the scalar path, the same bits
            while g < g1 and m + self.nl.own_cnt[ti.max(ti.min(g, g1 - 1), 0)] <= self.lane_cap:
                i = g
                lo = self.nl.own_start[i]
                hi = lo + self.nl.own_cnt[i]
                if hi - lo > self.lane_cap // 2:
                    self._pair_one(i, dt, kna, knb, p)
                else:
                    m0 = m
                    if hi > lo:     # (a grain that owns no pair loads nothing: memory traffic at 1M)
                        xi = self._xr(p, i)
                        ri = self.radius[i]
                        for q in range(lo, hi):
                            j = self.nl.pj[q]
                            d = ti.cast(xi - self._xr(p, j), float)
                            dist2 = d.dot(d)
                            rs = ri + self.radius[j]
                            touch = (dist2 < rs * rs) & (dist2 > 0.0)
                            self.lane_q[t + 1, m] = q
                            self.lane_i[t + 1, m] = i
                            for c in ti.static(range(3)):   # the law loads d from here, lanes in one vector
                                self.lane_dv[t + 1, c, m] = d[c]
                            m += ti.select(touch, 1, 0)
                            # stored whether touching or not (a touching pair's are overwritten by the read-back
                            # below): storing only slots not already zero, behind a branch, measured 1.15-1.25x
                            # slower on a settled 50k packing and no faster on a loose 1M cloud
                            self.fpair[q] = zero
                            if ti.static(self.rotation):
                                self.rfac[q] = 0.0
                            if ti.static(self.grain_friction):
                                self.spring[q] = ti.select(touch, self.spring[q], zero)
                    if self.ncon[i] != m - m0:
                        self.ncon[i] = m - m0
                    if m > m0:      # the sums the read-back adds to (a grain with none: pass 2 starts from zero)
                        self.f[i] = zero
                        self.overlap[i] = 0.0
                        if ti.static(self.rotation):
                            self.tq[i] = zero
                g += 1
            if m == 0 and g < g1 and self.nl.own_cnt[g] > self.lane_cap:
                self._pair_one(g, dt, kna, knb, p)   # a row longer than the whole scratch
                g += 1
            base = 0
            while base < m:
                self._lanes_law(base, m, dt, kna, knb, t, w, zeta, kt_r, et_r, mu, cap_v, e_star, g_star)
                for l in ti.static(range(w)):
                    if base + l < m:
                        q = self.lane_q[t + 1, base + l]
                        i = self.lane_i[t + 1, base + l]
                        force = ti.Vector([self.lane_buf[b + (c) * w + l] for c in ti.static(range(3))])
                        self.fpair[q] = force
                        if ti.static(self.grain_friction):
                            self.spring[q] = ti.Vector([self.lane_buf[b + (3 + c) * w + l]
                                                        for c in ti.static(range(3))])
                        # plain load and store, not +=: a += on a field is an atomic add in a parallel loop
                        # (a compare-and-swap loop for f64: it halved the team loop's speed); grain i is this
                        # thread's alone
                        self.f[i] = self.f[i] + force
                        if ti.static(self.rotation):
                            self.tq[i] = self.tq[i] + ti.Vector([self.lane_buf[b + (6 + c) * w + l]
                                                                 for c in ti.static(range(3))])
                        self.overlap[i] = ti.max(self.overlap[i], self.lane_buf[b + (9) * w + l])
                        if ti.static(self.rotation):
                            self.rfac[q] = self.lane_buf[b + 10 * w + l]
                base += w

    @ti.func
    def _lanes_law(self, base, m, dt, kna, knb, t, w: ti.template(), zeta, kt_r, et_r, mu, cap_v, e_star,
                   g_star):
        """The law of contacts base..base+w-1 of thread t's list (lanes past m repeat contact m-1), results
        to ``lane_buf[2 t + 1]``: loads first, then straight-line arithmetic per lane, then consecutive stores."""
        # thread t's scratch: 11 rows of w slots; t bounded so that LLVM sees b + k as consecutive slots
        b = (ti.min(ti.max(t, 0), 1023) * 2 + 1) * (11 * w)
        zero = ti.Vector([0.0, 0.0, 0.0], dt=float)
        dd = ti.Matrix([[0.0] * w for _ in ti.static(range(3))], dt=float)
        vv = ti.Matrix([[0.0] * w for _ in ti.static(range(3))], dt=float)
        ww = ti.Matrix([[0.0] * w for _ in ti.static(range(3))], dt=float)
        ss = ti.Matrix([[0.0] * w for _ in ti.static(range(3))], dt=float)
        rr = ti.Matrix([[0.0] * w for _ in ti.static(range(4))], dt=float)   # r_i, r_j, m_i, m_j
        for l in ti.static(range(w)):
            e = ti.min(base + l, m - 1)
            q = self.lane_q[t + 1, e]
            i = self.lane_i[t + 1, e]
            j = self.nl.pj[q]
            # d as the contact test formed it (the same bits), from consecutive scratch slots: a vector load
            # (slots past m hold stale finite values; those lanes are discarded)
            tt = ti.min(ti.max(t, 0), 1023) + 1
            d = ti.Vector([self.lane_dv[tt, c, base + l] for c in ti.static(range(3))])
            v_c = self.v[i] - self.v[j]
            wi = zero
            wj = zero
            if ti.static(self.rotation):
                wi = self.w[i]
                wj = self.w[j]
            s_old = zero
            if ti.static(self.grain_friction):
                s_old = self.spring[q]
            ri = self.radius[i]
            rj = self.radius[j]
            for c in ti.static(range(3)):
                dd[c, l] = d[c]
                vv[c, l] = v_c[c]
                ss[c, l] = s_old[c]
            rr[0, l] = ri
            rr[1, l] = rj
            rr[2, l] = self.mass[i]
            rr[3, l] = self.mass[j]
            if ti.static(self.rotation):
                wsum = ri * wi + rj * wj
                for c in ti.static(range(3)):
                    ww[c, l] = wsum[c]
        for l in ti.static(range(w)):
            d = ti.Vector([dd[0, l], dd[1, l], dd[2, l]], dt=float)
            ri = rr[0, l]
            rj = rr[1, l]
            mi = rr[2, l]
            mj = rr[3, l]
            dist = ti.sqrt(d.dot(d))
            nrm = d * (1.0 / dist)
            rs = ri + rj
            delta = rs - dist
            m_eff = mi * mj / (mi + mj)
            k_n = kna * rs + knb
            v_c = ti.Vector([vv[0, l], vv[1, l], vv[2, l]], dt=float)
            if ti.static(self.rotation):
                v_c -= ti.Vector([ww[0, l], ww[1, l], ww[2, l]], dt=float).cross(nrm)
            s_old = ti.Vector([ss[0, l], ss[1, l], ss[2, l]], dt=float)
            force = zero
            s_new = zero
            f_n = 0.0
            if ti.static(self.hertz):
                force, s_new, f_n = hertz_force(nrm, delta, v_c, m_eff, ri * rj / rs, e_star, g_star, zeta, mu,
                                                s_old, dt, cap_v, self.grain_friction, self.cap)
            else:
                force, s_new, f_n = linear_force(nrm, delta, v_c, m_eff, k_n, zeta, kt_r, et_r, mu, s_old, dt,
                                                 cap_v, self.grain_friction, self.cap)
            tq = (-ri * nrm).cross(force)
            for c in ti.static(range(3)):
                self.lane_buf[b + (c) * w + l] = force[c]
                self.lane_buf[b + (3 + c) * w + l] = s_new[c]
                self.lane_buf[b + (6 + c) * w + l] = tq[c]
            self.lane_buf[b + (9) * w + l] = delta / ti.min(ri, rj)
            if ti.static(self.rotation):    # what pass 2 computed from x_old, the same bits (d is exact, and
                # the contact test's d.d > 0 of touching grains is above TINY unless two centres are 1e-15 m apart)
                self.lane_buf[b + 10 * w + l] = -rj / dist

    @ti.func
    def _gather_integrate(self, n, dt, serial: ti.template(), keep, p):
        """Pass 2: each grain adds the negated forces of the pairs it receives (in ascending owner id), then
        the side wall and the base, and integrates (``keep``: see ``_gather_one``)."""
        big_r = self.pos64[0]
        z_base = self.pos64[1]
        gz = self.par[P_GZ]
        ti.loop_config(serialize=serial)
        for i in range(n):
            self._gather_one(i, dt, big_r, z_base, gz, keep, p)

    @ti.func
    def _forget(self, a: ti.template(), i):
        """a[i] := 0, written only where some component is not zero (most grains touch no wall: a load instead
        of a store that would dirty the line; a test of the bits, so that -0.0 is stored as 0.0 as before)."""
        if self._nonzero(a[i]):
            a[i] = ti.Vector([0.0, 0.0, 0.0], dt=float)

    @ti.func
    def _xr(self, p, i):
        """Position of grain i at the start of the step from buffer p: ``x`` (p = 0) or ``x_old`` (p = 1).  The
        steps of a launch use the two in turn: step k reads buffer k % 2 and pass 2 writes the other, so that
        pass 2 may move the grains it has finished while others still read their start positions (a copy per
        step before); after an odd number of steps the launch copies x_old back to x, where everything else
        (the list rebuild, the host) reads the positions.  The branch is the same for the whole step."""
        r = ti.Vector([0.0, 0.0, 0.0], dt=ti.f64)
        if p == 0:
            r = self.x[i]
        else:
            r = self.x_old[i]
        return r

    @ti.func
    def _nonzero(self, a):
        """Whether some component of vector ``a`` has a bit set (-0.0 counts: a store of it is not skipped)."""
        bits = ti.cast(0, self._bits)
        for c in ti.static(range(3)):
            bits |= ti.bit_cast(a[c], self._bits)
        return bits != 0

    @ti.func
    def _gather_one(self, i, dt, big_r, z_base, gz, keep, p):
        """Pass 2 for grain i.  The grain's total force, torque, overlap ratio and wall forces are stored only
        when ``keep`` is 1, at the last step of a launch, which is where the host reads them (diagnostics,
        sensors, accessors): no step reads them back (pass 1 starts each sum from zero), and at 1M loose grains
        the step is limited by memory traffic, of which these stores were a tenth.  For the same reason a grain
        that touches nothing loads neither its spin, inertia, mass nor wall histories, and stores no spin:
        ``whist`` says which wall histories may be non-zero (a byte instead of 48), a zero force needs no mass
        (a = 0) and a zero torque leaves the spin as it was (w + 0 = w): the same values."""
        xi = self._xr(p, i)
        vi = self.v[i]
        ri = self.radius[i]
        fi = ti.Vector([0.0, 0.0, 0.0], dt=float)
        ti_ = ti.Vector([0.0, 0.0, 0.0], dt=float)
        ovl = 0.0
        # pass 1's sums; the lane loop leaves them unwritten for a grain that owned no contact (zero: what they
        # would hold), so that a loose grain's step neither stores nor loads them (memory traffic at 1M)
        owned = 1
        if ti.static(self.lanes):
            owned = self.ncon[i]
        if owned != 0:
            fi = self.f[i]
            if ti.static(self.rotation):
                ti_ = self.tq[i]
            ovl = self.overlap[i]
        lo = self.nl.rcv_start[i]
        for c in range(lo, lo + self.nl.rcv_cnt[i]):
            # no test and no branch: the owner stored zero for a pair not in contact, and counted the
            # pair's overlap ratio (relative to the smaller grain) for both grains
            q = self.nl.rcv_p[c]
            force = -self.fpair[q]
            fi += force
            if ti.static(self.rotation):
                d = ti.cast(xi - self._xr(p, self.nl.rcv_j[c]), float)
                if ti.static(self.lanes):       # the factor pass 1 stored (the lane loop; zero off contact)
                    ti_ += d.cross(force) * self.rfac[q]
                else:
                    ti_ += d.cross(force) * (-ri / ti.sqrt(ti.max(d.dot(d), TINY)))
            if ti.static(self.rolling):
                ti_ -= self.mpair[q]
        # side wall: inner surface of the cylinder of radius R; base plate at z = z_base, normal +z
        rho = ti.sqrt(xi[0] * xi[0] + xi[1] * xi[1])        # f64
        delta_w = ti.cast(ri + rho - big_r, float)
        delta_b = ti.cast(ri - (xi[2] - z_base), float)
        on_wall = delta_w > 0.0 and rho > 0.0
        on_base = delta_b > 0.0
        mi = 0.0
        wi = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if on_wall or on_base:
            mi = self.mass[i]
            if ti.static(self.rotation):
                wi = self.w[i]
        hist = 0        # bits: wall spring, base spring, wall rolling angle, base rolling angle may be non-zero
        if ti.static(self.wall_history):
            hist = ti.cast(self.whist[i], ti.i32)
        hist_new = hist
        fw = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if on_wall:
            nrm = ti.Vector([-xi[0] / rho, -xi[1] / rho, 0.0], dt=float)
            fw, tw = self._wall(i, nrm, delta_w, vi, wi, ri, mi, GW,
                                self._spring_wall,
                                self.wall_friction, self._roll_wall, dt)
            ti_ += tw
            ovl = ti.max(ovl, delta_w / ri)
            hist_new |= H_WALL
        else:       # no contact: the history is forgotten (stored only if it was not zero: no line dirtied)
            if ti.static(self.wall_friction):
                if hist & 1:
                    self._forget(self.spring_wall, i)
            if ti.static(self.rolling):
                if hist & 4:
                    self._forget(self.roll_wall, i)
            hist_new &= ~H_WALL
        fb = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if on_base:
            nrm = ti.Vector([0.0, 0.0, 1.0], dt=float)
            fb, tb = self._wall(i, nrm, delta_b, vi, wi, ri, mi, GB,
                                self._spring_base,
                                self.base_friction, self._roll_base, dt)
            ti_ += tb
            ovl = ti.max(ovl, delta_b / ri)
            hist_new |= H_BASE
        else:
            if ti.static(self.base_friction):
                if hist & 2:
                    self._forget(self.spring_base, i)
            if ti.static(self.rolling):
                if hist & 8:
                    self._forget(self.roll_base, i)
            hist_new &= ~H_BASE
        if ti.static(self.wall_history):
            if hist_new != hist:
                self.whist[i] = ti.cast(hist_new, self._hist_t)
        fi = fi + fw + fb
        if keep != 0:
            self.f[i] = fi
            if ti.static(self.sensors):
                self.base_fz[i] = ti.cast(fb[2], ti.f64)
                self.wall_fz[i] = ti.cast(fw[2], ti.f64)
            self.overlap[i] = ovl
            if ti.static(self.rotation):
                self.tq[i] = ti_
        # semi-implicit Euler: velocity first, then position (f64), then spin
        a = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if self._nonzero(fi):
            a = fi * (1.0 / self.mass[i])
        if ti.static(self.tilted):
            a += ti.Vector([self.par[P_GX], self.par[P_GY], gz], dt=float)
        else:
            a[2] += gz
        if ti.static(self.drag):
            a -= self.par[P_DRAG] * vi   # background drag F = -c m v
        v = vi + a * dt
        self.v[i] = v
        x_new = xi + ti.cast(v, ti.f64) * ti.cast(dt, ti.f64)
        if p == 0:
            self.x_old[i] = x_new
        else:
            self.x[i] = x_new
        self.nl.moved(i, x_new)
        if ti.static(self.rotation):
            if self._nonzero(ti_):
                self.w[i] = self.w[i] + ti_ * self.inv_inertia[i] * dt
