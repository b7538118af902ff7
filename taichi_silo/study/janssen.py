"""``python -m taichi_silo study janssen``: the study's evidence, as ensembles (issue 8).

Runs each scene (default: soybeans and mung beans in the 50, 55, 60, 65 mm tubes and the study's 4 mm scene)
with several seeds, read as poured and mobilised, plus a pour-height sensitivity on one scene; then writes, in
the study folder:

- ``runs.csv``: one row per run (spec, status, wall time, Janssen fit, diagnostics when the run has them);
- ``scenes.csv``: per scene and reading, the pooled Janssen fit (M_sat +- its standard error), the seed spread
  of the per-seed M_sat, lambda, mu_w K from the fit and from the scene (mu_w x K estimates from the grain
  friction angle), the fill mass where the mean curve reaches 95 % of M_sat, the rms fit residual, the
  largest M_a / M_t;
- ``curves.csv``: M_a(M_t) per level, mean, std, min and max over seeds;
- ``exponent.csv``: M_sat against D fitted as a power law per material and reading (Janssen: 3);
- ``ma_mt.png``, ``msat_d.png``, ``readings.png``, ``pour_height.png`` and ``report.md`` (the tables in
  markdown, with the command that made them).

Resumable and parallel through ``runner.run_all``; ``--analyse-only`` rebuilds the tables from what is there.
"""
from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path

import numpy as np

from ..janssen import fit_janssen, fit_power_law
from .runner import RunSpec, describe, outcome_row, read_levels, run_all, write_csv

HELP = ("reproduce the study: bean scenes in four tubes and the 4 mm scene, several seeds, both base readings, "
        "a pour-height sensitivity; Janssen fits with uncertainties, the D^3 law, plots and report.md")

DEFAULT_SCENES = ("soybean_50mm", "soybean_55mm", "soybean_60mm", "soybean_65mm",
                  "mungbean_50mm", "mungbean_55mm", "mungbean_60mm", "mungbean_65mm", "paper_4mm_50mm")
READINGS = ("as_poured", "mobilised")


def _csv_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _floats(text: str) -> list[float]:
    out = []
    for t in _csv_list(text):
        try:
            v = float(t)
        except ValueError:
            raise RuntimeError(f"--pour-heights {text!r}: {t!r} is not a number (metres, comma-separated)")
        if not v >= 0:
            raise RuntimeError(f"--pour-heights {text!r}: {t} must be >= 0 m")
        out.append(v)
    return out


def add_arguments(p):
    p.add_argument("--scenes", default=",".join(DEFAULT_SCENES),
                   help="comma-separated scene names or .toml paths (default: all nine study scenes)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per scene and reading (default 3)")
    p.add_argument("--readings", default=",".join(READINGS),
                   help="as_poured, mobilised or both (default both)")
    p.add_argument("--pour-heights", default="0.10", metavar="H1,H2",
                   help="extra pour heights (m) for the sensitivity runs, as poured, on --sensitivity-scene "
                        "(the scene's own height is the reference; '' for none; default 0.10)")
    p.add_argument("--sensitivity-scene", default="soybean_50mm",
                   help="the scene of the pour-height sensitivity (default soybean_50mm)")
    p.add_argument("--precision", choices=("f32", "f64"), default="f64")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="TABLE.KEY=VALUE",
                   help="a scene override applied to every run (repeatable), e.g. --set grains.count=400 "
                        "for a quick look")
    p.add_argument("--analyse-only", action="store_true",
                   help="do not run anything: rebuild the tables and plots from the runs already in --out")


def plan(scenes, seeds: int, readings, pour_heights, sensitivity_scene: str, precision="f64",
         overrides=()) -> list[RunSpec]:
    """The study's runs: scene x reading x seed, then pour heights on the sensitivity scene (as poured)."""
    specs = []
    base = tuple(overrides)
    for sc in scenes:
        stem = Path(sc).stem
        for rd in readings:
            for s in range(seeds):
                specs.append(RunSpec(sc, s, precision, base + (f"fill.base_reading={rd}",),
                                     label=f"{stem}_{rd}_s{s}",
                                     meta=(("scene_name", stem), ("reading", rd), ("pour_height_m", ""),
                                           ("group", "main"))))
    for h in pour_heights:
        for s in range(seeds):
            stem = Path(sensitivity_scene).stem
            specs.append(RunSpec(sensitivity_scene, s, precision,
                                 base + ("fill.base_reading=as_poured", f"fill.pour_height={h!r}"),
                                 label=f"{stem}_pour{h:g}_s{s}",
                                 meta=(("scene_name", stem), ("reading", "as_poured"), ("pour_height_m", h),
                                       ("group", "pour_height"))))
    return specs


def run(args) -> int:
    from ..cli import resolve_scene, scene_overrides
    from ..scene import load_scene
    scenes = _csv_list(args.scenes)
    readings = _csv_list(args.readings)
    for r in readings:
        if r not in READINGS:
            raise RuntimeError(f"--readings {args.readings!r}: {r!r} is not a reading; allowed: "
                               f"{', '.join(READINGS)}")
    if args.seeds < 1:
        raise RuntimeError(f"--seeds {args.seeds}: must be >= 1")
    heights = _floats(args.pour_heights)
    for sc in scenes + ([args.sensitivity_scene] if heights else []):   # fail fast, before any run
        load_scene(resolve_scene(sc), {**scene_overrides(args.overrides)})
    specs = plan([str(resolve_scene(s)) if s.endswith(".toml") else s for s in scenes], args.seeds, readings,
                 heights, args.sensitivity_scene, args.precision, tuple(args.overrides))
    root = args.out or Path("out") / "study_janssen"
    command = "python -m taichi_silo " + " ".join(shlex.quote(a) for a in sys.argv[1:]) \
        if sys.argv and sys.argv[0].endswith(("__main__.py", "taichi-silo")) else \
        f"python -m taichi_silo study janssen --scenes {args.scenes} --seeds {args.seeds}"
    if args.analyse_only:
        from .runner import _done, RunOutcome
        outcomes = []
        for s in specs:
            summ = _done(root / s.run_id, s)
            if summ is not None:
                outcomes.append(RunOutcome(s, summ["status"], 0, summ.get("wall_time_s", 0.0), root / s.run_id,
                                           summ, "resumed"))
    else:
        def _report(o, i, n):
            print(f"[{i}/{n}] {describe(o)}", flush=True)
        outcomes = run_all(specs, root, jobs=args.jobs, threads=args.threads, scheduler=args.scheduler,
                           on_done=_report)
    res = analyse(outcomes, root, command, planned=len(specs))
    print(res["report_text"])
    failed = [o for o in outcomes if o.status not in ("complete",)]
    if failed:
        print(f"taichi_silo: {len(failed)} runs did not complete: "
              + ", ".join(f"{o.spec.run_id} ({o.status})" for o in failed), file=sys.stderr)
    print(f"study janssen: tables and plots in {root}/", file=sys.stderr)
    return 0 if not failed else 1


# ================================================================================================ analysis
def _scene_facts(summary: dict) -> dict:
    """Tube diameter, grain diameter, material, wall and grain friction from the effective scene as run."""
    from ..model import Model
    from ..scene import parse_scene
    text = summary["provenance"]["scene_text"]
    sc = parse_scene(text, summary["provenance"].get("scene_path", "<scene>"))
    m = Model.from_scene(sc)
    mu = m.pairs["grain_grain"].friction
    phi = math.atan(mu)
    return {"diameter_m": sc.silo.diameter, "d_grain_m": sc.d_mean, "material": sc.grains.material,
            "mu_w": m.pairs["grain_wall"].friction, "mu": mu, "phi_deg": math.degrees(phi),
            "K_jaky": 1 - math.sin(phi), "K_rankine": (1 - math.sin(phi)) / (1 + math.sin(phi)),
            "density": sc.grain_material.density}


def ensemble(level_tables: list[list[dict]]) -> dict:
    """Align seeds by level index (the same batches): per level the mean M_t and the M_a mean/std/min/max."""
    n = min(len(t) for t in level_tables)
    mt = np.array([[t[i]["m_t_kg"] for i in range(n)] for t in level_tables])
    ma = np.array([[t[i]["m_a_kg"] for i in range(n)] for t in level_tables])
    return {"m_t": mt.mean(0), "m_a_mean": ma.mean(0), "m_a_std": ma.std(0, ddof=1) if len(ma) > 1 else
            np.zeros(n), "m_a_min": ma.min(0), "m_a_max": ma.max(0), "seeds": len(ma), "m_t_all": mt,
            "m_a_all": ma}


def reach_fraction(m_t, m_a, target: float) -> float:
    """The fill mass where the curve first reaches ``target`` (linear between levels); nan if never."""
    m_t, m_a = np.asarray(m_t), np.asarray(m_a)
    above = np.nonzero(m_a >= target)[0]
    if len(above) == 0:
        return float("nan")
    i = int(above[0])
    if i == 0:
        return float(m_t[0] * target / m_a[0]) if m_a[0] > 0 else float(m_t[0])
    f = (target - m_a[i - 1]) / (m_a[i] - m_a[i - 1])
    return float(m_t[i - 1] + f * (m_t[i] - m_t[i - 1]))


def scene_row(name: str, reading: str, outs: list) -> tuple[dict, dict]:
    """Pooled fit and ensemble statistics of one scene and reading (outcomes of its seeds)."""
    tables = [read_levels(o.out) for o in outs]
    tables = [t for t in tables if len(t) >= 2]
    facts = _scene_facts(outs[0].summary)
    ens = ensemble(tables)
    fit = fit_janssen(ens["m_t_all"].ravel(), ens["m_a_all"].ravel())
    per_seed = [fit_janssen(ens["m_t_all"][k], ens["m_a_all"][k]).m_sat for k in range(ens["seeds"])]
    rho_b = float(np.mean([o.summary["fit"]["bulk_density_kg_m3"] for o in outs if o.summary.get("fit")]))
    R = 0.5 * facts["diameter_m"]
    lam = fit.m_sat / (rho_b * math.pi * R ** 2)
    mu_k = R / (2 * lam)
    mean_fit = fit_janssen(ens["m_t"], ens["m_a_mean"])
    row = {"scene": name, "reading": reading, "material": facts["material"], "D_m": facts["diameter_m"],
           "D_over_d": facts["diameter_m"] / facts["d_grain_m"], "seeds": ens["seeds"], "levels": len(ens["m_t"]),
           "m_t_max_kg": float(ens["m_t"][-1]),
           "m_sat_kg": fit.m_sat, "m_sat_err_kg": fit.m_sat_err,
           "m_sat_seed_std_kg": float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else float("nan"),
           "m_sat_over_m_t_max": fit.m_sat / float(ens["m_t"][-1]), "saturated": fit.saturated,
           "rho_b_kg_m3": rho_b, "lambda_m": lam, "lambda_over_d": lam / facts["d_grain_m"],
           "mu_w_K_fit": mu_k, "mu_w": facts["mu_w"], "phi_deg": facts["phi_deg"],
           "mu_w_K_jaky": facts["mu_w"] * facts["K_jaky"], "mu_w_K_rankine": facts["mu_w"] * facts["K_rankine"],
           "K_fit": mu_k / facts["mu_w"] if facts["mu_w"] > 0 else float("nan"),
           "m_t_95_kg": reach_fraction(ens["m_t"], ens["m_a_mean"], 0.95 * fit.m_sat),
           "m_t_95_over_m_sat": reach_fraction(ens["m_t"], ens["m_a_mean"], 0.95 * fit.m_sat) / fit.m_sat,
           "rms_residual_kg": mean_fit.rms_residual, "rms_residual_rel": mean_fit.rms_residual / fit.m_sat,
           "r2": mean_fit.r2, "max_m_a_over_m_t": float(np.max(ens["m_a_all"] / ens["m_t_all"])),
           "wall_time_s": float(sum(o.summary.get("wall_time_s", 0.0) for o in outs))}
    for key in ("wall_share", "base_share", "fraction_at_coulomb", "mean_mobilisation", "residual_over_weight"):
        vals = [((o.summary.get("diagnostics") or {}).get(key)) for o in outs]
        vals = [v for v in vals if isinstance(v, (int, float))]
        if vals:
            row[key] = float(np.mean(vals))
    return row, ens


def analyse(outcomes: list, root: Path, command: str, planned: int | None = None) -> dict:
    root = Path(root)
    rows = [outcome_row(o) for o in outcomes]
    for o, r in zip(outcomes, rows):
        for k, v in ((o.summary.get("diagnostics") or {}).items()):
            if isinstance(v, (int, float, str, bool)):
                r[f"diag_{k}"] = v
    write_csv(root / "runs.csv", rows)
    done = [o for o in outcomes if o.status == "complete" and len(read_levels(o.out)) >= 2]
    groups: dict = {}
    for o in done:
        meta = dict(o.spec.meta)
        if meta.get("group") == "main":
            groups.setdefault((meta["scene_name"], meta["reading"]), []).append(o)
    scene_rows, curves, ens_by = [], [], {}
    for (name, reading), outs in groups.items():
        row, ens = scene_row(name, reading, outs)
        scene_rows.append(row)
        ens_by[(name, reading)] = (row, ens)
        for i in range(len(ens["m_t"])):
            curves.append({"scene": name, "reading": reading, "level": i + 1, "m_t_kg": ens["m_t"][i],
                           "m_a_mean_kg": ens["m_a_mean"][i], "m_a_std_kg": ens["m_a_std"][i],
                           "m_a_min_kg": ens["m_a_min"][i], "m_a_max_kg": ens["m_a_max"][i],
                           "janssen_kg": row["m_sat_kg"] * -math.expm1(-ens["m_t"][i] / row["m_sat_kg"])})
    write_csv(root / "scenes.csv", scene_rows)
    write_csv(root / "curves.csv", curves)
    expo = exponent_rows(scene_rows)
    write_csv(root / "exponent.csv", expo)
    present = {r["material"] for r in scene_rows}
    mats = material_rows(scene_rows, STUDY_MATERIALS if set(STUDY_MATERIALS) <= present else None)
    write_csv(root / "materials.csv", mats)
    pour = pour_rows(done)
    write_csv(root / "pour_height.csv", pour)
    try:
        plots(root, ens_by, expo, pour, done)
    except ImportError:  # pragma: no cover - matplotlib is a dependency; tables are the result
        pass
    text = report(scene_rows, expo, pour, rows, command, planned, mats)
    from ..output import write_atomic
    write_atomic(root / "report.md", text)
    return {"runs": rows, "scenes": scene_rows, "exponent": expo, "pour": pour, "materials": mats,
            "report_text": text}


def exponent_rows(scene_rows: list[dict]) -> list[dict]:
    """M_sat = A D^p per material and reading (needs >= 2 diameters; p_err is nan with exactly two)."""
    out = []
    keys = sorted({(r["material"], r["reading"]) for r in scene_rows})
    for mat, rd in keys:
        rs = sorted([r for r in scene_rows if r["material"] == mat and r["reading"] == rd], key=lambda r: r["D_m"])
        if len({r["D_m"] for r in rs}) < 2:
            continue
        D = np.array([r["D_m"] for r in rs])
        M = np.array([r["m_sat_kg"] for r in rs])
        err = np.array([math.hypot(r["m_sat_err_kg"], r["m_sat_seed_std_kg"] if math.isfinite(
            r["m_sat_seed_std_kg"]) else 0.0) for r in rs])
        p, p_err, A, _ = fit_power_law(D, M, err if np.all(err > 0) else None)
        out.append({"material": mat, "reading": rd, "diameters": len(D), "exponent": p,
                    "exponent_err": p_err if len(D) > 2 else float("nan"), "prefactor": A,
                    "D_min_m": float(D.min()), "D_max_m": float(D.max()),
                    "consistent_with_3": bool(len(D) > 2 and abs(p - 3) <= 2 * p_err)})
    return out


def _sigma(r: dict) -> float:
    """M_sat uncertainty of a scene row: the fit error and the seed spread (where there are >= 2 seeds)."""
    sd = r["m_sat_seed_std_kg"]
    return math.hypot(r["m_sat_err_kg"], sd if math.isfinite(sd) else 0.0)


STUDY_MATERIALS = ("mungbean", "soybean")   # the study's comparison (the 4 mm scene is not a bean)


def material_rows(scene_rows: list[dict], only: tuple | None = None) -> list[dict]:
    """Two materials in the same tube and reading: M_sat of each (what the balance shows: the smaller M_sat, the
    sooner M_a stops growing with the fill mass), their ratio with its propagated error and their difference in
    combined standard errors (z); ``stronger`` names the material with the smaller M_sat when |z| >= 2, else
    ``not separable``.  Also the Janssen lengths lambda = M_sat / (rho_b pi R^2), which take the bulk density
    out (the effect per height of fill), and mu_w K from each fit.  ``only``: compare these materials only."""
    out = []
    by: dict = {}
    for r in scene_rows:
        if only is None or r["material"] in only:
            by.setdefault((round(r["D_m"], 6), r["reading"]), []).append(r)
    for (D, rd), rs in sorted(by.items()):
        rs = sorted(rs, key=lambda r: r["material"])
        for a_i in range(len(rs)):
            for b_i in range(a_i + 1, len(rs)):
                a, b = rs[a_i], rs[b_i]
                if a["material"] == b["material"]:
                    continue
                ma, mb, sa, sb = a["m_sat_kg"], b["m_sat_kg"], _sigma(a), _sigma(b)
                ratio = mb / ma
                z = (mb - ma) / math.hypot(sa, sb) if (sa > 0 or sb > 0) else float("nan")
                stronger = (a["material"] if ma < mb else b["material"]) if abs(z) >= 2 else "not separable"
                out.append({"D_m": D, "reading": rd, "material_a": a["material"], "material_b": b["material"],
                            "seeds_a": a["seeds"], "seeds_b": b["seeds"],
                            "m_sat_a_kg": ma, "m_sat_a_err_kg": sa, "m_sat_b_kg": mb, "m_sat_b_err_kg": sb,
                            "m_sat_ratio_b_over_a": ratio, "m_sat_ratio_err": ratio * math.hypot(sa / ma, sb / mb),
                            "z": z, "lambda_a_m": a["lambda_m"], "lambda_b_m": b["lambda_m"],
                            "mu_w_K_a": a["mu_w_K_fit"], "mu_w_K_b": b["mu_w_K_fit"], "stronger": stronger})
    return out


def pour_rows(done: list) -> list[dict]:
    """Pour-height sensitivity: per height, the mean M_sat and the largest M_a / M_t over seeds."""
    by: dict = {}
    for o in done:
        meta = dict(o.spec.meta)
        if meta.get("group") == "pour_height" or (meta.get("group") == "main" and meta.get("reading") ==
                                                  "as_poured"):
            h = o.summary["protocol"]["pour_height_m"]
            by.setdefault((meta["scene_name"], h), []).append(o)
    sens = {dict(o.spec.meta)["scene_name"] for o in done if dict(o.spec.meta).get("group") == "pour_height"}
    out = []
    for (name, h), outs in sorted(by.items()):
        if name not in sens:
            continue
        tables = [read_levels(o.out) for o in outs]
        ens = ensemble(tables)
        fit = fit_janssen(ens["m_t_all"].ravel(), ens["m_a_all"].ravel())
        out.append({"scene": name, "pour_height_m": h, "seeds": ens["seeds"], "m_sat_kg": fit.m_sat,
                    "m_sat_err_kg": fit.m_sat_err, "m_a_last_mean_kg": float(ens["m_a_mean"][-1]),
                    "m_t_last_kg": float(ens["m_t"][-1]),
                    "max_m_a_over_m_t": float(np.max(ens["m_a_all"] / ens["m_t_all"]))})
    return out


def _profile(out: Path) -> list[dict]:
    import csv
    p = Path(out) / "diagnostics.csv"
    if not p.exists():
        return []
    with open(p, newline="") as f:
        rows = [{k: float(v) if v not in ("", None) else float("nan") for k, v in r.items()}
                for r in csv.DictReader(f)]
    return [r for r in rows if r.get("wall_contacts", 0) > 0]


def _g(v, scale=1e3, fmt=".1f"):
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v * scale, fmt)


def report(scene_rows, expo, pour, rows, command, planned=None, mats=None) -> str:
    L = [f"# Janssen study", "", f"Command: `{command}`", "",
         f"{sum(r['status'] == 'complete' for r in rows)} of {planned or len(rows)} planned runs complete"
         + (f" ({(planned or len(rows)) - len(rows)} not run yet)" if planned and planned > len(rows) else "")
         + ".", "",
         "## Per scene and reading (pooled fit over seeds)", "",
         "| scene | reading | D/d | seeds | M_t max [g] | M_sat [g] | fit err [g] | seed std [g] | lambda/d | "
         "mu_w K fit | mu_w K (Jaky..Rankine) | M_t(95 %) / M_sat | rms resid / M_sat | max M_a/M_t |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(scene_rows, key=lambda r: (r["material"], r["D_m"], r["reading"])):
        L.append(f"| {r['scene']} | {r['reading']} | {r['D_over_d']:.1f} | {r['seeds']} | {_g(r['m_t_max_kg'])} | "
                 f"{_g(r['m_sat_kg'])} | {_g(r['m_sat_err_kg'])} | {_g(r['m_sat_seed_std_kg'])} | "
                 f"{r['lambda_over_d']:.1f} | {r['mu_w_K_fit']:.3f} | {r['mu_w_K_rankine']:.3f}..{r['mu_w_K_jaky']:.3f}"
                 f" | {_g(r['m_t_95_over_m_sat'], 1, '.2f')} | {_g(r['rms_residual_rel'], 100, '.1f')} % | "
                 f"{r['max_m_a_over_m_t']:.3f} |")
    if any("wall_share" in r for r in scene_rows):
        L += ["", "## Diagnostics of the settled column at the last level (mean over seeds)", "",
              "| scene | reading | wall share of the weight | base share | wall contacts at the Coulomb limit | "
              "mean mobilisation abs(f_t) / (mu_w f_n) | force-balance residual / weight |",
              "|---|---|---|---|---|---|---|"]
        for r in sorted(scene_rows, key=lambda r: (r["material"], r["D_m"], r["reading"])):
            L.append(f"| {r['scene']} | {r['reading']} | {_g(r.get('wall_share'), 1, '.3f')} | "
                     f"{_g(r.get('base_share'), 1, '.3f')} | {_g(r.get('fraction_at_coulomb'), 1, '.3f')} | "
                     f"{_g(r.get('mean_mobilisation'), 1, '.3f')} | {_g(r.get('residual_over_weight'), 1, '.1e')} |")
    if expo:
        L += ["", "## M_sat against D (Janssen: exponent 3)", "",
              "| material | reading | diameters | exponent | +- | consistent with 3 (2 sigma) |", "|---|---|---|---|---|---|"]
        for e in expo:
            L.append(f"| {e['material']} | {e['reading']} | {e['diameters']} | {e['exponent']:.2f} | "
                     f"{_g(e['exponent_err'], 1, '.2f')} | {e['consistent_with_3']} |")
    if mats:
        L += ["", "## Material against material in the same tube", "",
              "M_sat uncertainty: the fit error and the seed spread (a one-seed scene has the fit error only, "
              "which understates it). z = the M_sat difference in combined standard errors; the stronger effect is "
              "the smaller M_sat (the balance levels off sooner), named when |z| >= 2. lambda = M_sat / (rho_b pi "
              "R^2) takes the bulk density out.", "",
              "| D [mm] | reading | a | b | seeds a/b | M_sat a [g] | M_sat b [g] | b/a | lambda a [mm] | "
              "lambda b [mm] | z | mu_w K a/b | stronger effect |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for m in mats:
            L.append(f"| {m['D_m'] * 1e3:.0f} | {m['reading']} | {m['material_a']} | {m['material_b']} | "
                     f"{m['seeds_a']}/{m['seeds_b']} | {_g(m['m_sat_a_kg'])} +- {_g(m['m_sat_a_err_kg'])} | "
                     f"{_g(m['m_sat_b_kg'])} +- {_g(m['m_sat_b_err_kg'])} | {m['m_sat_ratio_b_over_a']:.2f} +- "
                     f"{m['m_sat_ratio_err']:.2f} | {_g(m['lambda_a_m'])} | {_g(m['lambda_b_m'])} | "
                     f"{_g(m['z'], 1, '.1f')} | {m['mu_w_K_a']:.3f}/{m['mu_w_K_b']:.3f} | {m['stronger']} |")
    if pour:
        L += ["", "## Pour-height sensitivity (as poured)", "",
              "| scene | pour height [m] | seeds | M_sat [g] | +- [g] | M_a last [g] | M_t last [g] | max M_a/M_t |",
              "|---|---|---|---|---|---|---|---|"]
        for p in pour:
            L.append(f"| {p['scene']} | {p['pour_height_m']:g} | {p['seeds']} | {_g(p['m_sat_kg'])} | "
                     f"{_g(p['m_sat_err_kg'])} | {_g(p['m_a_last_mean_kg'])} | {_g(p['m_t_last_kg'])} | "
                     f"{p['max_m_a_over_m_t']:.3f} |")
    L += ["", "Files: runs.csv, scenes.csv, curves.csv, exponent.csv, materials.csv, pour_height.csv, ma_mt.png, "
          "msat_d.png, "
          "readings.png, pour_height.png, mobilisation.png.", ""]
    return "\n".join(L)


def plots(root: Path, ens_by: dict, expo, pour, done):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    mats = sorted({row["material"] for row, _ in ens_by.values()})
    if ens_by:
        fig, axes = plt.subplots(1, max(len(mats), 1), figsize=(5.5 * max(len(mats), 1), 4.5), squeeze=False)
        names = sorted({n for n, _ in ens_by}, key=lambda n: next(r["D_m"] for (m, _), (r, _) in ens_by.items()
                                                                   if m == n))
        colour = {n: f"C{i % 10}" for i, n in enumerate(names)}
        for ax, mat in zip(axes[0], mats):
            for (name, rd), (row, ens) in sorted(ens_by.items(), key=lambda kv: kv[1][0]["D_m"]):
                if row["material"] != mat:
                    continue
                ls = "-" if rd == "as_poured" else "--"
                mt = np.concatenate([[0.0], ens["m_t"] * 1e3])
                line, = ax.plot(mt, np.concatenate([[0.0], ens["m_a_mean"] * 1e3]), ls, marker="o", ms=3,
                                color=colour[name], label=f"{name} {rd} (M_sat {row['m_sat_kg'] * 1e3:.0f} g)")
                ax.fill_between(mt, np.concatenate([[0.0], ens["m_a_min"] * 1e3]),
                                np.concatenate([[0.0], ens["m_a_max"] * 1e3]), color=line.get_color(), alpha=0.15)
                x = np.linspace(0, mt[-1], 100)
                ax.plot(x, row["m_sat_kg"] * 1e3 * -np.expm1(-x / (row["m_sat_kg"] * 1e3)), ":",
                        color=line.get_color(), lw=1)
            top = max(ens["m_t"][-1] for row, ens in ens_by.values() if row["material"] == mat) * 1e3
            ax.plot([0, top], [0, top], "k-", lw=0.5, label="M_a = M_t")
            ax.set_xlabel("M_t [g]")
            ax.set_ylabel("M_a [g]")
            ax.set_title(f"{mat}: seed range (band), Janssen fit (dotted)")
            ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(root / "ma_mt.png", dpi=110)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        for (mat, rd) in sorted({(r["material"], r["reading"]) for r, _ in ens_by.values()}):
            rs = sorted([r for r, _ in ens_by.values() if r["material"] == mat and r["reading"] == rd],
                        key=lambda r: r["D_m"])
            D = np.array([r["D_m"] for r in rs]) * 1e3
            M = np.array([r["m_sat_kg"] for r in rs]) * 1e3
            E = np.array([math.hypot(r["m_sat_err_kg"], r["m_sat_seed_std_kg"] if math.isfinite(
                r["m_sat_seed_std_kg"]) else 0) for r in rs]) * 1e3
            e = next((x for x in expo if x["material"] == mat and x["reading"] == rd), None)
            lab = f"{mat} {rd}" + (f": p = {e['exponent']:.2f} +- {e['exponent_err']:.2f}" if e else "")
            ax.errorbar(D, M, yerr=E, marker="o", ls="-" if rd == "as_poured" else "--", capsize=3, label=lab)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("tube diameter D [mm]")
        ax.set_ylabel("M_sat [g]")
        ax.set_title("M_sat against D (Janssen: D^3)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(root / "msat_d.png", dpi=110)
        plt.close(fig)
        both = sorted({n for (n, rd) in ens_by if (n, "as_poured") in ens_by and (n, "mobilised") in ens_by})
        if both:
            fig, ax = plt.subplots(figsize=(6, 4.5))
            x = np.arange(len(both))
            for k, rd in enumerate(READINGS):
                ax.bar(x + (k - 0.5) * 0.38, [ens_by[(n, rd)][0]["rms_residual_rel"] * 100 for n in both], 0.38,
                       label=rd)
            ax.set_xticks(x, both, rotation=30, ha="right", fontsize=7)
            ax.set_ylabel("rms Janssen fit residual / M_sat [%]")
            ax.set_title("Which reading does the Janssen form fit better?")
            ax.legend()
            fig.tight_layout()
            fig.savefig(root / "readings.png", dpi=110)
            plt.close(fig)
    prof, seen = [], set()          # per scene and reading, the lowest seed that has a profile
    for o in sorted(done, key=lambda o: o.spec.seed):
        meta = dict(o.spec.meta)
        key = (meta.get("scene_name"), meta.get("reading"))
        if meta.get("group") == "main" and key not in seen:
            p = _profile(o.out)
            if p:
                prof.append((o, p))
                seen.add(key)
    if prof:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for o, p in prof:
            meta = dict(o.spec.meta)
            depth = [r["depth_mid_m"] * 1e3 for r in p]
            ax.plot([r["mean_mobilisation"] for r in p], depth, "-" if meta["reading"] == "as_poured" else "--",
                    marker=".", label=f"{meta['scene_name']} {meta['reading']}")
        ax.invert_yaxis()
        ax.set_xlabel("wall contacts: mean abs(f_t) / (mu_w f_n)  (1 = at the Coulomb limit)")
        ax.set_ylabel("depth below the free surface [mm]")
        ax.set_xlim(0, 1.05)
        ax.set_title("friction mobilisation at the wall (last level, one seed)")
        ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(root / "mobilisation.png", dpi=110)
        plt.close(fig)
    if pour:
        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        for o in done:
            meta = dict(o.spec.meta)
            h = o.summary["protocol"]["pour_height_m"]
            if meta.get("reading") != "as_poured" or not any(
                    p["scene"] == meta["scene_name"] and p["pour_height_m"] == h for p in pour):
                continue
            lv = read_levels(o.out)
            ax.plot([r["m_t_kg"] * 1e3 for r in lv], [r["m_a_kg"] * 1e3 for r in lv], marker=".",
                    label=f"{meta['scene_name']} pour {h:g} m seed {o.spec.seed}")
        top = max(p["m_t_last_kg"] for p in pour) * 1e3
        ax.plot([0, top], [0, top], "k-", lw=0.5, label="M_a = M_t")
        ax.set_xlabel("M_t [g]")
        ax.set_ylabel("M_a [g]")
        ax.set_title("pour-height sensitivity (as poured)")
        ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(root / "pour_height.png", dpi=110)
        plt.close(fig)
