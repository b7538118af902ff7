"""The LAMMPS cross-check driver (benchmarks/crosscheck_lammps.py): the generated LAMMPS input carries our
Model's constants and protocol, and the spec's insertion offsets are fill.batch_positions' draws.  Pure Python,
seconds; the one test that runs LAMMPS skips when .venv-lammps is absent (CI does not install it)."""
import importlib.util
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("crosscheck_lammps", REPO / "benchmarks" / "crosscheck_lammps.py")
X = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(X)


def _line(cmds, start):
    hits = [c for c in cmds if c.startswith(start)]
    assert len(hits) == 1, (start, hits)
    return hits[0].split()


@pytest.mark.parametrize("scene", ["paper", "soybean"])
def test_lammps_input_carries_our_constants(scene):
    from taichi_silo.model import Model
    sp = X.protocol_spec(scene, 1, "mobilised")
    sc = X.load(scene, "mobilised")
    m = Model.from_scene(sc, 1)
    d, mass = 2 * m.radius[0], m.mass[0]
    k_n = m.k_n(d)
    cmds = X.lammps_setup(sp)
    pair = _line(cmds, "pair_style")
    assert pair[1] == "gran/hooke/history" and pair[-1] == "limit_damping" and pair[-2] == "1"
    kn, kt, gn, gt, mu = map(float, pair[2:7])
    assert kn == pytest.approx(k_n, rel=1e-12) and kt == pytest.approx(m.kt_ratio * k_n, rel=1e-12)
    gg = m.pairs["grain_grain"]
    m_eff = mass / 2
    assert gn * m_eff == pytest.approx(2 * gg.zeta * math.sqrt(m_eff * k_n), rel=1e-10)    # eta_n
    assert gt == pytest.approx(m.etat_ratio * gn, rel=1e-12) and mu == pytest.approx(gg.friction)
    for fix, pair_name in (("fix side", "grain_wall"), ("fix base", "grain_base")):
        w = _line(cmds, fix)
        i = w.index("hooke")
        p = m.pairs[pair_name]
        assert float(w[i + 1]) == pytest.approx(k_n, rel=1e-12)
        assert float(w[i + 2]) * mass == pytest.approx(2 * p.zeta * math.sqrt(mass * k_n), rel=1e-10)
        assert w[i + 3:i + 5] == ["damping", "mass_velocity"] and w[i + 5:i + 7] == ["tangential", "linear_history"]
        assert float(w[i + 7]) == pytest.approx(m.kt_ratio * k_n) and float(w[i + 8]) == m.etat_ratio
        assert float(w[i + 9]) == pytest.approx(p.friction) and w[i + 10] == "limit_damping"
        assert w[-1] == "contacts"
    assert "move NULL NULL v_zb" in " ".join(_line(cmds, "region base"))
    # the grain-pair variant (--lammps-pair granular): the walls' model with the same constants as above
    g = _line(X.lammps_setup(dict(sp, lammps_pair="granular")), "pair_coeff")
    assert g[3:4] + g[6:10] + g[13:] == ["hooke", "damping", "mass_velocity", "tangential", "linear_history",
                                         "limit_damping"]
    assert [float(v) for v in g[4:6] + g[10:13]] == pytest.approx([kn, gn, kt, m.etat_ratio, mu], rel=1e-12)
    f = sc.fill
    assert (sp["dt"], sp["check_every"], sp["sample_every"], sp["settle_ratio"], sp["settle_min_time"],
            sp["average_window"], sp["base_drop_speed"]) == (sc.time.dt, f.check_every, f.sample_every,
                                                               f.settle_ratio, f.settle_min_time,
                                                               f.average_window, f.base_drop_speed)
    assert sp["base_drop"] == pytest.approx(f.base_drop or 0.05 * d)


def test_spec_offsets_are_fillruns_draws():
    from taichi_silo.fill import batch_positions
    sp = X.protocol_spec("paper", 2, "as_poured")
    sc = X.load("paper", "as_poured")
    rng = np.random.default_rng(2 + 7919)          # FillRun's generator (protocol.py)
    assert sum(len(b) for b in sp["batches"]) == sc.grain_count
    for b in sp["batches"]:
        z_low = 0.1234
        ours = batch_positions(rng, sc.silo.diameter, sc.grains.diameter, len(b), z_low)
        assert np.allclose(np.asarray(b) + [0, 0, z_low], ours, rtol=0, atol=1e-14)
        p = np.asarray(b)
        gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p))
        assert gaps.min() >= sc.grains.diameter and np.hypot(p[:, 0], p[:, 1]).max() < 0.5 * sc.silo.diameter


@pytest.mark.skipif(not (X.LAMMPS_VENV / "bin" / "python").exists(), reason="LAMMPS not installed (.venv-lammps)")
def test_lammps_one_batch_weighs_its_grains(tmp_path):
    import json
    import subprocess
    # 300 grains (three lattice layers) settle in about 0.4 s; a monolayer bounces for over a second (e = 0.9)
    sp = X.protocol_spec("paper", 1, "as_poured", {"grains.count": 300, "fill.batch_count": 300})
    sp.update(settle_max_time=1.0, scene="t")
    (tmp_path / "t.json").write_text(json.dumps(sp))
    env = dict(os.environ, LD_LIBRARY_PATH=str(X.LAMMPS_VENV / "lib"))
    subprocess.run([str(X.LAMMPS_VENV / "bin" / "python"), X.__file__, "worker", "lammps", str(tmp_path / "t.json"),
                    str(tmp_path / "out.json")], env=env, check=True, timeout=300)
    lv = json.loads((tmp_path / "out.json").read_text())["levels"]
    assert len(lv) == 1 and lv[0]["m_a_kg"] == pytest.approx(lv[0]["m_t_kg"], rel=0.02)


def test_pooled_first_levels_join_the_seeds_and_refuse_another_protocol(tmp_path):
    """The report's pooled table: shorter fills' seeds join the main runs' first levels (mean and s.e. as a
    direct computation over the union of seeds), and a run of another protocol or a repeated seed is refused."""
    import json
    sys.path.insert(0, str(REPO / "benchmarks"))
    import crosscheck_report as R
    rng = np.random.default_rng(5)
    spec = dict(scene="paper", reading="as_poured", dt=1e-5, k_n=4160.0, k_t=1188.6, pairs={}, settle_ratio=1e-5,
                settle_min_time=0.05, check_every=200, sample_every=10, average_window=0.02, base_drop=2e-4,
                pour_height=0.02)
    vals = {}

    def write(folder, code, seed, nlev, **change):
        lv = [dict(level=i + 1, m_t_kg=0.07 * (i + 1), m_a_kg=float(0.07 * (i + 1) * rng.uniform(0.9, 1.0)),
                   settled=True, settle_time_s=0.3) for i in range(nlev)]
        vals.setdefault(code, []).append(lv[0]["m_a_kg"])
        d = folder / f"s{seed}_{code}.json"
        folder.mkdir(exist_ok=True)
        d.write_text(json.dumps(dict(code=code, levels=lv, spec=dict(spec, seed=seed, **change))))

    main, short = tmp_path / "main", tmp_path / "short"
    for s in range(1, 4):
        for code in ("ours", "lammps"):
            write(main, code, s, 3)
    for s in range(4, 9):
        for code in ("ours", "lammps"):
            write(short, code, s, 1)
    out = R.pooled(R.collect(main), [short])[("paper", "as_poured")]
    assert len(out["levels"]) == 1 and out["seeds"]["ours"] == list(range(1, 9))
    row = out["levels"][0]
    for code in ("ours", "lammps"):
        v = np.array(vals[code])
        assert row[code]["mean"] == pytest.approx(v.mean(), rel=1e-12)
        assert row[code]["se"] == pytest.approx(v.std(ddof=1) / math.sqrt(len(v)), rel=1e-12)
    assert row["z"] == pytest.approx((row["ours"]["mean"] - row["lammps"]["mean"])
                                     / math.hypot(row["ours"]["se"], row["lammps"]["se"]), rel=1e-12)
    other = tmp_path / "other"
    write(other, "ours", 9, 1, dt=5e-6)
    with pytest.raises(SystemExit, match="dt"):
        R.pooled(R.collect(main), [other])
    again = tmp_path / "again"
    write(again, "ours", 2, 1)
    with pytest.raises(SystemExit, match="seed already"):
        R.pooled(R.collect(main), [again])
    # a LAMMPS variant is set against the default runs of its own seeds, and a seed without one is refused
    var = tmp_path / "var"
    write(var, "lammps", 5, 1)
    v = R.variants(R.collect(main), [short], [var])
    assert len(v) == 1 and v[0]["default"][0] == pytest.approx(vals["lammps"][4], rel=1e-12)   # seed 5 of short
    write(var, "lammps", 12, 1)
    with pytest.raises(SystemExit, match=r"seeds \[12\] have no default"):
        R.variants(R.collect(main), [short], [var])
