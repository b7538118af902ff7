"""Taichi 1.7.4 (CPU backend): a ti.real_func method of a data-oriented class (as the engine's kernels and funcs
are) crashes the compiler (segmentation fault) when a ti.func it calls holds a run-time ``if`` and either that
call is two ti.funcs deep or the real function also has a vector local; the ``if`` in the real function's own
body, or one ti.func deep beside scalars only, compiles and runs.  The engine's pass 1 of one grain
(``_pair_one``), its pass 2 (``_gather_one``) and the list rebuild all call ti.funcs that branch (``_xr``, the
wall contacts, the binning) and hold vectors, so only the lane law (engine/pairs.py ``_lanes_law``: straight-line
code, its callees too) is a real function.

    python benchmarks/experiments/real_func_branch.py     # each case's exit code: 0 ran, -11 crashed
"""
import os
import subprocess
import sys

CASES = {"body": "the if in the real function's body",
         "callee": "the if one ti.func deep, scalars only",
         "callee+vector": "the if one ti.func deep, a vector local in the real function",
         "two deep": "the if two ti.funcs deep"}


def case(where):
    import taichi as ti
    ti.init(arch=ti.cpu, offline_cache=False, log_level=ti.WARN)

    @ti.data_oriented
    class Grains:
        def __init__(self):
            self.x = ti.Vector.field(3, ti.f64, 8)

        @ti.func
        def branchy(self, p, i):        # a ti.func with a run-time branch
            if p == 0:
                self.x[i][0] = 2.0

        @ti.func
        def outer(self, p, i):
            self.branchy(p, i)

        @ti.real_func
        def law(self, p: ti.i32, i: ti.i32):
            if ti.static(where == "body"):
                if p == 0:
                    self.x[i][0] = 2.0
            elif ti.static(where == "callee"):
                self.branchy(p, i)
            elif ti.static(where == "callee+vector"):
                v = self.x[i] * 1.0
                self.branchy(p, i)
                self.x[i][1] = v[1]
            else:
                self.outer(p, i)

        @ti.kernel
        def run(self, p: ti.i32):
            for i in range(8):
                self.law(p, i)
    g = Grains()
    g.run(0)
    assert g.x[3][0] == 2.0


if __name__ == "__main__":
    if len(sys.argv) > 1:
        case(sys.argv[1])
    else:
        for where, what in CASES.items():
            rc = subprocess.run([sys.executable, __file__, where], env={**os.environ, "CI": "1"},
                                capture_output=True).returncode
            print(f"{what}: exit code {rc}")
