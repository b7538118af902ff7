"""The cross-check's report (benchmarks/crosscheck_lammps.py ``report``): both codes' cached runs compared per
level and by their Janssen fits (seed mean, s.d., s.e., z of the difference), the plots of docs/validation.md
and docs/results/crosscheck.json.  Runs in the taichi venv (the fits use taichi_silo.janssen)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from crosscheck_lammps import READINGS


def collect(work: Path) -> dict:
    """{(scene, reading): {code: [run, ...]}} of the finished runs in work, by seed."""
    out: dict = {}
    for f in sorted(work.glob("*_ours.json")) + sorted(work.glob("*_lammps.json")):
        r = json.loads(f.read_text())
        sp = r["spec"]
        out.setdefault((sp["scene"], sp["reading"]), {}).setdefault(r["code"], []).append(r)
    return out


def stats(vals) -> tuple[float, float, float]:
    v = np.asarray(vals, float)
    sd = float(v.std(ddof=1)) if len(v) > 1 else float("nan")
    return float(v.mean()), sd, sd / math.sqrt(len(v))


def level_rows(o: list, l: list, nlev: int) -> list:
    """Per level: each code's seed mean, s.d., s.e. of M_a, the difference and its z."""
    rows = []
    for i in range(nlev):
        mt = o[0]["levels"][i]["m_t_kg"] if o else l[0]["levels"][i]["m_t_kg"]
        row = {"level": i + 1, "m_t_kg": mt}
        for code, rs in (("ours", o), ("lammps", l)):
            row[code] = dict(zip(("mean", "sd", "se"), stats([r["levels"][i]["m_a_kg"] for r in rs])),
                             seeds=len(rs), settled=all(r["levels"][i]["settled"] for r in rs),
                             settle_time_s=float(np.mean([r["levels"][i]["settle_time_s"] for r in rs])))
        se = math.hypot(row["ours"]["se"], row["lammps"]["se"])
        row["diff_kg"] = row["ours"]["mean"] - row["lammps"]["mean"]
        row["z"] = row["diff_kg"] / se if se > 0 else float("nan")
        rows.append(row)
    return rows


def compare(runs: dict) -> dict:
    from taichi_silo.janssen import fit_janssen
    o, l = runs.get("ours", []), runs.get("lammps", [])
    nlev = min([len(r["levels"]) for r in o + l] or [0])
    rows = level_rows(o, l, nlev)
    fits = {}
    for code, rs in (("ours", o), ("lammps", l)):
        ms = [fit_janssen([lv["m_t_kg"] for lv in r["levels"][:nlev]], [lv["m_a_kg"] for lv in r["levels"][:nlev]])
              for r in rs]
        mean, sd, se = stats([f.m_sat for f in ms])
        fits[code] = dict(m_sat_mean=mean, m_sat_sd=sd, m_sat_se=se, per_seed=[f.m_sat for f in ms],
                          fit_err=[f.m_sat_err for f in ms], saturated=[f.saturated for f in ms],
                          seeds=[r["spec"]["seed"] for r in rs], wall_s=[r["wall_s"] for r in rs])
    for code, rs in (("ours", o), ("lammps", l)):      # one number per seed: mean M_a / M_t over the levels
        fits[code]["ratio_mean"], _, fits[code]["ratio_se"] = stats(
            [np.mean([lv["m_a_kg"] / lv["m_t_kg"] for lv in r["levels"][:nlev]]) for r in rs])
    if o and l:
        fits["ratio_rel_diff"] = fits["ours"]["ratio_mean"] / fits["lammps"]["ratio_mean"] - 1
        fits["ratio_z"] = ((fits["ours"]["ratio_mean"] - fits["lammps"]["ratio_mean"])
                           / math.hypot(fits["ours"]["ratio_se"], fits["lammps"]["ratio_se"]))
        se = math.hypot(fits["ours"]["m_sat_se"], fits["lammps"]["m_sat_se"])
        d = fits["ours"]["m_sat_mean"] - fits["lammps"]["m_sat_mean"]
        fits["rel_diff"] = d / fits["lammps"]["m_sat_mean"]
        fits["z"] = d / se if se > 0 else float("nan")
    return dict(levels=rows, janssen=fits, positions_match=all(r["positions_match"] for r in o),
                spec={k: v for k, v in (o or l)[0]["spec"].items()} if o or l else {})


SAME_RUN = ("scene", "reading", "dt", "k_n", "k_t", "pairs", "settle_ratio", "settle_min_time", "check_every",
            "sample_every", "average_window", "base_drop", "pour_height")


def same_protocol(where: str, ref: dict, run: dict) -> None:
    """Refuse (one line) a run whose protocol differs from ``ref``'s spec in any ``SAME_RUN`` value."""
    bad = [k for k in SAME_RUN if run["spec"].get(k) != ref.get(k)]
    if bad:
        raise SystemExit(f"{where}: seed {run['spec']['seed']} differs from the runs it joins in {bad}")


def pooled(raw: dict, pool: list) -> dict:
    """The first levels with more seeds: runs of shorter fills (``--set grains.count=...``, the same batch
    size) in the ``pool`` folders join the main runs' seeds level by level.  A level measured before the
    next batch is poured is the same level in a fill of any length, so the pooled levels are the same
    quantity; a pool run whose protocol differs in any other value (``SAME_RUN``) is refused."""
    out = {}
    extra = [collect(Path(d)) for d in pool]
    for key, codes in raw.items():
        add = [e[key] for e in extra if key in e]
        if not add:
            continue
        nlev = min(len(r["levels"]) for e in add for rs in e.values() for r in rs)
        merged = {}
        for code, rs in codes.items():
            seen = {r["spec"]["seed"] for r in rs}
            more = [r for e in add for r in e.get(code, [])]
            for r in more:
                same_protocol(f"--pool: {key} {code}", rs[0]["spec"], r)
                if r["spec"]["seed"] in seen:
                    raise SystemExit(f"--pool: {key} {code} seed {r['spec']['seed']}: seed already in the main runs")
                seen.add(r["spec"]["seed"])
            merged[code] = rs + more
        out[key] = dict(levels=level_rows(merged.get("ours", []), merged.get("lammps", []), nlev),
                        seeds={k: sorted(r["spec"]["seed"] for r in v) for k, v in merged.items()})
    return out


def variants(raw: dict, pool: list, dirs: list) -> list:
    """LAMMPS-only variant runs (e.g. ``run --lammps-pair granular``) against the default LAMMPS runs of the same
    scene, reading and seeds (from the main work folder and the ``pool`` folders), level by level; a variant
    seed without a default run, or of another protocol, is refused."""
    default: dict = {}
    for src in [raw] + [collect(Path(d)) for d in pool]:
        for key, codes in src.items():
            for r in codes.get("lammps", []):
                default.setdefault(key, {})[r["spec"]["seed"]] = r
    rows = []
    for d in dirs:
        for key, codes in sorted(collect(Path(d)).items()):
            var = codes.get("lammps", [])
            missing = sorted(r["spec"]["seed"] for r in var if r["spec"]["seed"] not in default.get(key, {}))
            if missing:
                raise SystemExit(f"--variants {d}: {key} seeds {missing} have no default LAMMPS run in the main "
                                 "or --pool folders")
            ref = [default[key][r["spec"]["seed"]] for r in var]
            for a, b in zip(ref, var):
                same_protocol(f"--variants {d}: {key}", a["spec"], b)
            name = var[0]["spec"].get("lammps_pair") or "variant"
            for i in range(min(len(r["levels"]) for r in var + ref)):
                a, b = (stats([r["levels"][i]["m_a_kg"] for r in rs]) for rs in (ref, var))
                e = math.hypot(a[2], b[2])
                rows.append(dict(scene=key[0], reading=key[1], level=i + 1, variant=name, seeds=len(var),
                                 default=a, changed=b, diff_kg=b[0] - a[0], z=(b[0] - a[0]) / e))
    if rows:
        print("\n| case | seeds | LAMMPS default M_a (g) | variant M_a (g) | variant - default (g) | z |\n"
              "|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} / {r['reading']}, level {r['level']} ({r['variant']}) | {r['seeds']} | "
              f"{1e3 * r['default'][0]:.1f} +- {1e3 * r['default'][2]:.2f} | "
              f"{1e3 * r['changed'][0]:.1f} +- {1e3 * r['changed'][2]:.2f} | "
              f"{1e3 * r['diff_kg']:+.2f} +- {1e3 * math.hypot(r['default'][2], r['changed'][2]):.2f} | "
              f"{r['z']:+.2f} |")
    return rows


def plot(scene: str, res: dict, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from taichi_silo.janssen import janssen_mass
    readings = [r for r in READINGS if (scene, r) in res]
    fig, axes = plt.subplots(2, len(readings), figsize=(5.2 * len(readings), 6.4), squeeze=False,
                             gridspec_kw={"height_ratios": [2.2, 1]}, sharex="col")
    for k, reading in enumerate(readings):
        ax, dx = axes[0][k], axes[1][k]
        c = res[(scene, reading)]
        mt = np.array([r["m_t_kg"] for r in c["levels"]])
        ax.plot([0, mt.max()], [0, mt.max()], color="0.7", lw=0.8, ls=":", label="hydrostatic M_a = M_t")
        for code, col in (("ours", "C0"), ("lammps", "C3")):
            mu = np.array([r[code]["mean"] for r in c["levels"]])
            sd = np.array([r[code]["sd"] for r in c["levels"]])
            if not np.all(np.isfinite(mu)):
                continue
            j = c["janssen"][code]
            ax.fill_between(mt, mu - sd, mu + sd, color=col, alpha=0.25, lw=0)
            ax.plot(mt, mu, "o-", color=col, ms=4, label=f"{code} ({c['levels'][0][code]['seeds']} seeds): "
                    f"M_sat {1e3 * j['m_sat_mean']:.0f} +- {1e3 * j['m_sat_se']:.0f} g")
            x = np.linspace(0, mt.max(), 100)
            ax.plot(x, janssen_mass(x, j["m_sat_mean"]), color=col, lw=0.8, ls="--")
        ax.set_title(f"{scene}: {reading}", fontsize=10)
        ax.set_ylabel("apparent mass M_a (kg)")
        ax.legend(fontsize=7, loc="upper left")
        diff = np.array([1e3 * r["diff_kg"] for r in c["levels"]])
        se = np.array([1e3 * math.hypot(r["ours"]["se"], r["lammps"]["se"]) for r in c["levels"]])
        dx.fill_between(mt, -2 * se, 2 * se, color="0.8", lw=0, label="+-2 combined s.e.")
        dx.axhline(0, color="0.5", lw=0.6)
        dx.plot(mt, diff, "ko-", ms=3, label="ours - LAMMPS")
        dx.set_xlabel("filled mass M_t (kg)")
        dx.set_ylabel("M_a difference (g)")
        dx.legend(fontsize=7, loc="lower left")
    fig.suptitle("taichi_silo vs LAMMPS, identical protocol: seed mean, band +-1 seed s.d., "
                 "dashed: Janssen fit", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def old_protocol(files: list, ref: dict, steps: list = ()) -> list:
    """LAMMPS from the identical protocol to lammps_ref.py's own fill protocol (``files``: its ``--packing fill``
    outputs), one difference at a time: each of ``steps`` is a work folder of LAMMPS runs of the same scene and
    reading with one more override (e.g. ``--set fill.settle_min_time=0``), compared with the column before it."""
    cols = [("identical protocol", [r["levels"] for r in ref["runs"]])]
    for d in steps:
        runs = collect(Path(d)).get((ref["spec"]["scene"], ref["spec"]["reading"]), {}).get("lammps", [])
        extra = {k: v for k, v in runs[0]["spec"]["overrides"].items() if ref["spec"]["overrides"].get(k) != v}
        cols.append((" ".join(f"{k}={v}" for k, v in extra.items()), [r["levels"] for r in runs]))
    cols.append(("lammps_ref fill", [[dict(m_a_kg=b["base_force_N"] / 9.81) for b in json.loads(Path(f).read_text())
                                       ["batches"]] for f in files]))
    nlev = min(len(r) for _, runs in cols for r in runs)
    print("\n| level | M_t (g) | " + " | ".join(f"{name} (g), seeds {len(runs)}" + (" | diff (z)" if k else "")
                                         for k, (name, runs) in enumerate(cols)) + " |")
    print("|---|---|" + "---|" * (2 * len(cols) - 1))
    rows = []
    for i in range(nlev):
        st = [stats([r[i]["m_a_kg"] for r in runs]) for _, runs in cols]
        row = dict(level=i + 1, m_t_kg=ref["levels"][i]["m_t_kg"],
                   columns=[dict(name=name, mean=m, sd=sd, se=se, seeds=len(runs))
                            for (name, runs), (m, sd, se) in zip(cols, st)])
        cells = [f"{1e3 * st[0][0]:.1f} +- {1e3 * st[0][2]:.1f}"]
        for k in range(1, len(cols)):
            d, e = st[k][0] - st[k - 1][0], math.hypot(st[k][2], st[k - 1][2])
            row["columns"][k].update(diff_kg=d, z=d / e)
            cells += [f"{1e3 * st[k][0]:.1f} +- {1e3 * st[k][2]:.1f}", f"{1e3 * d:+.1f} ({d / e:+.1f})"]
        print(f"| {i + 1} | {1e3 * row['m_t_kg']:.1f} | " + " | ".join(cells) + " |")
        rows.append(row)
    return rows


def report(work: Path, json_out: Path, png_dir: Path, old: list = (), pool: list = (), steps: list = (),
           variant_dirs: list = ()) -> dict:
    raw = collect(work)
    res = {k: compare(v) for k, v in raw.items()}
    first = pooled(raw, pool) if pool else {}
    for scene in sorted({k[0] for k in res}):
        plot(scene, res, png_dir / f"validation_{scene}.png")
    doc = {f"{s}/{r}": v for (s, r), v in sorted(res.items())}
    if old and ("paper", "as_poured") in res:
        ref = dict(res[("paper", "as_poured")], runs=raw[("paper", "as_poured")]["lammps"])
        doc["paper/as_poured/lammps_ref_protocol"] = old_protocol(old, ref, steps)
    for (scene, reading), c in sorted(first.items()):
        doc[f"{scene}/{reading}/first_levels_pooled"] = c
    if variant_dirs:
        doc["lammps_variants"] = variants(raw, pool, variant_dirs)
    json_out.parent.mkdir(parents=True, exist_ok=True)
    json_out.write_text(json.dumps(doc, indent=1, default=float))
    print("\n| scene / reading | ours M_sat (g) | s.d. | s.e. | LAMMPS M_sat (g) | s.d. | s.e. | ours - LAMMPS | z "
          "| mean M_a/M_t: ours | LAMMPS | ours - LAMMPS | z |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for key, c in doc.items():
        j = c.get("janssen", {}) if isinstance(c, dict) else {}
        if "z" in j:
            o, l = j["ours"], j["lammps"]
            print(f"| {key} | {1e3 * o['m_sat_mean']:.1f} | {1e3 * o['m_sat_sd']:.1f} | {1e3 * o['m_sat_se']:.1f} | "
                  f"{1e3 * l['m_sat_mean']:.1f} | {1e3 * l['m_sat_sd']:.1f} | {1e3 * l['m_sat_se']:.1f} | "
                  f"{100 * j['rel_diff']:+.1f} % | {j['z']:+.2f} | {o['ratio_mean']:.4f} | {l['ratio_mean']:.4f} | "
                  f"{100 * j['ratio_rel_diff']:+.2f} % | {j['ratio_z']:+.2f} |")
    for key, c in doc.items():
        if not isinstance(c, dict):
            continue
        seeds = (f" (seeds: ours {len(c['seeds']['ours'])}, LAMMPS {len(c['seeds']['lammps'])})"
                 if "seeds" in c else "")
        print(f"\n### {key}{seeds}\n\n| level | M_t (g) | ours M_a (g) | s.d. | LAMMPS M_a (g) | s.d. | ours - LAMMPS (g) "
              "| combined s.e. (g) | z |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in c["levels"]:
            o, l = r["ours"], r["lammps"]
            print(f"| {r['level']} | {1e3 * r['m_t_kg']:.1f} | {1e3 * o['mean']:.1f} | {1e3 * o['sd']:.1f} | "
                  f"{1e3 * l['mean']:.1f} | {1e3 * l['sd']:.1f} | {1e3 * r['diff_kg']:+.2f} | "
                  f"{1e3 * math.hypot(o['se'], l['se']):.2f} | {r['z']:+.2f} |")
        j = c.get("janssen", {})
        if "z" in j:
            print(f"\nM_sat: ours {1e3 * j['ours']['m_sat_mean']:.1f} +- {1e3 * j['ours']['m_sat_se']:.1f} g, LAMMPS "
                  f"{1e3 * j['lammps']['m_sat_mean']:.1f} +- {1e3 * j['lammps']['m_sat_se']:.1f} g (s.e.), "
                  f"diff {100 * j['rel_diff']:+.1f} %, z {j['z']:+.2f}; positions match: {c['positions_match']}")
    return doc
