"""Our step taken apart: per-step ms of the list rebuild, the binning, pass 1, pass 2 and an empty launch, each
in a kernel of its own, with the packing's contacts and list length (``bench_throughput.py --breakdown``)."""
import time

import numpy as np


def breakdown(ti, eng, n, dt, reps) -> dict:
    """Per-step ms of the engine's pieces, each in a kernel of its own (the engine runs the two passes in
    one kernel, and the list rebuild in another, launched only when a rebuild is due).  The passes are timed as
    the one-launch step runs them (pairs.py ``_pairs``, gather.py ``_gather_integrate``: parallel, scalar
    pass 1), whatever schedule the step itself takes."""
    nz = eng.nz
    serial = n < eng.serial_below

    @ti.kernel
    def k_bin(n: ti.i32, nz: ti.i32):
        eng.grid.build(eng.x, n, nz)

    @ti.kernel
    def k_pairs(n: ti.i32, dt: float):
        eng._pairs(n, dt, 0)

    @ti.kernel
    def k_gather_integrate(n: ti.i32, dt: float):
        eng._gather_integrate(n, dt, 1, 0, eng.pos64[1])   # (writes x_old: x stays, see pairs.py _xr)

    touch = ti.field(ti.i32, ())

    @ti.kernel
    def k_contacts(n: ti.i32):  # touching pairs, from the list
        for i in range(n):
            xi = eng.x[i]
            ri = eng.radius[i]
            lo = eng.nl.own_start[i]
            for q in range(lo, lo + eng.nl.own_cnt[i]):
                j = eng.nl.pj[q]
                d = xi - eng.x[j]
                rs = ri + eng.radius[j]
                if d.dot(d) < rs * rs:
                    touch[None] += 1

    @ti.kernel
    def k_empty():
        pass

    def timed(f, *args):
        f(*args); ti.sync()
        t = time.perf_counter()
        for _ in range(reps):
            f(*args)
        ti.sync()
        return 1e3 * (time.perf_counter() - t) / reps

    # contacts and list length first: the pass timings below repeat pass 2 without pass 1 and so move the grains
    # under stale forces (the state afterwards is no longer the packing)
    eng.rebuild_neighbours()
    eng.step(n, dt, 1)
    touch[None] = 0
    k_contacts(n)
    stats = dict(contacts_per_grain=2.0 * float(touch[None]) / n,
                 list_per_grain=2.0 * eng.neighbour_stats()["neighbour_pairs"] / n)
    b0 = eng.neighbour_stats()["neighbour_rebuilds"]
    res = dict(step=timed(eng.step, n, dt, 1))
    res["rebuild_interval"] = (reps + 1) / max(1, eng.neighbour_stats()["neighbour_rebuilds"] - b0)
    res.update(rebuild=timed(eng._rebuild, n, nz, serial), rebuild_serial=timed(eng._rebuild, n, nz, True),
               binning=timed(k_bin, n, nz), pairs=timed(k_pairs, n, dt),
               gather_integrate=timed(k_gather_integrate, n, dt), empty_launch=timed(k_empty))
    res.update(stats)
    res["skin"] = eng.nl.skin
    st, sid = eng.grid.neighbours_numpy()
    cells = eng.grid.dims[0] * eng.grid.dims[1] * nz
    occ = np.diff(st[:cells + 1])
    res["cells"] = int(cells)
    res["grains_per_occupied_cell"] = float(occ[occ > 0].mean()) if (occ > 0).any() else 0.0
    res["candidates_per_grain_at_build"] = float(27 * res["grains_per_occupied_cell"])
    return res
