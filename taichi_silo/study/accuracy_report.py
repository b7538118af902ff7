"""The accuracy study's analysis and report: errors against the reference, Pareto front, plot and tables
(taichi_silo/study/accuracy.py).

Contract
- ``aggregate(settings, outcomes, verification)`` takes the study's ``Setting`` list (the reference first), the
  run outcomes by run id and the collision checks by ``(axis, value)``; returns ``(rows, level_rows)``: one row
  per setting with the keys of ``CSV_KEYS`` (accuracy.csv) and one per setting and fill level
  (levels_error.csv).  Fits whose M_sat standard error exceeds ``FIT_MAX_REL_ERR`` of M_sat are left out.
- ``mark_pareto(rows, err_key)`` sets ``pareto`` in the rows no other row beats in wall time and error.
- ``plot(rows, path, title, command)`` writes accuracy.png at ``path``; ``table_markdown(rows)`` returns the
  markdown table of docs/accuracy.md (table.md); ``table_text(rows)`` the plain-text table for stderr.
- Reads the runs' level tables (runner.read_levels); writes only the plot.
"""
from __future__ import annotations

import math
from pathlib import Path

from .accuracy_plan import AXES, _overrides_list
from .runner import read_levels


FIT_MAX_REL_ERR = 0.5     # a Janssen fit whose M_sat standard error exceeds this fraction is not used for M_sat
CSV_KEYS = ("axis", "value", "role", "seeds", "runs_ok", "status", "dt_s", "dt_fraction", "steps_per_contact",
            "wall_time_s", "time_vs_baseline", "time_vs_reference", "steps", "steps_vs_baseline", "m_sat_kg",
            "m_sat_sem_kg", "m_sat_spread_rel", "m_sat_err_rel", "m_sat_err_se_rel", "m_sat_z", "lambda_m",
            "lambda_err_rel", "m_a_rms_err_rel", "m_a_max_err_rel",
            "m_a_spread_rel", "m_a_beyond_noise", "m_sat_beyond_noise", "deficit_last_rel", "deficit_err_last",
            "e_input", "e_expected", "e_realised", "verify_err",
            "pareto", "overrides", "precision", "note")


# ---------------------------------------------------------------------------------------------- errors

def _stats(vals):
    import numpy as np
    a = np.array([v for v in vals if v is not None and math.isfinite(v)], float)
    if not len(a):
        return None, None
    return float(a.mean()), (float(a.std(ddof=1)) if len(a) > 1 else 0.0)


def _mean_curve(outs):
    """Seed-mean M_t and M_a per level over the runs that measured that level."""
    import numpy as np
    curves = [read_levels(o.out) for o in outs]
    curves = [[(c["m_t_kg"], c["m_a_kg"]) for c in cur if isinstance(c.get("m_a_kg"), float)] for cur in curves]
    curves = [c for c in curves if c]
    if not curves:
        return None
    n = min(len(c) for c in curves)
    a = np.array([c[:n] for c in curves], float)           # (seeds, levels, 2)
    std = a[:, :, 1].std(axis=0, ddof=1) if len(a) > 1 else np.zeros(n)
    return a[:, :, 0].mean(axis=0), a[:, :, 1].mean(axis=0), std


def aggregate(settings, outcomes: dict, verification: dict) -> list[dict]:
    import numpy as np

    def summary_of(st):
        outs = [outcomes[s.run_id] for s in st.specs if s.run_id in outcomes]
        ok = [o for o in outs if o.status == "complete" and (o.summary.get("fit") or {}).get("m_sat")]
        fits = [o.summary["fit"] for o in ok if o.summary["fit"]["m_sat_err"] <= FIT_MAX_REL_ERR * o.summary["fit"]["m_sat"]]
        m_sat, m_sat_sd = _stats([f["m_sat"] for f in fits])
        lam, _ = _stats([f["lambda_m"] for f in fits])
        wall, _ = _stats([o.summary.get("wall_time_s", o.wall_time_s) for o in outs if o.status != "failed"])
        steps, _ = _stats([float(o.summary["steps"]) for o in ok if o.summary.get("steps")])
        statuses = sorted({o.status for o in outs}) or ["missing"]
        ts = next((o.summary.get("timestep") for o in outs if o.summary.get("timestep")), {}) or {}
        reasons = sorted({o.summary.get("reason") or o.message for o in outs if o.status != "complete"} - {""})
        if len(fits) < len(ok):
            reasons.append(f"M_sat: {len(ok) - len(fits)} of {len(ok)} fits unconstrained (standard error above "
                           f"{FIT_MAX_REL_ERR:.0%} of M_sat: the fill does not reach saturation), left out")
        unsettled = sum(len(o.summary.get("unsettled_levels") or []) for o in outs)
        if unsettled:
            reasons.append(f"{unsettled} level(s) over {len(outs)} runs hit settle_max_time before the settling "
                           "criterion")
        return {"outs": outs, "ok": ok, "fits": fits, "m_sat": m_sat, "m_sat_sd": m_sat_sd, "lambda": lam, "wall": wall,
                "steps": steps,
                "status": "/".join(statuses), "curve": _mean_curve(ok), "timestep": ts, "reasons": reasons}

    sums = [summary_of(st) for st in settings]
    level_rows = []
    ref = sums[0]
    base = next((s for st, s in zip(settings, sums) if st.role == "baseline"), ref)
    rows = []
    for st, s in zip(settings, sums):
        ts = s["timestep"]
        row = {"axis": st.axis, "value": st.value, "role": st.role, "seeds": len(st.specs), "runs_ok": len(s["ok"]),
               "status": s["status"], "dt_s": ts.get("dt"),
               "dt_fraction": (ts["dt"] / ts["dt_stable"]) if ts.get("dt_stable") else None,
               "wall_time_s": s["wall"], "m_sat_kg": s["m_sat"], "lambda_m": s["lambda"],
               "m_sat_spread_rel": (s["m_sat_sd"] / s["m_sat"]) if s["m_sat"] else None,
               "m_sat_sem_kg": (s["m_sat_sd"] / math.sqrt(len(s["fits"]))) if len(s["fits"]) > 1 else None,
               "steps": s["steps"],
               "overrides": ";".join(_overrides_list({}, st.overrides)), "precision": st.precision,
               "note": "; ".join(x for x in [st.note] + s["reasons"] if x)}
        if s["wall"] and base["wall"]:
            row["time_vs_baseline"] = s["wall"] / base["wall"]
        if s["wall"] and ref["wall"]:
            row["time_vs_reference"] = s["wall"] / ref["wall"]
        if s["steps"] and base["steps"]:
            row["steps_vs_baseline"] = s["steps"] / base["steps"]
        if s["m_sat"] and ref["m_sat"]:
            row["m_sat_err_rel"] = (s["m_sat"] - ref["m_sat"]) / ref["m_sat"]
            if len(s["fits"]) > 1 and len(ref["fits"]) > 1:
                se = math.hypot(s["m_sat_sd"] / math.sqrt(len(s["fits"])),
                                ref["m_sat_sd"] / math.sqrt(len(ref["fits"])))
                row["m_sat_beyond_noise"] = bool(abs(s["m_sat"] - ref["m_sat"]) > 2 * se)
                if st.role != "reference":
                    row["m_sat_err_se_rel"] = se / ref["m_sat"]
                    row["m_sat_z"] = (s["m_sat"] - ref["m_sat"]) / se if se > 0 else None
        if s["lambda"] and ref["lambda"]:
            row["lambda_err_rel"] = (s["lambda"] - ref["lambda"]) / ref["lambda"]
        if s["curve"] is not None and ref["curve"] is not None:
            mt, ma, sd = s["curve"]
            rmt, rma, rsd = ref["curve"]
            inside = (mt >= rmt[0] * (1 - 1e-9)) & (mt <= rmt[-1] * (1 + 1e-9))
            if inside.any():
                d = (ma[inside] - np.interp(mt[inside], rmt, rma)) / np.interp(mt[inside], rmt, rma)
                row["m_a_rms_err_rel"] = float(np.sqrt(np.mean(d * d)))
                row["m_a_max_err_rel"] = float(np.max(np.abs(d)))
            for k in range(len(mt)):
                ok = bool(inside[k])
                m_ref = float(np.interp(mt[k], rmt, rma)) if ok else None
                level_rows.append({"axis": st.axis, "value": st.value, "level": k + 1, "m_t_kg": float(mt[k]),
                                   "m_a_kg": float(ma[k]), "m_a_seed_std_kg": float(sd[k]),
                                   "m_a_ref_kg": m_ref,
                                   "err_rel": (float(ma[k]) - m_ref) / m_ref if ok else None})
            row["m_a_spread_rel"] = float(np.sqrt(np.mean((sd / ma) ** 2)))
            if inside.any():
                k = int(np.nonzero(inside)[0][-1])                 # the last (most loaded) common level
                m_ref = float(np.interp(mt[k], rmt, rma))
                if mt[k] - m_ref > 0:
                    row["deficit_err_last"] = float((ma[k] - m_ref) / (mt[k] - m_ref))
                    row["deficit_last_rel"] = float((mt[k] - m_ref) / mt[k])
                if len(s["ok"]) > 1 and len(ref["ok"]) > 1:
                    rsd_k = float(np.interp(mt[k], rmt, rsd))
                    se = math.hypot(sd[k] / math.sqrt(len(s["ok"])), rsd_k / math.sqrt(len(ref["ok"])))
                    row["m_a_beyond_noise"] = bool(abs(ma[k] - m_ref) > 2 * se)
        v = verification.get((st.axis, st.value))
        if v:
            row.update({k: v[k] for k in ("e_input", "e_expected", "e_realised", "verify_err")})
            row["steps_per_contact"] = v["steps_per_contact"]
        rows.append(row)
    mark_pareto(rows, "m_a_rms_err_rel")
    return rows, level_rows


def mark_pareto(rows, err_key: str):
    """pareto = True for each row no other row beats in both wall time and |error| (the reference included)."""
    pts = [(r["wall_time_s"], abs(r[err_key]), i) for i, r in enumerate(rows)
           if r.get("wall_time_s") and r.get(err_key) is not None]
    for t, e, i in pts:
        rows[i]["pareto"] = not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for t2, e2, _ in pts)


# ---------------------------------------------------------------------------------------------- plot

def plot(rows, path: Path, title: str, command: str = ""):
    import textwrap
    import matplotlib.ticker
    from ..figures import pyplot
    plt = pyplot()
    fig, axs = plt.subplots(1, 3, figsize=(15, 5.6))
    names = ("reference", "baseline") + AXES
    colours = {a: plt.cm.tab20(2 * i % 20 + (i >= 10)) for i, a in enumerate(names)}
    markers = dict(zip(names, "*sovD^<>pPhXd8"))
    assert len(markers) == len(names), "a marker for every axis"
    ref = rows[0]
    panels = ((axs[0], "m_a_rms_err_rel", "m_a_spread_rel", "M_a per fill level: rms error (%)"),
              (axs[1], "m_sat_err_rel", "m_sat_spread_rel", "fitted M_sat: |error| (%)"),
              (axs[2], "verify_err", None, "collision check: |e_realised / e_closed form - 1| (%)"))
    for ax, key, band, label in panels:
        pts = [r for r in rows if r.get("wall_time_s") and r.get(key) is not None]
        nonzero = [100 * abs(r[key]) for r in pts if r[key]]
        floor = (min(nonzero) / 3) if nonzero else 1e-3
        noise = ref.get(band) if band else None
        if noise:
            ax.axhspan(floor, 100 * noise, color="0.88", zorder=0)
            ax.text(0.02, 0.02, f"grey: seed spread of the reference ({100 * noise:.2g} %)", transform=ax.transAxes,
                    fontsize=7, color="0.35")
        for r in pts:
            y = max(100 * abs(r[key]), floor)
            ax.scatter(r["wall_time_s"], y, color=colours.get(r["axis"], "k"), marker=markers.get(r["axis"], "o"),
                       s=45, zorder=3)
            ax.annotate(f"{r['value'] if r['axis'] not in ('reference', 'baseline') else r['axis']}",
                        (r["wall_time_s"], y), fontsize=6.5, xytext=(3, 3), textcoords="offset points")
        front = sorted((r["wall_time_s"], max(100 * abs(r[key]), floor)) for r in pts if _front(pts, r, key))
        if front:
            xs, ys = zip(*front)
            ax.step(xs, ys, where="post", color="k", lw=0.8, zorder=2)
            ax.scatter(xs, ys, facecolors="none", edgecolors="k", s=150, zorder=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.set_ylim(bottom=floor / 1.5)
        ax.set_xlabel("wall time per run (s, seed mean)")
        ax.set_title(label, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    handles = [plt.Line2D([], [], ls="", marker=markers[a], color=colours[a], label=a) for a in names
               if any(r["axis"] == a for r in rows)]
    handles.append(plt.Line2D([], [], ls="-", marker="o", mfc="none", color="k", label="Pareto front"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(title + " (errors against the reference row; a point at the bottom edge is 0)", fontsize=10)
    if command:
        fig.text(0.5, 0.065, "\n".join(textwrap.wrap(command, 220)), ha="center", fontsize=6, color="0.3")
    fig.tight_layout(rect=(0, 0.12, 1, 0.95))
    tmp = path.with_name("." + path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _front(pts, r, key):
    t, e = r["wall_time_s"], abs(r[key])
    return not any((q["wall_time_s"] <= t and abs(q[key]) <= e) and (q["wall_time_s"] < t or abs(q[key]) < e)
                   for q in pts)


def _pct(v, signed=True):
    if v is None:
        return "-"
    return f"{100 * v:+.1f}%" if signed else f"{100 * v:.1f}%"


def _grams(m, sem) -> str:
    if m is None:
        return "-"
    return f"{m * 1e3:.1f}" + (f" +- {sem * 1e3:.1f}" if sem is not None else "")


def _err_se(r) -> str:
    """The M_sat error against the reference with its combined standard error and z (their ratio)."""
    if r.get("m_sat_err_rel") is None or r.get("role") == "reference":
        return "-" if r.get("role") != "reference" else "(reference)"
    if r.get("m_sat_err_se_rel") is None:
        return _pct(r["m_sat_err_rel"])
    z = r.get("m_sat_z")
    return f"{_pct(r['m_sat_err_rel'])} +- {_pct(r['m_sat_err_se_rel'], False)}" + (f" ({z:+.1f})" if z is not None else "")


def plot_convergence(rows, path: Path, title: str) -> bool:
    """M_sat (seed mean +- standard error) against dt over the dt axis and the baseline (the scene as written),
    with the reference's band, and the steps a run took: the convergence series of docs/accuracy.md."""
    from ..figures import pyplot
    pts = [r for r in rows if r["axis"] in ("dt", "baseline") and r.get("dt_s") and r.get("m_sat_kg")
           and r.get("m_sat_sem_kg") is not None]
    if len(pts) < 2:
        return False
    plt = pyplot()
    pts.sort(key=lambda r: r["dt_s"])
    ref = next((r for r in rows if r.get("role") == "reference"), None)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    if ref and ref.get("m_sat_sem_kg") is not None:
        m, e = ref["m_sat_kg"] * 1e3, ref["m_sat_sem_kg"] * 1e3
        ax.axhspan(m - e, m + e, color="0.85", label=f"reference +- s.e. ({ref['axis']} = {ref['value']})")
    ax.errorbar([r["dt_s"] for r in pts], [r["m_sat_kg"] * 1e3 for r in pts],
                yerr=[r["m_sat_sem_kg"] * 1e3 for r in pts], fmt="o-", capsize=3, label="seed mean +- s.e.")
    for r in pts:
        if r.get("role") == "baseline":
            ax.annotate("scene as written", (r["dt_s"], r["m_sat_kg"] * 1e3), textcoords="offset points",
                        xytext=(5, -12), fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("dt (s)")
    ax.set_ylabel("M_sat (g)")
    ax.legend(fontsize=8)
    ax2.plot([r["dt_s"] for r in pts], [r.get("steps") or float("nan") for r in pts], "s-C1")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("dt (s)")
    ax2.set_ylabel("steps per run (seed mean)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def table_markdown(rows) -> str:
    """accuracy.csv as the markdown table of docs/accuracy.md."""
    head = ("| setting | dt (s) | dt / dt_stable | steps per contact | wall time (s) | x baseline | steps x baseline | "
            "M_a rms error | M_a seed spread | M_a error / wall load, last level | M_sat (g) +- s.e. | "
            "M_sat error +- s.e. (z) | M_sat seed spread | collision check | Pareto |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        name = r["axis"] if r["axis"] in ("baseline",) else f"{r['axis']} = {r['value']}"
        if r.get("role") == "reference":
            name += " (reference)"
        f = lambda k, fmt: (fmt.format(r[k]) if r.get(k) is not None else "-")   # noqa: E731
        lines.append(
            f"| {name} | {f('dt_s', '{:.3g}')} | {f('dt_fraction', '{:.3f}')} | {f('steps_per_contact', '{:.1f}')} | "
            f"{f('wall_time_s', '{:.0f}')} | {f('time_vs_baseline', '{:.2f}')} | {f('steps_vs_baseline', '{:.2f}')} | "
            f"{_pct(r.get('m_a_rms_err_rel'), False)} | {_pct(r.get('m_a_spread_rel'), False)} | "
            f"{_pct(r.get('deficit_err_last'))} | {_grams(r.get('m_sat_kg'), r.get('m_sat_sem_kg'))} | "
            f"{_err_se(r)} | {_pct(r.get('m_sat_spread_rel'), False)} | {_pct(r.get('verify_err'), False)} | "
            f"{'yes' if r.get('pareto') else ''} |")
    return "\n".join(lines) + "\n"


def table_text(rows) -> str:
    lines = [f"{'setting':<22} {'status':<10} {'time':>7} {'x base':>6} {'M_sat':>8} {'spread':>6} "
             f"{'dM_sat':>7} {'dlambda':>7} {'M_a rms':>7} {'dwall':>7} {'verify':>7}"]
    for r in rows:
        lines.append(f"{r['axis'] + '=' + r['value']:<22} {r['status'][:10]:<10} "
                     f"{(r.get('wall_time_s') or 0):7.1f} {(r.get('time_vs_baseline') or 0):6.2f} "
                     f"{(r.get('m_sat_kg') or 0) * 1e3:7.1f}g {_pct(r.get('m_sat_spread_rel'), False):>6} "
                     f"{_pct(r.get('m_sat_err_rel')):>7} {_pct(r.get('lambda_err_rel')):>7} "
                     f"{_pct(r.get('m_a_rms_err_rel'), False):>7} {_pct(r.get('deficit_err_last')):>7} "
                     f"{_pct(r.get('verify_err'), False):>7}"
                     + (" *" if r.get("pareto") else ""))
    return "\n".join(lines)
