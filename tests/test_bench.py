"""Tests of the bench: the symbolic DMPC model, the measurements, the quick profile on every
executor (identical results apart from timings), resuming, and the report."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import bench  # noqa: F401  (pins the BLAS threads)
from bench import cli, problems, summary
from bench.runner import comparable, read_run

casadi = pytest.importorskip("casadi")
dmpc = pytest.importorskip("dmpc")


# ---------------------------------------------------------------------- symbolic DMPC model
def _random_local_problem(rng, collision, Np=7):
    cfg = dmpc.ScenarioConfig()
    K = Np + 1
    ref = rng.normal(size=(K, 3))
    ref[:, 2] *= 4.0  # headings beyond +-pi exercise the wrapping
    nb = (0, 2)
    preds = rng.normal(size=(2, K, 3))
    offs = 0.3 * rng.normal(size=(2, K, 3))
    others = 0.8 * rng.normal(size=(3, K, 3))
    lp = dmpc.build_local_problem(
        1, np.array([0.3, -0.2, 2.5]), rng.normal(size=(Np, 3)), ref, Ts=0.1,
        weights=cfg.weights.matrices(), lower=cfg.bounds.lower, upper=cfg.bounds.upper,
        neighbours=nb, neighbour_predictions=preds, consensus_offsets=offs, others=others,
        other_robots=[0, 2, 3], d_safe=0.5, collision=collision, penalty_weight=1000.0,
        activation_margin=2.0)
    return lp


def test_fewer_slots_same_problem():
    """A template with only as many row slots as the problem needs gives the same values."""
    from bench.casadi_dmpc import LocalNLPTemplate, slots_needed

    rng = np.random.default_rng(11)
    lp = _random_local_problem(rng, "constraint")
    need = slots_needed(lp.collision_steps)
    assert 1 <= need <= 3
    full = LocalNLPTemplate(lp.horizon, lp.Ts, lp.weights, 2, 3, lp.d_safe, "constraint")
    small = LocalNLPTemplate(lp.horizon, lp.Ts, lp.weights, 2, need, lp.d_safe, "constraint")
    u = rng.uniform(-1.5, 1.5, size=lp.n)
    vals = []
    for tpl in (full, small):
        a = tpl.parameters(lp)
        F = tpl.functions()
        vals.append((float(F["obj"](u, a["p"])), F["cons"](u, a["p"]).full().ravel()[a["rows"]]))
    assert vals[0][0] == vals[1][0]
    np.testing.assert_array_equal(vals[0][1], vals[1][1])
    with pytest.raises(ValueError, match="slots"):
        LocalNLPTemplate(lp.horizon, lp.Ts, lp.weights, 2, need - 1, lp.d_safe,
                         "constraint").parameters(lp)


@pytest.mark.parametrize("collision", ["constraint", "penalty", "off"])
def test_casadi_model_matches_dmpc(collision):
    from bench.casadi_dmpc import LocalNLPTemplate

    rng = np.random.default_rng(7)
    for _trial in range(3):
        lp = _random_local_problem(rng, collision)
        assert collision == "off" or lp.collision_steps.size > 0
        tpl = LocalNLPTemplate(lp.horizon, lp.Ts, lp.weights, 2, 3, lp.d_safe, collision,
                               1000.0)
        F = tpl.functions()
        args = tpl.parameters(lp)
        for _ in range(4):
            # points inside and well outside the input box, near and far from the others
            u = rng.uniform(-3.0, 3.0, size=lp.n)
            f_np, g_np = lp.cost.fun(u), lp.cost.jac(u)
            f_ca = float(F["obj"](u, args["p"]))
            g_ca = F["obj_grad"](u, args["p"]).full().ravel()
            assert f_ca == pytest.approx(f_np, rel=1e-12)
            np.testing.assert_allclose(g_ca, g_np, rtol=1e-10, atol=1e-10 * np.abs(g_np).max())
            np.testing.assert_allclose(F["states"](u, args["p"]).full(), lp.predict(u),
                                       rtol=1e-12, atol=1e-12)
            if collision == "constraint":
                rows = args["rows"]  # dmpc's rows, in dmpc's order
                assert np.isfinite(args["lbg"]).sum() == rows.size == lp.collision_steps.size
                c_ca = F["cons"](u, args["p"]).full().ravel()[rows]
                J_ca = F["cons_jac"](u, args["p"]).full()[rows]
                np.testing.assert_allclose(c_ca, lp.collision.fun(u), rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(J_ca, lp.collision.jac(u), rtol=1e-10, atol=1e-10)


def test_gauss_newton_hess_lag_matches_dmpc():
    from bench.casadi_dmpc import LocalNLPTemplate

    rng = np.random.default_rng(3)
    lp = _random_local_problem(rng, "constraint")
    tpl = LocalNLPTemplate(lp.horizon, lp.Ts, lp.weights, 2, 3, lp.d_safe, "constraint", 1000.0)
    H = tpl.gauss_newton_hess_lag()
    args = tpl.parameters(lp)
    u = rng.uniform(-1.5, 1.5, size=lp.n)
    H_ca = H(u, args["p"], 1.0, np.zeros(tpl.m)).full()
    np.testing.assert_allclose(H_ca, lp.cost.hess_gn(u), rtol=1e-10, atol=1e-9)


# ---------------------------------------------------------------------- measurements
@pytest.mark.parametrize("name, hessian", [("sqpkit-daqp-an-bfgs-warm", "bfgs"),
                                           ("sqpkit-daqp-an-gn-warm", "gauss-newton"),
                                           ("sqpkit-daqp-an-exact-warm", "exact")])
def test_closed_loop_runs_the_configurations_hessian(name, hessian):
    import dmpc
    from bench.closed_loop import closed_loop_config
    from bench.solvers import all_specs

    cfg = closed_loop_config(all_specs()[name], dmpc.load_scenario("circle"))
    assert cfg.solver.hessian == hessian


def test_kkt_residual_and_violation_on_known_optimum():
    from sqpkit import testing

    nlp = problems.hs_nlp("hs071")
    x_star = np.array(testing.get("hs071").x_star)
    assert problems.violation(nlp, x_star) < 1e-7
    assert problems.kkt_residual(nlp, x_star) < 1e-6
    assert problems.kkt_residual(nlp, np.array([2.0, 3.0, 3.0, 2.0])) > 1e-2  # interior
    rel = problems.relative_error(float(nlp.fun(x_star)), nlp.f_star)
    assert problems.is_success(rel, problems.violation(nlp, x_star))
    assert not problems.is_success(problems.relative_error(nlp.fun(nlp.x0), nlp.f_star), 0.0)


def test_summary_helpers():
    assert summary.sgm([1.0, 1.0, 1.0], shift=0.0) == pytest.approx(1.0)
    assert summary.sgm([1.0, 100.0], shift=0.0) == pytest.approx(10.0)
    xs = [5, 10, 20, 40]
    assert summary.loglog_slope(xs, [3.0 * x ** 1.7 for x in xs]) == pytest.approx(1.7)
    recs = [{"set": "s", "problem": p, "solver": s, "success": ok, "t_total": t}
            for p, s, ok, t in [("a", "x", True, 1.0), ("a", "y", True, 2.0),
                                ("b", "x", False, 0.1), ("b", "y", True, 3.0)]]
    taus, rho = summary.performance_profile(recs, "s", ["x", "y"], lambda r: r["t_total"])
    assert rho["x"][0] == pytest.approx(0.5)  # best on a, failed on b
    assert rho["y"][0] == pytest.approx(0.5)  # best on b (the only one to solve it)
    assert rho["y"][-1] == pytest.approx(1.0)
    assert rho["x"][-1] == pytest.approx(0.5)


# ---------------------------------------------------------------------- quick profile
def _run(tmp: Path, *extra: str) -> Path:
    out = tmp / "runs"
    code = cli.main(["run", "--quick", "--out", str(out), "--no-progress", *extra])
    assert code == 0
    files = sorted(out.glob("*.jsonl"))
    assert len(files) == 1
    return files[0]


def _comparable_records(path: Path) -> list[dict]:
    return [comparable(r) for r in read_run(path)["records"]]


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """The quick profile run serially and on the process pool (2 workers)."""
    serial = _run(tmp_path_factory.mktemp("serial"), "--executor", "serial")
    process = _run(tmp_path_factory.mktemp("process"), "--executor", "process", "--jobs", "2")
    return serial, process


def test_quick_profile_identical_across_executors(quick_runs):
    serial, process = quick_runs
    a, b = _comparable_records(serial), _comparable_records(process)
    assert len(a) == len(b) > 0
    assert a == b


def test_quick_profile_records(quick_runs):
    serial, _ = quick_runs
    run = read_run(serial)
    header, records = run["header"], run["records"]
    env = header["environment"]
    assert env["packages"]["numpy"] and env["machine"]["cpu"]
    assert "commit" in env["git"]
    assert env["threads"]["env"]["OMP_NUM_THREADS"] == "1"
    assert run["footers"] and run["footers"][-1]["elapsed_s"] > 0
    assert all(it["worker"]["omp_threads"] == "1" for it in run["items"])
    sets = {r["set"] for r in records}
    assert sets == {"hs", "dmpc", "scaled", "closed-loop"}
    needed = {"status", "success", "f", "viol", "kkt", "nit", "nfev", "ngev", "t_total",
              "t_eval", "t_qp"}
    for r in records:
        if r["set"] != "closed-loop":
            assert needed <= set(r), r["key"]
            assert r["t_total"] > 0
            if r["family"] == "sqpkit":
                assert r["nqp"] >= 1 and r["t_qp"] is not None
    # the DMPC sequences are replayed in order, every step recorded
    steps = [r["step"] for r in records
             if r["key"] == "dmpc|dmpc-h5|slsqp-an" and r["group"] == "dmpc-h5-r1"]
    assert steps == list(range(6))
    assert {r["group"] for r in records if r["key"] == "dmpc|dmpc-h5|slsqp-an"} == {
        f"dmpc-h5-r{i}" for i in range(5)}
    # on these easy problems everyone succeeds with analytic gradients
    hs = [r for r in records if r["set"] == "hs" and r["solver"] in ("sqpkit-daqp-an-bfgs",
                                                                      "slsqp-an")]
    assert hs and all(r["success"] for r in hs)
    cl = [r for r in records if r["set"] == "closed-loop"]
    assert {r["solver"] for r in cl} == {"sqpkit-daqp-an-bfgs-warm", "slsqp-fd", "slsqp-an"}
    assert all(r["robot_steps"] == 50 and r["t_solve_p95"] >= r["t_solve_median"] for r in cl)


def test_report_from_quick_run(quick_runs, tmp_path):
    from bench.report import write_report

    serial, _ = quick_runs
    page = write_report(serial, tmp_path / "report")
    text = page.read_text()
    assert "## Hock-Schittkowski problems" in text
    assert "## DMPC closed loop, side by side" in text
    assert "## QP backends" in text
    assert "sqpkit >= SLSQP" in text
    assert "SLSQP, forward differences (paper)" in text
    figs = {p.name for p in (tmp_path / "report" / "figures").glob("*.png")}
    assert {"hs_profile_time.png", "hs_profile_evals.png", "scaling.png",
            "closed_loop.png"} <= figs
    for name in figs:
        assert f"figures/{name}" in text
    copy = tmp_path / "report" / "run.jsonl.gz"
    assert read_run(copy)["records"] == read_run(serial)["records"]


def test_resume_skips_done_items(tmp_path):
    args = ["--set", "hs", "--problems", "hs006,hs071,hs035", "--solvers",
            "slsqp-an,sqpkit-daqp-an-bfgs", "--executor", "serial"]
    path = _run(tmp_path, *args)
    full = _comparable_records(path)
    lines = path.read_text().splitlines()
    # cut the file after two items, the last one half written: an interrupted run
    item_lines = [i for i, line in enumerate(lines) if json.loads(line)["type"] == "item"]
    cut = lines[: item_lines[2]] + [lines[item_lines[2]][:40]]
    path.write_text("\n".join(cut) + "\n")
    assert len(read_run(path)["items"]) == 2
    assert cli.main(["run", "--quick", "--out", str(path.parent), "--no-progress", *args,
                     "--resume", str(path)]) == 0
    assert _comparable_records(path) == full


def test_dask_local_cluster_matches_serial(tmp_path):
    pytest.importorskip("distributed")
    args = ["--set", "hs,closed-loop", "--problems", "hs006,hs071", "--solvers",
            "slsqp-an,sqpkit-daqp-an-bfgs,sqpkit-daqp-an-bfgs-warm"]
    serial = _run(tmp_path / "s", *args, "--executor", "serial")
    dask_run = _run(tmp_path / "d", *args, "--executor", "dask", "--jobs", "2")
    a, b = _comparable_records(serial), _comparable_records(dask_run)
    assert len(a) == 6 and a == b  # 2 hs problems x 2 solvers + 2 closed loops
    assert read_run(dask_run)["header"]["executor"] == "dask"


def test_cli_list_and_bad_set(capsys):
    assert cli.main(["list", "--profile", "quick"]) == 0
    assert "sqpkit-daqp-an-bfgs" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["run", "--set", "nope"])


def test_every_record_value_is_json_plain(quick_runs):
    serial, _ = quick_runs
    for r in read_run(serial)["records"]:
        for k, v in r.items():
            assert not (isinstance(v, float) and not math.isfinite(v)), k


def test_compare_runs_both_trees_side_by_side(tmp_path):
    """`python -m bench compare` in a throw-away git repository holding this tree's packages: it
    makes and removes a worktree of HEAD, and both trees run the same closed loop."""
    import shutil
    import subprocess
    import sys

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    root = Path(__file__).resolve().parent.parent
    repo = tmp_path / "repo"
    for pkg in ("sqpkit", "dmpc", "bench"):
        shutil.copytree(root / pkg, repo / pkg, ignore=shutil.ignore_patterns(
            "results", "__pycache__", "*.pyc"))

    def git(*args):
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
                              cwd=repo, check=True, capture_output=True, text=True).stdout

    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "snapshot")
    out = tmp_path / "compare.md"
    subprocess.run([sys.executable, "-m", "bench", "compare", "HEAD", "--repeats", "1",
                    "--duration", "0.5", "--out", str(out)], cwd=repo, check=True,
                   capture_output=True)
    text = out.read_text()
    assert "| `HEAD` (" in text and "| checkout (" in text and "Before / after: **" in text
    assert "uncommitted" not in text  # the snapshot is clean (its output went elsewhere)
    assert "Same iterations, RMS and fallbacks in every run of both trees" in text
    assert "`python -m bench compare HEAD" in text
    assert git("worktree", "list").count("\n") == 1  # only the repository itself is left


# ---------------------------------------------------------------------- studies
def _present_studies():
    from bench.study import available

    return [name for name, ok in available().items() if ok]


@pytest.mark.parametrize("name", _present_studies())
def test_every_study_runs_in_quick_mode(name, tmp_path):
    """`python -m bench study NAME --quick`: a tiny run of every study present, each writing
    its markdown with the shared header and its raw records."""
    out = tmp_path / f"{name}.md"
    assert cli.main(["study", name, "--quick", "--out", str(out)]) == 0
    text = out.read_text()
    for field in ("**Command:** `python -m bench study " + name, "**Commit:**", "**Machine:**",
                  "**Load:**", "**Versions:**", "threads pinned to 1"):
        assert field in text, field
    assert text.count("\n|") >= 3  # a table with a header, a rule and at least one row
    assert json.loads(out.with_suffix(".json").read_text())


def test_targets_quick_study_holds_every_family_on_both_formulations(tmp_path):
    out = tmp_path / "targets.md"
    assert cli.main(["study", "targets", "--quick", "--out", str(out)]) == 0
    text = out.read_text()
    assert "`--collision constraint`" in text and "`--collision penalty`" in text
    runs = json.loads(out.with_suffix(".json").read_text())
    assert len(runs) == 2 * 6
    by = {k: v[0] for k, v in runs.items()}
    from bench.study_targets import BASE, BATCHED

    ref = by[f"constraint: {BASE[0][0]}"]  # sqpkit per robot (solver.batch = false)
    # the batched sqpkit (solver.batch) runs on both formulations, every robot's part accounted
    for form in ("constraint", "penalty"):
        assert by[f"{form}: {BATCHED[0]}"]["batch_solved_again"] is not None
    assert ref["batch_solved_again"] is None
    tuned = by["constraint: sqpmethod, Gauss-Newton, daqp, tuned"]
    old = by["constraint: sqpmethod, previous bench set-up (qrqp, tol 1e-8, all row slots)"]
    # the tuned CasADi structure holds fewer rows than one slot per other robot and step ...
    assert tuned["solver_rows_mean"] < old["solver_rows_mean"] == 4 * 10 * 4 / 5
    # ... at least the rows dmpc keeps, and it solves the same problems to the same closed loop
    assert tuned["solver_rows_mean"] >= tuned["rows_mean"]
    for r in by.values():
        assert r["failures"] == 0
        assert r["formation_rms"] == pytest.approx(ref["formation_rms"], rel=1e-2)
    assert (tmp_path / "figures" / "targets.png").stat().st_size > 0


def test_jit_sqpmethod_matches_the_interpreted_one():
    """The JIT-compiled sqpmethod (gcc -O3) solves a local problem to the same point."""
    import shutil

    from bench.casadi_dmpc import slots_needed
    from bench.closed_loop import CasadiLocalSolver
    from bench.solvers import SolverSpec

    if shutil.which("gcc") is None:
        pytest.skip("no C compiler for CasADi's just-in-time compilation")
    # a follower's problem of the default scenario at a short horizon (compiling the
    # Gauss-Newton Hessian with -O3 is the slow part), its collision rows kept
    sim = dmpc.Simulation(dmpc.load_scenario("circle", horizon=4, duration=0.3,
                                             **{"controller.activation_margin": 5.0}))
    sim.run()
    lp = sim.controllers[3].last_problem
    need = slots_needed(lp.collision_steps)
    assert need >= 1
    structure = {"horizon": lp.horizon, "Ts": lp.Ts, "weights": lp.weights,
                 "n_neighbours": len(lp.neighbours), "d_safe": lp.d_safe}
    xs = []
    for jit in (False, True):
        spec = SolverSpec(f"sqpmethod-daqp-an-gn-warm-tuned{'-jit' * jit}", "sqpmethod",
                          "analytic", "gn", "daqp", warm=True, tuned=True, jit=jit)
        # candidates: as many as the rows of one step need (fewer structures to compile)
        solver = CasadiLocalSolver(spec, tuple(range(need)), "constraint", 1000.0, 100,
                                   structure)
        res = solver.solve(lp)
        assert res.success, res.status
        assert solver.rows_used == [need * lp.horizon]
        xs.append(res.x)
    np.testing.assert_allclose(xs[1], xs[0], rtol=1e-9, atol=1e-10)


def test_study_registry_takes_a_new_module_with_one_line(tmp_path, monkeypatch, capsys):
    import sys

    from bench import study

    (tmp_path / "fake_study_mod.py").write_text(
        "CALLS = []\n"
        "def main(argv=None):\n"
        "    CALLS.append(list(argv))\n"
        "    return 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(study.STUDIES, "fake", "fake_study_mod")  # the one line
    assert cli.main(["study", "fake", "--quick", "--rounds", "2"]) == 0
    assert sys.modules["fake_study_mod"].CALLS == [["--quick", "--rounds", "2"]]
    assert cli.main(["study", "list"]) == 0
    assert "fake" in capsys.readouterr().out
    assert cli.main(["study", "nope"]) == 2
    assert "unknown study 'nope'" in capsys.readouterr().err
    monkeypatch.setitem(study.STUDIES, "absent", "bench.study_absent_module")
    assert cli.main(["study", "absent"]) == 2
    assert "not in this tree" in capsys.readouterr().err


def test_study_rejects_bad_rounds(capsys):
    with pytest.raises(SystemExit) as err:
        cli.main(["study", "realtime", "--rounds", "0"])
    assert err.value.code == 2
    assert "--rounds must be >= 1" in capsys.readouterr().err


_NO_CASADI = "import sys; sys.modules['casadi'] = None; "


def test_a_run_asking_for_a_missing_peer_stops_before_any_work(tmp_path):
    argv = ["run", "--quick", "--solvers", "ipopt-*", "--out", str(tmp_path)]
    code = _NO_CASADI + f"from bench.cli import main; sys.exit(main({argv!r}))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "needs CasADi" in r.stderr and "sqpkit[bench]" in r.stderr
    assert not any(tmp_path.iterdir())  # nothing was run or written


def test_without_casadi_the_peers_are_said_to_be_absent():
    code = (_NO_CASADI + "from bench.solvers import check_peers, external_specs; "
            "print(check_peers(None)); print([s.family for s in external_specs()])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    note, families = r.stdout.strip().splitlines()
    assert "CasADi is not installed" in note and "no comparison with them" in note
    assert "ipopt" not in families and "sqpmethod" not in families


def test_a_study_header_names_the_commit_it_started_at():
    """The commit in a result file is the one the study started from (a long study whose
    checkout moves on while it runs still names the code it ran)."""
    from bench import study

    clock = study.Clock()
    clock.git = {"commit": "0123456789abcdef" * 2 + "01234567", "dirty": False, "changed": []}
    lines = study.header("t", "x", [], clock.stop())
    assert "* **Commit:** `0123456789ab`" in lines
