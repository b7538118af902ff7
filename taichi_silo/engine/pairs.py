"""Pass 1: each grain evaluates the pairs it owns (the partners of higher id in its row of the half list) and
stores each pair's force in the pair's slot, with its tangential spring and rolling angle.

Contract
- ``_pair_one(i)``: grain i's pairs in row order, the scene's law (contact.py) chosen at compile time; a pair
  not touching gets zero force and forgets its history.  The sums (force, torque, overlap ratio) start the
  grain's own total, which pass 2 (gather.py) completes.  Used on a GPU and with rolling resistance.
- ``_pairs_lanes(g0, g1)``: the CPU's lane loop: the touching pairs of a block of grains listed first, then the
  law ``w`` contacts at a time in straight-line code whose stores LLVM's SLP vectorizer packs into SIMD
  registers; the same arithmetic and sum order as ``_pair_one``, so the same bits.  Two Taichi facts it depends
  on: ``+=`` on a field is an atomic add in a parallel loop (a compare-and-swap loop for f64), so sums are
  written ``a[i] = a[i] + x``; and a non-static loop reading back the scratch the unrolled law had just written
  returned zeros (cause not isolated), so the read-back is unrolled too.  The law (``_lanes_law``) is a Taichi
  real function: Taichi's IR passes run on it apart from the kernel that calls it (its whole-kernel CSE costs the
  kernel's size times the duplicates it removes), and LLVM inlines it back, so the machine code and the bits are
  those of an inlined ti.func, and the two step loops compile in about a quarter less time (docs/performance.md).
  Taichi 1.7.4 crashes on a real function whose ti.func callees branch at run time (beside a vector local, or two
  calls deep: benchmarks/experiments/real_func_branch.py), so the other parts stay ti.funcs.
- Relative vectors are formed in f64 and then cast, so f32 resolves an overlap as well far from the origin.
"""
import taichi as ti

from ..contact import hertz_force, linear_force, rolling_torque
from .layout import GG, P_CAP, P_ESTAR, P_ETAT, P_GSTAR, P_KNA, P_KNB, P_KT, P_MU, P_MUR, P_ZETA


class Pairs:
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
    def _grain(self, i):
        """Velocity, radius, mass and spin (zero without rotation) of grain i."""
        wi = ti.Vector([0.0, 0.0, 0.0], dt=float)
        if ti.static(self.rotation):
            wi = self.w[i]
        return self.v[i], self.radius[i], self.mass[i], wi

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
    def _pairs(self, n, dt, p):
        """Pass 1 of the one-launch step (schedules.py ``_step``): each grain below n evaluates the pairs it owns,
        keeps their forces in the pair slots, and sums them (with their torques) as the first part of its own
        force.  The loop runs over every slot of the engine, a range fixed at compile time, with ``i < n`` inside:
        off the CPU a loop over a run-time range launches 65,536 threads (Taichi's SPIR-V grid-stride loop), and
        on Vulkan's software device every one of them ran the whole body (300 grains' pass 2 took 15 ms there);
        a fixed range launches one thread a slot."""
        kna = self.par[P_KNA]
        knb = self.par[P_KNB]
        for i in range(self.capacity):
            if i < n:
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

    @ti.real_func   # (module docstring) its arguments are cast to these types: each is of that type already
    def _lanes_law(self, base: ti.i32, m: ti.i32, dt: float, kna: float, knb: float, t: ti.i32, w: ti.template(),
                   zeta: float, kt_r: float, et_r: float, mu: float, cap_v: float, e_star: float, g_star: float):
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
