"""Live progress on stderr: fill level, grains, simulated time, steps/s and ETA.

Contract: an observer of a ``FillRun`` (on_start / on_steps / on_level / on_end).  On a terminal it rewrites
one line at most ``interval`` times a second; elsewhere (CI, a pipe) it prints one line per fill level.
It only reads the run's counters: it never touches the Taichi state.
"""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, stream=None, interval: float = 0.5, enabled: bool = True):
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval = interval
        self.enabled = enabled
        self._last = 0.0

    def on_start(self, run):
        self.t0 = time.perf_counter()
        self.levels_total = -(-run.model.capacity // run.scene.fill.batch_count)

    def _line(self, run) -> str:
        el = time.perf_counter() - self.t0
        done = len(run.result.levels)
        rate = run.step_count / el if el > 0 else 0.0
        # each level costs about the same: extrapolate from the levels finished so far
        eta = el / done * (self.levels_total - done) if done else float("nan")
        eta_s = f"{eta:5.0f} s" if eta == eta else "    ? s"
        return (f"level {done}/{self.levels_total}  grains {run.n}/{run.model.capacity}  "
                f"t_sim {run.sim_time:7.3f} s  {rate:8.0f} steps/s  elapsed {el:5.0f} s  ETA {eta_s}")

    def on_steps(self, run):
        if not (self.enabled and self.tty):
            return
        now = time.perf_counter()
        if now - self._last >= self.interval:
            self._last = now
            self.stream.write("\r" + self._line(run))
            self.stream.flush()

    def on_level(self, run, level):
        if not self.enabled:
            return
        tail = "" if level["settled"] else "  (not settled)"
        msg = self._line(run) + f"  M_t {level['m_t_kg'] * 1e3:8.2f} g  M_a {level['m_a_kg'] * 1e3:8.2f} g{tail}"
        self.stream.write(("\r" if self.tty else "") + msg + "\n")
        self.stream.flush()

    def on_end(self, run, result):
        if self.enabled and self.tty:
            self.stream.write("\n")
