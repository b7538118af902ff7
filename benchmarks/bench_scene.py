"""Time a scene run as a user runs it (`python -m taichi_silo scene NAME`, recording on), split into phases.

Each run is a fresh process that runs the CLI with the protocol's phases wrapped in timers (exclusive time: a
recorder call inside a settle counts as record, not settle): start-up (imports, ti.init, the model), pour,
settle, mobilise, settle2 (the settle after the base drop), measure, diagnose, record (the rerun observer),
checkpoint and output (the plain files).  Kernel compilation happens inside the first steps; it is measured
as a run from an empty kernel cache minus a run from the cache that run filled: each commit's first run is that
cold run (`--cold` is accepted and changes nothing).

    python benchmarks/bench_scene.py soybean_50mm                    # a cold and a warm run, phase tables
    python benchmarks/bench_scene.py soybean_50mm --ab be1b0bc,HEAD --repeat 3
                                                                     # two commits (git worktrees), interleaved
    python benchmarks/bench_scene.py --quick                         # the smoke scene: scale README times
    python benchmarks/bench_scene.py soybean_50mm --kernels          # + per kernel: variants, compile CPU s
    python benchmarks/bench_scene.py soybean_50mm --launches         # + per step loop: fixed cost a launch

`--ab A,B[,C]` checks each commit out into a worktree under /tmp/bench_scene_wt and runs its package (PYTHONPATH
first), alternating A, B, A, B ...; each commit's figure is its best run (the one the shared machine disturbed
least).  `--json FILE` writes every run.  Phases are only split for commits whose FillRun has the same method
names (every commit since the protocol module); the total is always the process's wall time.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from tables import cpu_model  # noqa: E402
PHASES = ("startup", "pour", "settle", "mobilise", "settle2", "measure", "diagnose", "record", "checkpoint",
          "output", "other")

CHILD = r'''
import json, os, sys, time
T0 = float(os.environ["BENCH_T0"])
import taichi_silo.protocol as P
stack, acc, steps, gsteps = ["startup"], {}, {}, {}
last = [T0]
def _tick():
    now = time.perf_counter()
    acc[stack[-1]] = acc.get(stack[-1], 0.0) + now - last[0]
    last[0] = now
def wrap(cls, name, phase):
    f = getattr(cls, name, None)
    if f is None:
        return
    def g(self, *a, **k):
        ph = phase(a, k) if callable(phase) else phase
        _tick(); stack.append(ph)
        try:
            return f(self, *a, **k)
        finally:
            _tick(); stack.pop()
    setattr(cls, name, g)
F = P.FillRun
wrap(F, "_pour", "pour")
wrap(F, "_settle", lambda a, k: "settle2" if k.get("min_time") == 0.0 else "settle")
wrap(F, "_mobilise", "mobilise")
wrap(F, "_measure", "measure")
wrap(F, "_diagnose", "diagnose")
adv = F._advance
def advance(self, n, **how):
    ph = [p for p in stack if p not in ("record", "checkpoint")][-1]
    steps[ph] = steps.get(ph, 0) + n
    gsteps[ph] = gsteps.get(ph, 0) + n * self.n
    return adv(self, n, **how)
F._advance = advance
run = F.run
def run_(self):
    _tick(); stack[0] = "other"
    return run(self)
F.run = run_
try:
    import taichi_silo.record as R
    for m in ("on_start", "on_steps", "on_level", "on_end"):
        wrap(R.Recorder, m, "record")
except ImportError:
    pass
try:
    import taichi_silo.output as O
    if hasattr(O, "Checkpoint"):
        for m in ("on_start", "on_steps", "on_level", "on_end"):
            wrap(O.Checkpoint, m, "checkpoint")
    wo = O.write_outputs
    def write_outputs(*a, **k):
        _tick(); stack.append("output")
        try:
            return wo(*a, **k)
        finally:
            _tick(); stack.pop()
    O.write_outputs = write_outputs
except ImportError:
    pass
kern = {}
if os.environ.get("BENCH_KERNELS"):     # each compiled variant's first launch (compile + one run) in CPU seconds
    from taichi.lang import kernel_impl as K
    launch, mat, seen = K.Kernel.launch_kernel, K.Kernel.materialize, set()
    def _row(k):
        return kern.setdefault(k.func.__qualname__, {"variants": 0, "first_cpu_s": 0.0, "ast_s": 0.0})
    def launch_kernel(self, t_kernel, *a):
        if id(t_kernel) in seen:
            return launch(self, t_kernel, *a)
        seen.add(id(t_kernel))
        c0 = time.process_time()
        try:
            return launch(self, t_kernel, *a)
        finally:
            r = _row(self); r["variants"] += 1; r["first_cpu_s"] += time.process_time() - c0
    def materialize(self, *a, **k):      # Taichi's AST transform (Python; no cache keeps it)
        c0 = time.process_time()
        try:
            return mat(self, *a, **k)
        finally:
            _row(self)["ast_s"] += time.process_time() - c0
    K.Kernel.launch_kernel, K.Kernel.materialize = launch_kernel, materialize
loops = {}
if os.environ.get("BENCH_LAUNCHES"):   # every launch of the two step loops: (wall s, active grains, steps run)
    from taichi_silo.engine import Engine
    def _loop(eng, name, shift):    # on the instance: Taichi binds a data-oriented kernel itself
        f = getattr(eng, name)
        def g(n, *a):
            t0 = time.perf_counter()
            r = f(n, *a)
            loops.setdefault(name, []).append((time.perf_counter() - t0, n, r >> shift))
            return r
        setattr(eng, name, g)
    init = Engine.__init__
    def init_(self, *a, **k):
        init(self, *a, **k)
        _loop(self, "_steps_team", 2)
        _loop(self, "_steps_serial", 1)
    Engine.__init__ = init_
from taichi_silo.cli import main
rc = main(sys.argv[1:])
_tick()
acc["total"] = time.perf_counter() - T0
json.dump({"rc": rc, "phases": acc, "steps": steps, "grain_steps": gsteps, "kernels": kern, "loops": loops,
           "cpu_s": time.process_time()}, open(os.environ["BENCH_OUT"], "w"))
sys.exit(rc or 0)
'''


def worktree(commit: str) -> Path:
    """A checkout of ``commit`` under /tmp/bench_scene_wt (made once, reused)."""
    sha = subprocess.run(["git", "rev-parse", "--short", commit], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.strip()
    where = Path("/tmp/bench_scene_wt") / sha
    if not where.exists():
        where.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "worktree", "add", "--detach", str(where), sha], cwd=ROOT, check=True,
                       capture_output=True)
    return where


def one_run(src: Path, scene: str, sets: list, cache: Path, threads: int | None, kernels: bool = False,
            launches: bool = False) -> dict:
    """Run the scene once in a fresh process from package ``src`` with kernel cache ``cache``."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, CI="1", PYTHONPATH=str(src), TI_OFFLINE_CACHE_FILE_PATH=str(cache),
                   BENCH_OUT=f"{tmp}/t.json")
        if threads:
            env["TAICHI_SILO_THREADS"] = str(threads)
        if kernels:
            env["BENCH_KERNELS"] = "1"
        if launches:
            env["BENCH_LAUNCHES"] = "1"
        cmd = [sys.executable, "-c", CHILD, "scene", scene, "--out", f"{tmp}/out", "--quiet"]
        for s in sets:
            cmd += ["--set", s]
        env["BENCH_T0"] = repr(time.perf_counter())
        t0 = time.perf_counter()
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp)
        wall = time.perf_counter() - t0
        if p.returncode != 0 or not Path(f"{tmp}/t.json").exists():
            raise SystemExit(f"bench_scene: {scene} from {src} failed (exit {p.returncode}): "
                             f"{p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ''}")
        r = json.loads(Path(f"{tmp}/t.json").read_text())
        summ = json.loads(Path(f"{tmp}/out/summary.json").read_text())
        r["wall_s"] = wall
        rows = Path(f"{tmp}/out/levels.csv").read_text().splitlines()
        head = rows[0].split(",")
        r["levels"] = len(rows) - 1
        r["last_m_a_kg"] = float(rows[-1].split(",")[head.index("m_a_kg")]) if len(rows) > 1 else None
        r["m_sat_kg"] = (summ.get("fit") or {}).get("m_sat")
        return r


def table(label: str, r: dict) -> str:
    ph, st, gs = r["phases"], r["steps"], r["grain_steps"]
    lines = [f"{label}: total {r['phases']['total']:.1f} s (process wall {r['wall_s']:.1f} s), "
             f"{sum(st.values()):,} steps, {r['levels']} levels, last M_a {r['last_m_a_kg']:.6g} kg",
             f"  {'phase':<11}{'s':>8}{'steps':>10}{'grain-steps/s':>15}{'ns/grain-step':>15}"]
    for p in PHASES:
        if p not in ph:
            continue
        g = gs.get(p, 0)
        rate = f"{g / ph[p]:.3g}" if g else ""
        ns = f"{ph[p] / g * 1e9:.0f}" if g else ""
        lines.append(f"  {p:<11}{ph[p]:8.2f}{st.get(p, 0):10,}{rate:>15}{ns:>15}")
    return "\n".join(lines)


def kernel_table(cold: dict, warm: dict) -> str:
    """Per kernel: compiled variants, first-launch CPU seconds cold and warm (their difference is the kernel's
    compilation, which other load on the machine moves less than it moves wall time, though by up to a third) and
    the AST transform, which every run pays (Taichi caches the compiled code, not that)."""
    ck, wk = cold.get("kernels") or {}, warm.get("kernels") or {}
    rows = sorted(ck, key=lambda n: -(ck[n]["first_cpu_s"] - wk.get(n, {}).get("first_cpu_s", 0.0)))
    lines = [f"  {'kernel':<34}{'variants':>9}{'cold CPU s':>11}{'warm CPU s':>11}{'compile s':>10}{'AST s':>7}"]
    tot = [0, 0.0, 0.0, 0.0]
    for n in rows:
        c, w = ck[n], wk.get(n, {"first_cpu_s": 0.0, "ast_s": 0.0})
        d = c["first_cpu_s"] - w["first_cpu_s"]
        tot = [tot[0] + c["variants"], tot[1] + c["first_cpu_s"], tot[2] + w["first_cpu_s"], tot[3] + w["ast_s"]]
        lines.append(f"  {n:<34}{c['variants']:>9}{c['first_cpu_s']:>11.2f}{w['first_cpu_s']:>11.2f}{d:>10.2f}"
                     f"{w['ast_s']:>7.2f}")
    lines.append(f"  {'all':<34}{tot[0]:>9}{tot[1]:>11.2f}{tot[2]:>11.2f}{tot[1] - tot[2]:>10.2f}{tot[3]:>7.2f}")
    lines.append(f"  process CPU: cold {cold['cpu_s']:.1f} s, warm {warm['cpu_s']:.1f} s")
    return "\n".join(lines)


def launch_table(r: dict) -> str:
    """Per step loop: launches, steps, wall, and a least-squares split of each launch's wall time into a fixed
    part and a part per grain-step (wall = a + b x grains x steps; the first 5 launches, which load or compile
    the kernel, left out).  The fixed part is what a launch costs beyond its steps: waking the thread pool, the
    barriers' first wait, the return's synchronisation; it is noisy on a shared machine (read its spread over
    runs, and the bound it sets: a x launches)."""
    import numpy as np
    lines = [f"  {'step loop':<15}{'launches':>9}{'steps':>10}{'wall s':>8}{'median steps':>13}"
             f"{'fixed ms':>9}{'ns/grain-step':>14}{'fixed x launches s':>19}"]
    for name, rows in sorted((r.get("loops") or {}).items()):
        a = np.array(rows, dtype=float)
        b = a[5:][a[5:, 2] > 0]
        if len(b) < 3:
            continue
        (c0, c1), *_ = np.linalg.lstsq(np.column_stack([np.ones(len(b)), b[:, 1] * b[:, 2]]), b[:, 0], rcond=None)
        lines.append(f"  {name:<15}{len(a):>9}{int(a[:, 2].sum()):>10,}{a[:, 0].sum():>8.2f}"
                     f"{np.median(a[:, 2]):>13.0f}{c0 * 1e3:>9.2f}{c1 * 1e9:>14.1f}{c0 * len(a):>19.2f}")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="soybean_50mm")
    ap.add_argument("--set", action="append", default=[], dest="sets", help="KEY=VALUE, as the CLI's --set")
    ap.add_argument("--ab", default="", help="COMMIT_A,COMMIT_B[,...]: run each (worktrees), interleaved; "
                    "ratios against the first")
    ap.add_argument("--repeat", type=int, default=1, help="warm runs per commit (best kept)")
    ap.add_argument("--cold", action="store_true", help="(always on: each commit's first run, which fills its "
                    "empty kernel cache, is timed as its cold run)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="the smoke scene, one cold and one warm run")
    ap.add_argument("--kernels", action="store_true", help="with a cold run: per kernel, its compiled variants "
                    "and compile CPU seconds (first launch cold minus warm) and its AST transform")
    ap.add_argument("--launches", action="store_true", help="per step loop: launches, steps, and each launch's "
                    "wall split into a fixed part and a part per grain-step (warm runs)")
    ap.add_argument("--json", default="", help="write every run here")
    a = ap.parse_args(argv)
    if a.quick:
        a.scene = "smoke"
    srcs = {c: worktree(c) for c in a.ab.split(",")} if a.ab else {"HEAD(working tree)": ROOT}
    caches = {c: Path(tempfile.mkdtemp(prefix="bench_scene_cache_")) for c in srcs}
    runs = {}
    for c, src in srcs.items():         # each commit's first run fills its empty cache: the cold run
        runs[c] = {"cold": one_run(src, a.scene, a.sets, caches[c], a.threads, a.kernels), "warm": []}
        print(table(f"{c} cold", runs[c]["cold"]), flush=True)
    for k in range(a.repeat):
        for c, src in srcs.items():
            r = one_run(src, a.scene, a.sets, caches[c], a.threads, a.kernels, a.launches)
            runs[c]["warm"].append(r)
            print(table(f"{c} warm {k + 1}", r), flush=True)
            if a.launches:
                print(launch_table(r), flush=True)
    print(f"\n{a.scene} on {platform.node()} ({os.cpu_count()} cores, {cpu_model()}):")
    best = {}
    for c in srcs:
        w = min(runs[c]["warm"], key=lambda r: r["phases"]["total"])
        best[c] = w["phases"]["total"]
        cold = runs[c]["cold"]["phases"]["total"]
        print(f"  {c}: warm best {best[c]:.1f} s (runs " + ", ".join(
            f"{r['phases']['total']:.1f}" for r in runs[c]["warm"]) + f"); cold {cold:.1f} s, compile = cold - "
            f"warm = {cold - best[c]:.1f} s ({(cold - best[c]) / best[c] * 100:.0f} % of warm)")
        if a.kernels:
            print(kernel_table(runs[c]["cold"], w))
    first = next(iter(best))
    for c in list(best)[1:]:
        print(f"  {first} / {c}, warm best: {best[first] / best[c]:.2f}x")
    for c in srcs:
        shutil.rmtree(caches[c], ignore_errors=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"scene": a.scene, "sets": a.sets, "machine": cpu_model(),
                                            "cores": os.cpu_count(), "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
