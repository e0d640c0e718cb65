"""bench/study_large.py: the large-scale study, registered as ``python -m bench study large``,
runs end to end on tiny instances (the shared parser, header, rounds and writer)."""

import json

import pytest

pytest.importorskip("casadi")
study = pytest.importorskip("bench.study_large")


def test_registered_with_the_shared_study_helpers():
    from bench import study as shared

    assert shared.STUDIES["large"] == "bench.study_large"
    assert shared.available()["large"]
    opts = {a.dest for a in study.build_parser()._actions}
    assert {"rounds", "quick", "out"} <= opts


def test_tiny_study_writes_tables_figure_and_runs(tmp_path):
    out = tmp_path / "large.md"
    assert study.main(["--problems", "steering,dmpc", "--sizes", "6", "--peers",
                       "ipopt,sqpkit,slsqp", "--rounds", "1", "--slsqp-max-n", "20",
                       "--out", str(out)]) == 0
    md = out.read_text()
    data = json.loads((tmp_path / "large.json").read_text())
    assert (tmp_path / "large.png").stat().st_size > 0
    runs = {(r["name"], r["peer"]): r for r in data["runs"]}
    for name in ("steering", "dmpc"):
        for peer in ("ipopt", "sqpkit"):
            r = runs[(name, peer)]
            assert r["success"], r
            ref = data["refs"][f"{name}:6"]["ipopt"]
            assert r["fun"] == pytest.approx(ref, rel=1e-6)
            assert r["time"] > 0 and r["nit"] >= 1 and r["peak_mb"] is not None
    assert runs[("steering", "sqpkit")]["qp"]  # the sparse path's backend is recorded
    assert runs[("steering", "slsqp")]["skipped"] == "n > 20"  # n = 36
    assert "| 6 | 36 | 31 |" in md and "skipped: n > 20" in md
    assert "## Fitted slopes" in md
    assert "* **Command:** `python -m bench study large" in md and "**Tolerances:**" in md


def test_slope_fit_and_bad_arguments():
    assert study._fit([(10, 1.0), (100, 10.0), (1000, 100.0)]) == pytest.approx(1.0)
    assert study._fit([(10, 1.0)]) is None
    with pytest.raises(SystemExit):
        study.main(["--peers", "knitro"])
    with pytest.raises(SystemExit):
        study.main(["--problems", "chian"])
    with pytest.raises(SystemExit):
        study.main(["--rounds", "0"])
