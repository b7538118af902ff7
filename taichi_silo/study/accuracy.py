"""The accuracy study: what each cheaper choice costs in error and each finer one in time, for one scene.

``python -m taichi_silo study accuracy SCENE [--axes dt,precision,...] [--seeds 2] [--set KEY=VALUE ...]``

Contract
- Settings: a *reference* (the ``accurate`` quality preset: dt = 0.05 of the stability limit, settle_ratio x0.1,
  averaging window x2; f64; the scene's physics), a *baseline* (the scene as written, = ``balanced``), and for
  each axis its values, each changing that one axis from the baseline:

  ======== ====================================================== =========================================
  axis     value                                                  override(s)
  ======== ====================================================== =========================================
  dt       fraction of the packing stability limit dt_stable      time.dt
  stiffness  factor on the grain's Young's modulus (or k_n)       materials.G.youngs_modulus, time.dt (*)
  law      linear or hertz                                        contact.law, time.dt (*)
  precision  f32 or f64                                           (the run's --precision)
  settle   factor on fill.settle_ratio                            fill.settle_ratio
  window   factor on fill.average_window                          fill.average_window
  skin     [contact] neighbour_skin (only if the scene has it)    contact.neighbour_skin
  grains   factor on the grain diameter, same fill mass           grains.diameter, count, batch_count, time.dt (*)
  fall     stepped or closed_form: a batch's free fall            fill.free_fall
  drop     factor on the mobilised reading's base drop speed      fill.base_drop_speed (mobilised scenes)
  quality  a preset of taichi_silo/quality.py                     its overrides
  ======== ====================================================== =========================================

  (*) dt follows the new stability limit at the baseline's fraction of it, so a softer or coarser scene runs
  at the same resolution and the time it saves is the time a user would save.
- Every setting runs with ``--seeds`` seeds (packing noise); each run is one ``scene`` subprocess through
  study/runner.py (resumable: finished runs are not run again; local parallel or Dask).
- Errors, per setting, of the seed mean against the reference's seed mean: fitted M_sat and lambda (relative;
  a fit whose standard error exceeds ``FIT_MAX_REL_ERR`` = 50 % of M_sat is left out and counted in ``note``),
  and M_a at each fill level (rms and max relative difference; the reference curve is interpolated at the
  setting's M_t, so a coarser grain size with other fill levels compares too), and at the last common level
  the error in what the walls carry, ``deficit_err_last`` = dM_a / (M_t - M_a,ref) (``deficit_last_rel`` =
  (M_t - M_a,ref) / M_t says how large that signal is).  The seed spread (sample standard deviation over the
  seeds, relative) of M_sat and of M_a is reported for every setting and drawn as a band, so packing noise is
  not read as discretisation error; ``m_a_beyond_noise`` (last common level) and ``m_sat_beyond_noise`` say
  whether the difference of the seed means exceeds twice its standard error.  Levels that hit
  settle_max_time before the settling criterion are counted in ``note``.
- Verification, per setting, in this process: a head-on collision of two of the scene's grains (its law,
  stiffness, restitution, dt and precision; no gravity or friction) at 4 entry phases within one step; the
  realised restitution against an independent solution of the same law: the clamped closed form for the
  linear law (the contact ends when the force would pull), an RK4 integration with 4000 steps per contact for
  Hertz.  ``verify_err`` is the largest relative error over the phases.  Cached in ``verification.json``.
- Outputs in the study folder: ``accuracy.csv`` (one row per setting), ``levels_error.csv`` (per setting and
  fill level: seed-mean M_t, M_a, its seed spread, the reference's M_a there, the relative error),
  ``runs.csv`` (one row per run),
  ``accuracy.png`` (M_a, M_sat and collision-check error against wall time, Pareto front marked), ``command.txt`` (the command line) and
  ``study.json`` (settings, provenance), ``table.md`` (accuracy.csv as the markdown table of docs/accuracy.md).  Wall times are those of the runs of this study (same machine, same
  call); compare them as ratios.
- Modules: this one (HELP, add_arguments, run: the command, command.txt, study.json), accuracy_plan.py (the
  settings and their runs), accuracy_verify.py (the collision check), accuracy_report.py (FIT_MAX_REL_ERR, the
  errors, the Pareto front, accuracy.png, the tables).
"""
from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

from .. import quality
from ..scene import SceneError, load_scene, parse_override
from .accuracy_plan import (AXES, DEFAULT_VALUES, QUICK_VALUES, _overrides_list, _parse_values, attach_specs,
                            build_settings)
from .accuracy_report import CSV_KEYS, aggregate, plot, plot_convergence, table_markdown, table_text
from .accuracy_verify import verify_all
from .runner import describe, outcome_row, run_all, write_csv
from .accuracy_report import mark_pareto  # noqa: F401  (re-exported for tests)
from .accuracy_verify import clamped_restitution, hertz_restitution_rk4, verify_collision  # noqa: F401  (same)

__all__ = ["HELP", "add_arguments", "run", "build_settings", "clamped_restitution", "hertz_restitution_rk4",
           "mark_pareto", "verify_collision"]


HELP = ("accuracy against time: sweep dt, stiffness, contact law, precision, settling, averaging, skin and grain "
        "size over seeds; errors vs the finest setting, a closed-form check, CSV + Pareto plot")


def add_arguments(p):
    p.add_argument("scene", help="a scene name (scenes/NAME.toml) or a path to a .toml file")
    p.add_argument("--axes", default=",".join(AXES), metavar="A,B,...",
                   help=f"axes to sweep (default all: {','.join(AXES)}; skin only where the scene has "
                        "[contact] neighbour_skin)")
    p.add_argument("--values", action="append", default=[], metavar="AXIS=V1,V2,...",
                   help="the values of one axis (repeatable), e.g. --values dt=0.1,0.4 --values grains=1.5; "
                        "defaults: " + "; ".join(f"{a}={','.join(map(str, v))}" for a, v in DEFAULT_VALUES.items()))
    p.add_argument("--quick", action="store_true",
                   help="one or two values per axis (" + "; ".join(f"{a}={','.join(map(str, v))}"
                                                                for a, v in QUICK_VALUES.items()) + ")")
    p.add_argument("--seeds", type=int, default=2, metavar="N", help="seeds 0..N-1 per setting (default 2)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE", dest="overrides",
                   help="override a scene key in every run (a reduced variant: --set grains.count=2000 "
                        "--set fill.batch_count=400)")
    p.add_argument("--reference", default="quality=accurate", metavar="AXIS=VALUE",
                   help="the setting every error is measured against (default quality=accurate: dt 0.05 of the "
                        "stability limit, settle_ratio x0.1, window x2), e.g. --reference dt=0.1")
    p.add_argument("--no-baseline", action="store_true",
                   help="do not run the scene as written (time ratios are then against the reference only)")
    p.add_argument("--no-verify", action="store_true", help="skip the closed-form collision check")
    p.add_argument("--no-plot", action="store_true", help="write the tables only")
    p.add_argument("--dry-run", action="store_true", help="print the settings and their overrides, run nothing")


# ---------------------------------------------------------------------------------------------- command

def run(args) -> int:
    from ..scene import resolve_scene
    path = resolve_scene(args.scene)
    base_ov = dict(parse_override(i) for i in args.overrides or [])
    base = load_scene(path, base_ov)
    if args.seeds < 1:
        raise SceneError(f"--seeds {args.seeds}: must be >= 1")
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    bad = [a for a in axes if a not in AXES]
    if bad:
        raise SceneError(f"--axes {bad[0]!r}: allowed {', '.join(AXES)}")
    values = dict(QUICK_VALUES) if args.quick else {}
    values.update(_parse_values(args.values))
    from ..docs import scene_keys_markdown
    if "skin" in axes and "neighbour_skin" not in scene_keys_markdown():
        print("study accuracy: skin: skipped, this engine has no [contact] neighbour_skin", file=sys.stderr)
        axes.remove("skin")
    root = args.out or Path("out") / f"study_accuracy_{base.name}"
    settings = build_settings(path, base_ov, axes, values, reference=args.reference,
                              baseline=not args.no_baseline)
    specs = attach_specs(settings, str(path), base_ov, args.seeds)
    if args.dry_run:
        for st in settings:
            print(f"{st.axis + '=' + st.value:<22} {st.role or '':<10} {st.precision} "
                  f"{' '.join(_overrides_list({}, st.overrides)) or '(scene as written)'}  {st.note}")
        print(f"{len(settings)} settings x {args.seeds} seeds = {len(specs)} runs")
        return 0
    cmd = "python -m taichi_silo study accuracy " + " ".join(shlex.quote(a) for a in _argv_of(args))
    root.mkdir(parents=True, exist_ok=True)
    from ..output import write_atomic
    write_atomic(root / "command.txt", cmd + "\n")
    print(f"study accuracy: {base.name}: {len(settings)} settings x {args.seeds} seeds = {len(specs)} runs "
          f"-> {root}/", file=sys.stderr)

    def on_done(o, k, n):
        print(f"  [{k}/{n}] {describe(o)}", file=sys.stderr)
    outcomes = run_all(specs, root, jobs=args.jobs, threads=args.threads, scheduler=args.scheduler,
                       on_done=on_done, log=lambda m: print(m, file=sys.stderr))
    by_id = {o.spec.run_id: o for o in outcomes}
    write_csv(root / "runs.csv", [outcome_row(o) for o in outcomes])
    verification = {} if args.no_verify else verify_all(settings, path, base_ov, root, threads=args.threads,
                                                        log=lambda m: print(m, file=sys.stderr))
    rows, level_rows = aggregate(settings, by_id, verification)
    write_csv(root / "accuracy.csv", rows, list(CSV_KEYS))
    write_csv(root / "levels_error.csv", level_rows)
    write_atomic(root / "table.md", table_markdown(rows))
    _write_study_json(root, base, path, base_ov, settings, args, cmd)
    if not args.no_plot:
        plot(rows, root / "accuracy.png", f"{base.name}: error against wall time, {args.seeds} seeds", cmd)
        plot_convergence(rows, root / "accuracy_dt.png", f"{base.name}: M_sat against dt, {args.seeds} seeds")
    print(table_text(rows), file=sys.stderr)
    print(f"study accuracy: {root / 'accuracy.csv'}, {root / 'runs.csv'}"
          + ("" if args.no_plot else f", {root / 'accuracy.png'}") + f", {root / 'command.txt'}", file=sys.stderr)
    failed = [o for o in outcomes if o.status == "failed"]
    return 1 if failed else 0


def _argv_of(args) -> list[str]:
    a = [str(args.scene), "--axes", args.axes, "--seeds", str(args.seeds)]
    for v in args.values:
        a += ["--values", v]
    for o in args.overrides:
        a += ["--set", o]
    if args.quick:
        a.append("--quick")
    if args.reference != "quality=accurate":
        a += ["--reference", args.reference]
    if args.no_baseline:
        a.append("--no-baseline")
    if args.out:
        a += ["--out", str(args.out)]
    for opt in ("jobs", "threads", "scheduler"):
        if getattr(args, opt, None):
            a += [f"--{opt}", str(getattr(args, opt))]
    return a


def _write_study_json(root, scene, path, base_ov, settings, args, cmd):
    import platform
    from .._version import __version__
    from ..output import git_commit, write_atomic
    doc = {"study": "accuracy", "command": cmd, "scene": scene.name, "scene_path": str(path),
           "base_overrides": base_ov, "seeds": args.seeds, "quality_presets": quality.PRESETS,
           "settings": [{"axis": s.axis, "value": s.value, "role": s.role, "precision": s.precision,
                         "overrides": s.overrides, "runs": [sp.run_id for sp in s.specs]} for s in settings],
           "provenance": {"taichi_silo": __version__, "git_commit": git_commit(),
                          "python": sys.version.split()[0], "platform": platform.platform()}}
    write_atomic(root / "study.json", json.dumps(doc, indent=1, default=str) + "\n")
