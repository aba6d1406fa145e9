"""The cross-check report's verdicts, Richardson reference and number formatting (issue 15)."""

from __future__ import annotations

import numpy as np
import pytest

from loopgel.compare.report import STEP2_TOL, STEP3_TOL, _fixed_clim, fmt, richardson, verdicts


@pytest.mark.parametrize("p", [1.0, 2.0, 3.5])
def test_richardson_recovers_limit_and_order(p):
    ks = [1, 2, 3]
    vals = [2.0 + 0.5 * k**-p for k in ks]
    r = richardson(ks, vals)
    assert r["order"] == pytest.approx(p, rel=1e-8)
    assert r["value"] == pytest.approx(2.0, rel=1e-10)
    assert r["finest_rel_error"] == pytest.approx(0.25 * 3**-p, rel=1e-8)


def test_richardson_refuses_a_sequence_that_does_not_converge():
    assert richardson([1, 2, 3], [1.0, 1.1, 1.3]) is None  # differences grow
    assert richardson([1, 2, 3], [1.0, 1.1, 1.0]) is None  # oscillates


def _res(rms2: float, dz: list[float], dza: float) -> dict:
    return {"step2_gauss_vs_fem_q1": {"rms_rel": rms2}, "step2_every_increment": {"max_rms_rel": rms2},
            "step3_average_vs_fem_refined": [{"degree": 1, "refine": k, "delta_z_b": d, "delta_z_a": dza}
                                             for k, d in zip((1, 2, 3), dz)]}


def test_verdicts_pass_and_fail_against_the_stated_tolerances():
    good = verdicts(_res(0.1 * STEP2_TOL, [2.5, 2.125, 2.0556], 2.2))
    assert good["step2"]["verdict"] == "PASS" and good["step3"]["verdict"] == "FAIL"  # finest k 2.7 % off
    assert good["step3"]["glsm_gap_rel"] == pytest.approx(0.1, rel=1e-3)
    conv = [2.0 + 0.5 * k**-4 for k in (1, 2, 3)]
    v = verdicts(_res(10 * STEP2_TOL, conv, 2.2))
    assert v["step2"]["verdict"] == "FAIL" and v["step3"]["verdict"] == "PASS"
    assert v["step3"]["value"] < STEP3_TOL and v["step3"]["delta_z_converged"] == pytest.approx(2.0, rel=1e-9)
    assert "step1" not in v


def test_step3_judges_the_q2_rung_against_the_q1_limit():
    """The default ladder (Q1 k = 1, 2; Q2 k = 1): Q1's Richardson limit with the order 2 assumed, and
    the finest rung, Q2 k = 1, judged against it."""
    res = _res(0.1 * STEP2_TOL, [5.97, 6.24], 6.97)
    res["step3_average_vs_fem_refined"] = res["step3_average_vs_fem_refined"][:2]
    limit = 6.24 + (6.24 - 5.97) / 3  # p = 2: v_inf = v2 + (v2 - v1) / (2^2 - 1)
    for dz2, verdict in ((limit * (1 + 0.5 * STEP3_TOL), "PASS"), (limit * (1 - 2 * STEP3_TOL), "FAIL")):
        r = dict(res, step3_average_vs_fem_refined=[*res["step3_average_vs_fem_refined"],
                                                    {"degree": 2, "refine": 1, "delta_z_b": dz2, "delta_z_a": 6.97}])
        v = verdicts(r)["step3"]
        assert v["reference"] == "Q2 k=1" and v["order_assumed"] is True and v["verdict"] == verdict
        assert v["delta_z_converged"] == pytest.approx(limit, rel=1e-12)
        assert v["value"] == pytest.approx(abs(dz2 - limit) / limit, rel=1e-9)
    assert verdicts(res)["step3"]["reference"] == "Q1 k=2"  # without Q2: Q1's finest, 1.4 % off the limit
    assert verdicts(res)["step3"]["verdict"] == "FAIL"


def test_numbers_are_formatted_for_people():
    assert fmt(15.950999999996599) == "15.95"
    assert fmt(3) == "3" and fmt(np.int64(7)) == "7" and fmt(None) == "–"
    assert fmt(1.234e-9) == "1.234e-09" and fmt(0.0) == "0" and fmt(1e-12) == "1e-12"


def test_uniform_field_gets_a_fixed_colour_range():
    lo, hi = _fixed_clim(0.0413, 0.0413 + 1e-12)
    assert hi - lo == pytest.approx(0.1 * 0.0413) and lo < 0.0413 < hi
    assert _fixed_clim(0.04, 0.08) == (0.04, 0.08)


@pytest.mark.parametrize("argv, ladder", [([], ((1, 2), (1,))), (["--full"], ((1, 2, 3), (1,)))])
def test_compare_ladder_default_and_full(monkeypatch, tmp_path, argv, ladder):
    """`loopgel compare` runs the default ladder (fits `make demo`); `--full` adds Q1 k = 3."""
    import loopgel.compare.report as rep
    from loopgel.cli.main import main

    seen = []

    class Stop(BaseException):  # not an Exception: the command line's last-resort handler lets it pass
        pass

    def fake(scene, ks, q2_ks, **kw):
        seen.append((tuple(ks), tuple(q2_ks)))
        raise Stop

    monkeypatch.setattr(rep, "run_ladder", fake)
    with pytest.raises(Stop):
        main(["compare", "--out", str(tmp_path), *argv])
    assert seen == [ladder] and (rep.LADDER_Q1, rep.LADDER_Q2) == ((1, 2), (1,))
