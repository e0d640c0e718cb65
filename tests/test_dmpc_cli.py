"""The ``dmpc`` command line and the files it writes; the figures; import hygiene."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dmpc
from dmpc.cli import main
from dmpc.metrics import METRIC_KEYS

pytest.importorskip("sqpkit")
ROOT = Path(__file__).resolve().parents[1]


def test_run_all_writes_one_folder_per_scenario(tmp_path, capsys):
    rc = main(["run", "--scenario", "all", "--duration", "1.0", "--out", str(tmp_path),
               "--no-progress", "--seed", "3"])
    assert rc == 0
    for name in ("sine", "circle"):
        d = tmp_path / name
        m = json.loads((d / "metrics.json").read_text())
        assert set(METRIC_KEYS) <= set(m) and m["scenario"] == name and m["seed"] == 3
        assert m["steps"] == 10
        for f in ("trajectories.png", "formation_error.png", "distances.png", "inputs.png",
                  "solver.png", "log.csv", "log.npz", "config.json"):
            assert (d / f).stat().st_size > 0, f
        log = np.load(d / "log.npz")
        assert log["states"].shape == (11, 5, 3) and log["status"].shape == (10, 5)
        header = (d / "log.csv").read_text().splitlines()[0].split(",")
        assert header[:2] == ["time_s", "robot"] and "solve_time_ms" in header
        assert len((d / "log.csv").read_text().splitlines()) == 1 + 10 * 5
    assert set(json.loads((tmp_path / "summary.json").read_text())) == {"sine", "circle"}
    out = capsys.readouterr().out
    assert "sine:" in out and "circle:" in out


def test_run_options_and_gif(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\nexchange = 'gauss-seidel'\n")
    rc = main(["run", "--scenario", "circle", "--duration", "0.5", "--horizon", "6",
               "--hessian", "gauss-newton", "--gradient", "analytic", "--qp-solver", "daqp",
               "--no-noise", "--config", str(cfg), "--out", str(tmp_path), "--no-progress",
               "--gif"])
    assert rc == 0
    m = json.loads((tmp_path / "circle" / "metrics.json").read_text())
    assert m["horizon"] == 6 and m["hessian"] == "gauss-newton" and not m["noise"]
    assert m["exchange"] == "gauss-seidel" and m["qp_solver"] == "daqp"
    assert (tmp_path / "circle" / "animation.gif").read_bytes()[:3] == b"GIF"


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--scenario", "square"], "scenario='square' is unknown"),
        (["--horizon", "-2"], "horizon must be >= 1"),
        (["--hessian", "exact-ish"], "solver.hessian='exact-ish' is not valid"),
        (["--qp-solver", "nosuchqp"], "qp_solver='nosuchqp'"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys, argv, match):
    rc = main(["run", "--out", str(tmp_path), "--no-progress", "--duration", "0.2", *argv])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("dmpc: error:") and match in err
    assert not any(tmp_path.iterdir())


def test_bad_config_file(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text("[bounds]\nvx = [1.0, -1.0]\n")
    assert main(["run", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "bounds.vx: lo=1.0 > hi=-1.0" in capsys.readouterr().err


def test_show_prints_the_configuration(capsys):
    assert main(["show", "--scenario", "sine", "--horizon", "12"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["horizon"] == 12 and cfg["reference"]["kind"] == "sine"


def test_python_dash_m(tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "dmpc", "run", "--scenario", "sine", "--duration",
                        "0.3", "--out", str(tmp_path), "--no-progress", "--no-plots"],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "sine" / "metrics.json").exists()


def test_core_never_imports_matplotlib():
    code = ("import sys, dmpc; r = dmpc.run(dmpc.load_scenario('circle', duration=0.3)); "
            "r.metrics; r.log_arrays(); assert 'matplotlib' not in sys.modules, 'matplotlib!'")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert p.returncode == 0, p.stderr


def test_plot_functions_return_figures():
    r = dmpc.run(dmpc.load_scenario("sine", duration=1.0, **{"noise.enabled": False}))
    from dmpc import plots

    for name in plots.FIGURES:
        fig = getattr(plots, f"plot_{name}")(r)
        assert fig.axes, name
    ax = plots.plot_trajectories(r).axes[0]
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    assert ax.get_aspect() == 1.0
    assert ax.get_legend() is not None
