"""The fleet over Zenoh on the loopback interface: one process per robot plus the recorder.

Kept small (short horizons, a few dozen steps); every test ends every process it started.
Needs the ``zenoh`` extra, which the ``test`` extra pulls.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest
import zenoh  # noqa: F401  - the zenoh extra is part of the test extra: fail, never skip

import dmpc
from dmpc.fleet import free_port, run_fleet
from dmpc.impairments import Impairments
from dmpc.transport import messages as wire
from dmpc.transport.base import CommsOptions
from dmpc.transport.zenoh_transport import ZenohSession, key


def _sha(res) -> str:
    return hashlib.sha256(res.states.tobytes() + res.inputs.tobytes()).hexdigest()


def _gone(pids, timeout=10.0) -> bool:
    end = time.time() + timeout
    while time.time() < end:
        if not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE
                   for p in pids):
            return True
        time.sleep(0.1)
    return False


@pytest.fixture(scope="module")
def cfg():
    return dmpc.load_scenario("circle", duration=2.0, horizon=6)


def test_lockstep_equals_in_process_and_survives_garbage(cfg, tmp_path):
    """Lockstep over Zenoh = the in-process run bit for bit, with malformed messages injected
    on the prediction topic during the run (dropped and counted, never a crash)."""
    port = free_port()
    run_id = "garbage"
    procs: list = []
    recs: list = []
    stop = threading.Event()

    def inject() -> None:
        while not recs:
            time.sleep(0.05)
        s = ZenohSession("client", connect=[f"tcp/127.0.0.1:{port}"])
        good = wire.prediction(1, 0, time.time(), np.zeros(3), np.zeros((cfg.horizon + 1, 3)))
        bad = [b"", b"hello", b"XXXX" + good[4:], good[:4] + b"\x09\x00" + good[6:], good[:-8],
               wire.prediction(1, 0, time.time(), np.zeros(3), np.zeros((3, 3))),
               good[:32] + np.array([np.nan] * (len(good[32:]) // 8)).tobytes()]
        try:
            while not stop.is_set():
                for b in bad:
                    s.put(key(run_id, "pred", 1), b)
                time.sleep(0.02)
        finally:
            s.close()

    t = threading.Thread(target=inject, daemon=True)
    t.start()
    try:
        res = run_fleet(cfg, tmp_path / "z", CommsOptions(), Impairments(),
                        listen=f"tcp/127.0.0.1:{port}", plots=False, procs_out=procs,
                        recorder_out=recs, run_id=run_id)
    finally:
        stop.set()
        t.join(5)
    # (each robot process solves its own problem: the in-process run of one solve per robot)
    ref = dmpc.run(cfg.replace(**{"solver.batch": False}))
    assert _sha(res) == _sha(ref)
    assert np.array_equal(res.applied_inputs, ref.applied_inputs)
    c = res.metrics["comms"]
    assert c["robot_steps_missing"] == 0 and c["lost"] == []
    dropped = c["dropped_messages"]["recorder"]
    assert {"short", "magic", "version", "size", "non-finite"} <= set(dropped)
    assert c["dropped_messages"]["robots"] > 0
    assert all(p.returncode == 0 for p in procs)
    assert (tmp_path / "z" / "metrics.json").exists() and (tmp_path / "z" / "log.npz").exists()
    assert _gone([p.pid for p in procs])


def test_impaired_lockstep_equals_impaired_in_process(cfg):
    imp = Impairments(delay=0.1, jitter=0.15, loss=0.3, link_down=("1:3:0.5:1.0",))
    procs: list = []
    res = run_fleet(cfg, None, CommsOptions(), imp, procs_out=procs)
    ref = dmpc.run(cfg.replace(**{"solver.batch": False}), impairments=imp)
    assert _sha(res) == _sha(ref)
    assert np.array_equal(res.message_age, ref.message_age, equal_nan=True)
    stale = ref.metrics["comms"]["stale_uses"]
    assert stale > 0 and res.metrics["comms"]["stale_uses"] == stale
    assert _gone([p.pid for p in procs])


def test_killed_robot_is_lost_avoided_and_rejoins(tmp_path):
    """Real time: robot 5 is killed; the others go on and keep away from it; the recorder
    reports it lost; the same command started again rejoins."""
    cfg = dmpc.load_scenario("circle", duration=9.0, horizon=6)
    procs: list = []
    recs: list = []
    events: dict = {}

    def fault() -> None:
        while not recs or len(procs) < 5:
            time.sleep(0.05)
        rec = recs[0]
        while rec.last_step[4] < 10:
            time.sleep(0.02)
        victim = procs[4]
        victim.send_signal(signal.SIGKILL)
        events["killed_after"] = int(rec.last_step[4])
        while 4 not in rec.lost:
            time.sleep(0.05)
        events["restarted_at"] = int(rec.max_pred_step)
        procs.append(subprocess.Popen(victim.args, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL))

    t = threading.Thread(target=fault, daemon=True)
    t.start()
    res = run_fleet(cfg, tmp_path / "k", CommsOptions(mode="real-time", lost_timeout=0.8),
                    Impairments(), plots=False, procs_out=procs, recorder_out=recs)
    t.join(5)
    c = res.metrics["comms"]
    assert "restarted_at" in events, "robot 5 was never reported lost"
    ev = [e for e in c["lost"] if e["robot"] == 5]
    assert ev and ev[0]["lost_at_step"] >= events["killed_after"] + 1
    assert ev[0]["rejoined_at_step"] > ev[0]["lost_at_step"]
    k_lost, k_back = ev[0]["lost_at_step"], ev[0]["rejoined_at_step"]
    assert np.all(res.status[k_lost:k_back - 1, 4] == "LOST")
    assert np.all(res.status[:, :4] != "LOST")      # the others never stopped
    assert np.any(res.status[k_back:, 4] != "LOST")  # and robot 5 ran again
    assert res.metrics["min_distance"] >= cfg.d_safe
    assert _gone([p.pid for p in procs])


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_on_dmpc_run_leaves_no_process(tmp_path, sig):
    cmd = [sys.executable, "-m", "dmpc", "run", "--scenario", "circle", "--duration", "60",
           "--transport", "zenoh", "--mode", "real-time", "--no-plots", "--no-progress",
           "--out", str(tmp_path)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    me = psutil.Process(p.pid)
    try:
        end = time.time() + 60
        kids: list = []
        while time.time() < end:  # until the five robots run
            kids = [k for k in me.children(recursive=True) if "robot" in " ".join(k.cmdline())]
            if len(kids) == 5:
                break
            time.sleep(0.1)
        assert len(kids) == 5
        time.sleep(1.0)
        p.send_signal(sig)
        rc = p.wait(30)
        assert rc == 128 + sig
        assert _gone([k.pid for k in kids])
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def test_robot_cli_errors(tmp_path):
    from dmpc.cli import main

    assert main(["robot", "--id", "9", "--connect", "tcp/127.0.0.1:1"]) == 2
    assert main(["run", "--scenario", "circle", "--transport", "zenoh", "--exchange",
                 "gauss-seidel", "--out", str(tmp_path)]) == 2


def test_recorder_refuses_a_robot_with_another_configuration(cfg, tmp_path):
    port = free_port()
    errors: list = []

    def recorder() -> None:
        try:
            run_fleet(cfg, tmp_path / "m", CommsOptions(), Impairments(),
                      listen=f"tcp/127.0.0.1:{port}", spawn=False, start_timeout=60)
        except dmpc.ConfigError as exc:
            errors.append(str(exc))

    t = threading.Thread(target=recorder, daemon=True)
    t.start()
    robot = subprocess.Popen(
        [sys.executable, "-m", "dmpc", "robot", "--id", "1", "--scenario", "circle",
         "--duration", "2", "--horizon", "7", "--connect", f"tcp/127.0.0.1:{port}",
         "--start-timeout", "20"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        t.join(60)
        assert errors and "robot 1 runs another configuration" in errors[0]
    finally:
        robot.terminate()
        robot.wait(10)
    assert _gone([robot.pid])


def test_robot_without_recorder_exits_with_3(capsys):
    from dmpc.cli import main

    port = free_port()
    assert main(["robot", "--id", "2", "--scenario", "circle", "--connect",
                 f"tcp/127.0.0.1:{port}", "--start-timeout", "0.5"]) == 3
    assert "cannot connect" in capsys.readouterr().err


def test_study_script_writes_table_figure_and_environment(tmp_path):
    import json
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from bench.study_comms import main

    out = tmp_path / "comms.md"
    assert main(["--delays", "0,2", "--losses", "0,0.5", "--rounds", "1", "--duration", "1",
                 "--no-no-noise-grid", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| 2 |" in text and "loss 50%" in text and "missed deadlines" in text
    assert out.with_suffix(".png").stat().st_size > 1000
    data = json.loads(out.with_suffix(".json").read_text())
    assert data["environment"]["packages"]["eclipse-zenoh"]
    assert data["cost"]["equal"] == [True]
    assert {r["delay_steps"] for r in data["grid"]} == {0, 2}


def test_killed_robot_in_lockstep_the_others_finish(tmp_path):
    cfg = dmpc.load_scenario("circle", duration=12.0, horizon=6)  # (long enough that the
    # kill at step 5 always lands before the end, however fast the machine)
    procs: list = []
    recs: list = []
    killed: dict = {}

    def fault() -> None:
        while not recs or len(procs) < 5:
            time.sleep(0.01)
        while recs[0].last_step[3] < 5:
            time.sleep(0.005)
        procs[3].send_signal(signal.SIGKILL)
        killed["after"] = int(recs[0].last_step[3])

    t = threading.Thread(target=fault, daemon=True)
    t.start()
    res = run_fleet(cfg, None, CommsOptions(lost_timeout=0.5), Impairments(), procs_out=procs,
                    recorder_out=recs)
    t.join(5)
    c = res.metrics["comms"]
    assert [e["robot"] for e in c["lost"]] == [4]
    k = c["lost"][0]["lost_at_step"]
    assert k >= killed["after"] + 1 and "rejoined_at_step" not in c["lost"][0]
    assert np.all(res.status[k:, 3] == "LOST") and np.all(res.status[:, [0, 1, 2, 4]] != "LOST")
    assert np.all(res.states[k + 1:, 3] == res.states[k, 3])   # a stopped robot
    assert res.metrics["min_distance"] >= cfg.d_safe
    assert [p.returncode for i, p in enumerate(procs) if i != 3] == [0, 0, 0, 0]
