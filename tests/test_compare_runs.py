"""benchmarks/compare_runs.py: two sets of run folders compared seed by seed.  Checked on run folders written here
with known values against the statistics written out by hand (the seed means, their standard errors, the
difference's combined standard error); pure Python, no kernels."""
import importlib.util
import json
import math
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("compare_runs", REPO / "benchmarks" / "compare_runs.py")
C = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(C)


def _run(folder: Path, seed: int, m_a: list, m_sat: float, steps: int, closed: int = 0):
    folder.mkdir(parents=True)
    (folder / "spec.json").write_text(json.dumps({"seed": seed}))
    (folder / "summary.json").write_text(json.dumps({"fit": {"m_sat": m_sat}, "steps": steps, "unsettled_levels": [],
                                                     "protocol": {"fall_steps_in_closed_form": closed}}))
    rows = ["level,m_a_kg"] + [f"{k + 1},{v!r}" for k, v in enumerate(m_a)]
    (folder / "levels.csv").write_text("\n".join(rows) + "\n")


def _sd(v):
    m = sum(v) / len(v)
    return math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))


def test_difference_and_its_standard_error(tmp_path):
    ref_last, new_last = [0.40, 0.42, 0.44], [0.38, 0.41, 0.41]
    for s in range(3):
        _run(tmp_path / f"ref_s{s}", s, [0.1, 0.2, ref_last[s]], 0.70 + 0.01 * s, 1000)
        _run(tmp_path / f"new_s{s}", s, [0.1, 0.2, new_last[s]], 0.68 + 0.02 * s, 600, closed=150)
    _run(tmp_path / "new_s9", 9, [0.1, 0.2, 9.0], 9.0, 1)        # a seed only one set has: left out
    c = C.compare(C.load(str(tmp_path / "ref_s*")), C.load(str(tmp_path / "new_s*")))
    assert c["seeds"] == [0, 1, 2]
    rm, nm = sum(ref_last) / 3, sum(new_last) / 3
    se = math.hypot(_sd(ref_last) / math.sqrt(3), _sd(new_last) / math.sqrt(3))
    q = c["m_a_last"]
    assert q["diff"] == pytest.approx((nm - rm) / rm, rel=1e-12)
    assert q["diff_se"] == pytest.approx(se / rm, rel=1e-12)
    assert q["z"] == pytest.approx((nm - rm) / se, rel=1e-12)
    assert q["ref_spread"] == pytest.approx(_sd(ref_last) / rm, rel=1e-12)
    assert c["m_sat"]["diff"] == pytest.approx((0.70 - 0.71) / 0.71, rel=1e-12)
    # the first two levels agree exactly, so the rms over the curve is the last level's difference / sqrt(3)
    assert c["m_a_rms"] == pytest.approx(abs(nm - rm) / rm / math.sqrt(3), rel=1e-12)
    assert c["steps_new"] / c["steps_ref"] == pytest.approx(0.6)
    assert c["steps_closed_form_new"] == [150, 150, 150]
    assert "z -" in C.report(c)


def test_too_few_common_seeds(tmp_path):
    _run(tmp_path / "a_s0", 0, [0.1], 0.5, 10)
    _run(tmp_path / "b_s1", 1, [0.1], 0.5, 10)
    with pytest.raises(SystemExit, match="0 seed"):
        C.compare(C.load(str(tmp_path / "a_s*")), C.load(str(tmp_path / "b_s*")))
