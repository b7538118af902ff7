"""Taichi 1.7.4 with ``opt_level=0`` reads back zero from a field that a ti.func wrote from a matrix local, inside
a while loop inside a serialized for loop; ``opt_level=1`` (the default, runtime.init's) reads the value.  The
serial step loop's lane loop (schedules.py ``_steps_serial``, pairs.py ``_pairs_lanes``) has this shape: its
contact law fills ``lane_buf`` from matrix locals and the read-back loads it, so at ``opt_level=0`` every contact
force comes out zero (two grains pressed together: 0 N against 0.08 N) and a fill goes unstable.  The same
kernel without ``serialize=True`` reads the value at both levels.

    python benchmarks/experiments/opt_level0_readback.py     # the read-back at opt_level 1 and 0
"""
import subprocess
import sys

W = 4


def probe(level: int) -> float:
    import taichi as ti
    ti.init(arch=ti.cpu, opt_level=level, default_fp=ti.f64, offline_cache=False, log_level=ti.WARN)
    buf = ti.field(ti.f64, 64)
    out = ti.field(ti.f64, 1)

    @ti.func
    def fill(base, b):
        dd = ti.Matrix([[0.0] * W for _ in ti.static(range(3))])
        for lane in ti.static(range(W)):
            for c in ti.static(range(3)):
                dd[c, lane] = 1.0 + base + c
        for lane in ti.static(range(W)):
            for c in ti.static(range(3)):
                buf[b + c * W + lane] = dd[c, lane] * 2.0

    @ti.kernel
    def k(m: ti.i32):
        ti.loop_config(serialize=True)      # as the serial step loop (schedules.py _steps_serial)
        for _ in range(1):
            base = 0
            while base < m:
                fill(base, 8)
                out[0] = buf[8]
                base += W

    k(1)
    return float(out[0])


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--level":
        print("@@", probe(int(sys.argv[2])))
        return
    for level in (1, 0):     # each in its own process: one ti.init a process
        got = subprocess.run([sys.executable, __file__, "--level", str(level)], capture_output=True, text=True)
        found = [ln.split("@@", 1)[1].strip() for ln in got.stdout.splitlines() if "@@" in ln]
        value = found[0] if found else f"nothing (exit {got.returncode}: {got.stderr.strip()[-200:]})"
        print(f"opt_level={level}: read back {value} (written: 2.0)")


if __name__ == "__main__":
    main()
