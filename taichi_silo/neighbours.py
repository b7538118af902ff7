"""Verlet neighbour list with a skin, built from the uniform grid only when grains have moved far enough.

Contract
- ``VerletList(capacity, entries, skin, grid)``: a full list (each grain lists all its neighbours, so the
  force loop is a gather: no atomics) of at most ``entries`` ids per grain, of every grain j whose centre is
  within r_i + r_j + skin of grain i's centre at the last build.
- ``update(x, radius, n, nz, order_grid, order_cell, nz_order, ordered)`` (a ``ti.func``, called at the top
  level of the step kernel) rebuilds the list
  only when a rebuild was requested: by ``moved`` (some grain has moved more than skin/2 since the last
  build: the standard criterion, so that no pair can come into contact unlisted: each of the two grains has
  moved at most skin/2) or by the host (``request``: new grains, a new state, a new active count).  A
  rebuild bins the grains (``Grid.build``, serial, ids ascending within a cell) and scans the 27 cells around
  each grain in a fixed order (then sorts each row, below), so runs are reproducible.  When
  no rebuild is due, the binning loops (serial) run over empty ranges and no row is touched.
- Skin 0: any motion triggers a rebuild: the list then holds exactly the touching pairs of each step.
- A grain with more than ``entries`` neighbours raises the overflow flag (and records the largest count
  seen); its extra neighbours are not listed, so the run-time guard must stop the run (guards.py).
- Order: each row is kept sorted by (cell of j, j), the cell of j at the current positions in the order grid (cells of
  one largest diameter: the grid the engine used before it had a list) and its id, so that a grain sums its
  contact forces in the same order whatever the skin and whenever the list was built.  A build sorts every
  row; between builds a grain that changes order cell marks the rows that list it (``mark_rows``: the list is
  symmetric, so those are its own neighbours), and each marked row is re-sorted before its forces are summed
  (``sort_row``).  Grains rarely change cells between two builds, so this costs next to nothing.
- Counters: rebuilds so far (``state[S_BUILDS]``), the largest list length of the last build.
"""

import taichi as ti

S_NEED, S_OVERFLOW, S_MAX, S_BUILDS, S_LAST_MAX, S_COUNT = range(6)


@ti.data_oriented
class VerletList:
    def __init__(self, capacity: int, entries: int, skin: float, grid):
        self.grid = grid
        self.entries = int(entries)
        self.skin = float(skin)
        self.nbr = ti.field(ti.i32, (capacity, self.entries))
        self.count = ti.field(ti.i32, capacity)
        self.x_ref = ti.Vector.field(3, ti.f64, capacity)   # positions at the last build
        self.dirty = ti.field(ti.i32, capacity)               # 1: row out of (order cell, id) order
        self.state = ti.field(ti.i32, S_COUNT)
        self.geo = ti.field(ti.f64, 2)                        # skin, (skin / 2)^2
        self.geo[0] = self.skin
        self.geo[1] = (0.5 * self.skin) ** 2
        self.state[S_NEED] = 1

    def request(self):
        """Rebuild at the next step (host side: the grains or their number changed)."""
        self.state[S_NEED] = 1

    @ti.func
    def moved(self, i, x_new):
        """Flag a rebuild if grain i at x_new is more than skin/2 from where it was at the last build."""
        d = x_new - self.x_ref[i]
        if d.dot(d) > self.geo[1]:
            self.state[S_NEED] = 1      # every writer writes 1: a benign race

    @ti.func
    def order_key(self, j, x, order_grid: ti.template(), nz_order):
        """(cell of grain j in the order grid, j) as one integer."""
        c = order_grid.cell_index(order_grid.cell_coords_clamped(x[j], nz_order))
        return ti.cast(c, ti.i64) * ti.cast(x.shape[0], ti.i64) + j

    @ti.func
    def sort_row(self, i, x, order_grid: ti.template(), nz_order):
        """Insertion sort of row i by (order cell of j at the current positions, j)."""
        cnt = self.count[i]
        for a in range(1, cnt):
            j = self.nbr[i, a]
            kj = self.order_key(j, x, order_grid, nz_order)
            b = a - 1
            while b >= 0:
                jb = self.nbr[i, b]
                if self.order_key(jb, x, order_grid, nz_order) <= kj:
                    break
                self.nbr[i, b + 1] = jb
                b -= 1
            self.nbr[i, b + 1] = j

    @ti.func
    def mark_rows(self, i):
        """Grain i changed order cell: the rows that list it (its own neighbours' rows) need a re-sort."""
        for k in range(self.count[i]):
            self.dirty[self.nbr[i, k]] = 1      # every writer writes 1: a benign race

    @ti.func
    def begin(self, x, n, nz, go):
        """Top of the step kernel: if a rebuild is due (go = state[S_NEED] read by the caller), bin the grains;
        each grain's row is then rebuilt inside the force loop (``build_row``), so that a step without a
        rebuild runs no extra parallel loop (each costs a thread-pool round trip)."""
        self.grid.build(x, n * go, nz * go)
        if go != 0:
            self.state[S_LAST_MAX] = 0

    @ti.func
    def build_row(self, i, x, radius, nz, order_grid: ti.template(), order_cell: ti.template(), nz_order,
                  ordered: ti.template()):
        """Row i from the 27 cells around grain i; ``order_cell[i]`` := grain i's order cell."""
        xi = x[i]
        ri = radius[i]
        skin = self.geo[0]
        cnt = 0
        c = self.grid.cell_coords_clamped(xi, nz)
        for dz, dy in ti.ndrange((-1, 2), (-1, 2)):
            lo, hi = self.grid.row_range(c, dy, dz, nz)
            for kk in range(lo, hi):
                j = self.grid.sorted_id[kk]
                if j != i:
                    d = xi - x[j]
                    rc = ti.cast(ri + radius[j], ti.f64) + skin
                    if d.dot(d) < rc * rc:
                        if cnt < self.entries:
                            self.nbr[i, cnt] = j
                        cnt += 1
        if cnt > self.entries:
            self.state[S_OVERFLOW] = 1
            ti.atomic_max(self.state[S_MAX], cnt)
        ti.atomic_max(self.state[S_LAST_MAX], cnt)
        self.count[i] = ti.min(cnt, self.entries)
        self.x_ref[i] = xi
        self.dirty[i] = 0
        order_cell[i] = order_grid.cell_index(order_grid.cell_coords_clamped(xi, nz_order))
        if ti.static(ordered):
            self.sort_row(i, x, order_grid, nz_order)

    @ti.func
    def end(self, go):
        """After the force loop, before the integration (which may request the next rebuild)."""
        if go != 0:
            self.state[S_BUILDS] += 1
            self.state[S_NEED] = 0
