"""Two sets of scene runs compared seed by seed: a protocol change against the scene before it.

    python benchmarks/compare_runs.py --ref 'out/study/baseline-scene_s*' --new 'out/ens/seeds/*_s*' [--json F]

Each argument is a glob of run folders (levels.csv, summary.json, spec.json: the study runner's and
``scene --seeds``'s run folders); seeds present in both are compared.  Printed: the last level's M_a and the fitted
M_sat, each as the two seed means with their standard errors, their difference with its combined standard error and
z, and the seed spreads; the rms of the relative difference of the two mean M_a curves against the reference's
mean seed spread; the mean steps a run and their ratio; the steps run in closed form; unsettled levels.
The accuracy study (``study accuracy``) compares settings of one scene file; this compares two protocols whose
runs were made apart (docs/accuracy.md says which)."""
import argparse
import glob
import json
import math
import sys

import numpy as np

from taichi_silo.study.runner import read_levels


def load(pattern: str) -> dict:
    runs = {}
    for folder in sorted(glob.glob(pattern)):
        spec = json.load(open(f"{folder}/spec.json"))
        summ = json.load(open(f"{folder}/summary.json"))
        runs[int(spec["seed"])] = dict(m_a=np.array([r["m_a_kg"] for r in read_levels(folder)], float),
                                       m_sat=(summ.get("fit") or {}).get("m_sat", math.nan), steps=summ["steps"],
                                       closed=summ["protocol"].get("fall_steps_in_closed_form", 0),
                                       unsettled=len(summ.get("unsettled_levels") or []))
    return runs


def mean_se(values) -> tuple:
    a = np.asarray(values, float)
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(len(a))), float(a.std(ddof=1))


def compare(ref: dict, new: dict) -> dict:
    seeds = sorted(set(ref) & set(new))
    if len(seeds) < 2:
        raise SystemExit(f"compare_runs: {len(seeds)} seed(s) in both sets; at least 2 are needed")
    out = {"seeds": seeds}
    for name, get in (("m_a_last", lambda r: r["m_a"][-1]), ("m_sat", lambda r: r["m_sat"])):
        (rm, rs, rsd), (nm, ns, nsd) = mean_se([get(ref[s]) for s in seeds]), mean_se([get(new[s]) for s in seeds])
        d, e = (nm - rm) / rm, math.hypot(rs, ns) / rm
        out[name] = dict(ref=rm, ref_se=rs, new=nm, new_se=ns, diff=d, diff_se=e, z=d / e,
                         ref_spread=rsd / rm, new_spread=nsd / nm)
    r_curve = np.mean([ref[s]["m_a"] for s in seeds], axis=0)
    n_curve = np.mean([new[s]["m_a"] for s in seeds], axis=0)
    out["m_a_rms"] = float(np.sqrt(np.mean(((n_curve - r_curve) / r_curve) ** 2)))
    out["m_a_ref_spread"] = float(np.mean(np.std([ref[s]["m_a"] for s in seeds], axis=0, ddof=1) / r_curve))
    out["steps_ref"] = float(np.mean([ref[s]["steps"] for s in seeds]))
    out["steps_new"] = float(np.mean([new[s]["steps"] for s in seeds]))
    out["steps_closed_form_new"] = [int(new[s]["closed"]) for s in seeds]
    out["unsettled_levels"] = {"ref": sum(ref[s]["unsettled"] for s in seeds),
                               "new": sum(new[s]["unsettled"] for s in seeds)}
    return out


def report(c: dict) -> str:
    lines = [f"{len(c['seeds'])} seeds: {c['seeds']}"]
    for name, label in (("m_a_last", "M_a, last level"), ("m_sat", "M_sat")):
        q = c[name]
        lines.append(f"{label}: {q['ref'] * 1e3:.1f} +- {q['ref_se'] * 1e3:.1f} g -> {q['new'] * 1e3:.1f} +- "
                     f"{q['new_se'] * 1e3:.1f} g: {q['diff'] * 100:+.1f} +- {q['diff_se'] * 100:.1f} % "
                     f"(z {q['z']:+.1f}); seed spread {q['ref_spread'] * 100:.1f} % -> {q['new_spread'] * 100:.1f} %")
    lines.append(f"M_a curves: {c['m_a_rms'] * 100:.1f} % rms apart "
                 f"(reference seed spread {c['m_a_ref_spread'] * 100:.1f} %)")
    closed = c["steps_closed_form_new"]
    lines.append(f"steps a run: {c['steps_ref']:,.0f} -> {c['steps_new']:,.0f} "
                 f"({c['steps_new'] / c['steps_ref']:.3f}x); in closed form (new): {closed[0]:,} a run"
                 + ("" if len(set(closed)) == 1 else " (first seed)"))
    lines.append(f"unsettled levels: {c['unsettled_levels']['ref']} -> {c['unsettled_levels']['new']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ref", required=True, help="glob of the reference's run folders")
    ap.add_argument("--new", required=True, help="glob of the other set's run folders")
    ap.add_argument("--json", help="write the comparison here")
    a = ap.parse_args(argv)
    c = compare(load(a.ref), load(a.new))
    print(report(c))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"ref": a.ref, "new": a.new, **c}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
