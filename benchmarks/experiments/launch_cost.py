"""What a launch of the team step loop costs beyond its steps, on a settled column of the main job.

Fills soybean_50mm (two threads, no recording) to level LEVEL (default 10: 1,600 grains, the team loop), then,
three times: one launch of 5,000 steps, 25 launches of 200 steps (the settling test's interval), the same with
the host's diagnostics call between launches, and with a 1 ms sleep too (an idle pool worker goes back to sleep).
Prints each variant per 200 steps; the difference to the long launch is the launch's fixed cost.

    python benchmarks/experiments/launch_cost.py            # LEVEL=12 python ... for another level
"""
import os
import time

import taichi_silo as ts


class Done(Exception):
    pass


class Probe:
    def on_start(self, run):
        pass

    def on_steps(self, run):
        pass

    def on_end(self, run, result):
        pass

    def on_level(self, run, level):
        if level["level"] < int(os.environ.get("LEVEL", "10")):
            return
        e, n, dt = run.engine, run.n, run.dt
        for _ in range(3):
            t0 = time.perf_counter()
            e.step(n, dt, 5000)
            t1 = time.perf_counter()
            for _ in range(25):
                e.step(n, dt, 200)
            t2 = time.perf_counter()
            for _ in range(25):
                e.step(n, dt, 200)
                e.diagnostics(n)
            t3 = time.perf_counter()
            for _ in range(25):
                e.step(n, dt, 200)
                e.diagnostics(n)
                time.sleep(0.001)
            t4 = time.perf_counter()
            print(f"{n} grains, per 200 steps: inside one launch {(t1 - t0) / 25 * 1e3:.2f} ms; a launch each "
                  f"{(t2 - t1) / 25 * 1e3:.2f} ms; + diagnostics {(t3 - t2) / 25 * 1e3:.2f} ms; + 1 ms sleep "
                  f"{(t4 - t3) / 25 * 1e3 - 1:.2f} ms (the sleep subtracted)", flush=True)
        raise Done


if __name__ == "__main__":
    os.environ.setdefault("CI", "1")
    try:
        ts.run("soybean_50mm", seed=0, record=False, observers=[Probe()], threads=2)
    except Done:
        pass
