"""The transport seam without a network: wire format, impairment model, mailbox, stale rule, and
the in-process simulation with impairments."""

from __future__ import annotations

import hashlib
import struct

import numpy as np
import pytest

import dmpc
from dmpc.errors import ConfigError
from dmpc.impairments import ImpairmentModel, Impairments, LinkDown
from dmpc.transport import messages as wire
from dmpc.transport.base import CommsOptions, Mailbox, exchange_data, shift_prediction


def _sha(res) -> str:
    return hashlib.sha256(res.states.tobytes() + res.inputs.tobytes()).hexdigest()


@pytest.fixture(scope="module")
def short_cfg():
    return dmpc.load_scenario("circle", duration=3.0, horizon=6)


@pytest.fixture(scope="module")
def default_short(short_cfg):
    return dmpc.run(short_cfg)


# ---------------------------------------------------------------------------- wire format
def test_prediction_roundtrip_is_exact():
    rng = np.random.default_rng(1)
    x, traj = rng.normal(size=3), rng.normal(size=(11, 3))
    buf = wire.prediction(3, 42, 1234.5, x, traj, fallback=True)
    assert len(buf) == wire.HEADER_SIZE + 8 * (3 + 33)
    m = wire.decode(buf, n_robots=5, rows=11)
    assert (m.kind, m.robot, m.step, m.send_time, m.flags) == (wire.PREDICTION, 3, 42, 1234.5, 1)
    assert np.array_equal(m.state, x) and np.array_equal(m.trajectory, traj)


def _bad(buf: bytes, reason: str, **kw):
    with pytest.raises(wire.MessageError) as e:
        wire.decode(buf, **kw)
    assert e.value.reason == reason


def test_malformed_messages_are_rejected_with_a_reason():
    good = wire.prediction(1, 0, 1.0, np.zeros(3), np.zeros((4, 3)))
    _bad(good[:10], "short")
    _bad(b"", "short")
    _bad(b"XXXX" + good[4:], "magic")
    _bad(good[:4] + struct.pack("<H", wire.VERSION + 1) + good[6:], "version")
    _bad(good[:6] + struct.pack("<H", 99) + good[8:], "kind")
    _bad(good[:-8], "size")
    _bad(good + b"\0" * 8, "size")
    _bad(good, "size", rows=11)          # wrong horizon
    _bad(good, "size", n_robots=1)       # robot id out of range
    nan = bytearray(good)
    nan[wire.HEADER_SIZE:wire.HEADER_SIZE + 8] = struct.pack("<d", float("nan"))
    _bad(bytes(nan), "non-finite")
    inf_time = good[:24] + struct.pack("<d", float("inf")) + good[32:]
    _bad(inf_time, "non-finite")
    assert wire.decode(good, n_robots=5, rows=4).robot == 1


def test_report_allows_nan_ages_only():
    vals = {f: 0.0 for f in wire.REPORT_FIELDS}
    ages = np.array([np.nan, 0.1, np.nan])
    m = wire.decode(wire.report(2, 5, 1.0, vals, ages), n_robots=3)
    assert np.array_equal(m.data[len(wire.REPORT_FIELDS):], ages, equal_nan=True)
    _bad(wire.report(2, 5, 1.0, vals, ages), "size", n_robots=4)
    vals["solve_time"] = float("nan")
    _bad(wire.report(2, 5, 1.0, vals, ages), "non-finite")


def test_encode_checks_the_payload_size():
    with pytest.raises(ValueError, match="expected"):
        wire.encode(wire.PREDICTION, 0, 0, 0.0, np.zeros(7), rows=2)


# ---------------------------------------------------------------------------- impairments
def test_impairment_settings_are_validated():
    with pytest.raises(ConfigError, match="loss"):
        Impairments(loss=1.5)
    with pytest.raises(ConfigError, match="delay"):
        Impairments(delay=-0.1)
    with pytest.raises(ConfigError, match="SENDER:RECEIVER"):
        LinkDown.parse("1:2:3")
    with pytest.raises(ConfigError, match="END"):
        LinkDown.parse("1:2:5:4")
    with pytest.raises(ConfigError, match="mode"):
        CommsOptions(mode="async")


def test_impairment_draws_are_seeded_and_per_link():
    imp = Impairments(delay=0.1, jitter=0.25, loss=0.4)
    a = ImpairmentModel(imp, 3, 0.1, seed=7, steps=50)
    b = ImpairmentModel(imp, 3, 0.1, seed=7, steps=10)  # drawn on demand: the same values
    c = ImpairmentModel(imp, 3, 0.1, seed=8, steps=50)
    la = [[a.lost(0, 1, s), a.delay_steps(0, 1, s)] for s in range(50)]
    assert la == [[b.lost(0, 1, s), b.delay_steps(0, 1, s)] for s in range(50)]
    assert la != [[c.lost(0, 1, s), c.delay_steps(0, 1, s)] for s in range(50)]
    assert [a.lost(0, 1, s) for s in range(50)] != [a.lost(1, 0, s) for s in range(50)]
    lost = np.mean([a.lost(j, i, s) for j in range(3) for i in range(3) for s in range(50)])
    assert 0.3 < lost < 0.5
    assert all(2 <= a.delay_steps(0, 2, s) <= 4 for s in range(50))  # 0.1 + [0, 0.25) s
    down = ImpairmentModel(Impairments(link_down=("2:0:1.0:2.0",)), 3, 0.1, seed=0)
    assert [down.lost(1, 0, s) for s in (9, 10, 19, 20)] == [False, True, True, False]
    assert down.lost(1, 2, 15) and not down.lost(0, 2, 15)


# ---------------------------------------------------------------------------- mailbox, stale rule
def _msg(robot, step, traj):
    return wire.Message(wire.PREDICTION, robot, step, 0.0,
                        np.concatenate([traj[0], traj.ravel()]), rows=traj.shape[0])


def test_mailbox_delay_and_loss():
    model = ImpairmentModel(Impairments(delay=0.2), 2, 0.1, seed=0)
    box = Mailbox(0, 2, model)
    for s in range(6):
        box.put(_msg(1, s, np.full((3, 3), float(s))), 0.0)
    assert box.view_step(1, 1) is None           # step 0 is usable from step 2
    m, age = box.view_step(1, 5)
    assert (m.step, age) == (3, 2)
    box.discard_before(300)
    assert box.view_step(1, 7)[0].step == 5      # only the newest old message is kept
    assert box.view_step(1, 6) is None


def test_shift_prediction_rebases_and_extrapolates():
    traj = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    assert shift_prediction(traj, 0) is traj
    assert np.array_equal(shift_prediction(traj, 2)[:, 0], [2, 3, 4, 5])
    assert np.array_equal(shift_prediction(traj, 6)[:, 0], [6, 7, 8, 9])


def test_stale_neighbour_loses_consensus_but_is_avoided(short_cfg):
    sim = dmpc.Simulation(short_cfg)
    traj = np.zeros((short_cfg.horizon + 1, 3))
    traj[:, 0] = np.arange(short_cfg.horizon + 1) * 0.1
    views = [(traj, 8), None, (traj, 0), None, None]   # robot 1 stale, robot 3 fresh
    opts = CommsOptions(max_age=5, stale_margin=0.2)
    data, extra, ages = exchange_data(3, views, (1,), True, sim.formation,
                                      np.zeros(short_cfg.horizon + 1), opts)
    assert "neighbours" not in data                 # its only neighbour (robot 2, index 1) unseen
    data, extra, ages = exchange_data(1, views, (0,), True, sim.formation,
                                      np.zeros(short_cfg.horizon + 1), opts)
    assert "neighbours" not in data and extra == 0.2  # stale leader: no consensus, wider radius
    assert data["other_robots"] == [0, 0, 2]
    assert np.allclose(data["others"][1], traj[0])  # its last known state held still
    assert np.allclose(data["others"][2], traj)     # the fresh one as sent
    assert ages[0] == 8 and ages[2] == 0 and np.isnan(ages[3])
    data, extra, _ = exchange_data(1, [(traj, 2)] + [None] * 4, (0,), False, sim.formation,
                                   np.zeros(short_cfg.horizon + 1), opts)
    assert data["neighbours"] == (0,) and extra == 0.0 and "others" not in data
    assert np.allclose(data["neighbour_predictions"][0], shift_prediction(traj, 2))


# ---------------------------------------------------------------------------- in-process runs
def test_inactive_impairments_keep_the_run_bit_for_bit(short_cfg, default_short):
    never = Impairments(link_down=("1:2:1000:1001",))  # the model runs but drops nothing
    res = dmpc.run(short_cfg, impairments=never)
    assert _sha(res) == _sha(default_short)
    assert np.all(res.message_age[np.isfinite(res.message_age)] == 0)
    assert default_short.message_age is None and "comms" not in default_short.metrics
    assert "message_age" not in default_short.log_arrays()


def test_fixed_delay_ages_every_used_prediction(short_cfg, default_short):
    res = dmpc.run(short_cfg, impairments=Impairments(delay=0.2))
    a = res.message_age[2:]                          # from step 2 on, all are 2 steps old
    assert np.allclose(a[np.isfinite(a)], 0.2)
    assert res.metrics["comms"]["message_age_s"]["max"] == pytest.approx(0.2)
    assert _sha(res) != _sha(default_short)
    assert res.metrics["failures"] == 0 and res.metrics["min_distance"] >= short_cfg.d_safe


def test_impaired_run_is_reproducible_by_seed(short_cfg):
    imp = Impairments(delay=0.1, jitter=0.15, loss=0.3, link_down=("1:0:1.0:1.5",))
    a = dmpc.run(short_cfg, impairments=imp)
    b = dmpc.run(short_cfg, impairments=imp)
    c = dmpc.run(short_cfg.replace(seed=5), impairments=imp)
    assert _sha(a) == _sha(b)
    assert np.array_equal(a.message_age, b.message_age, equal_nan=True)
    assert not np.array_equal(a.message_age, c.message_age, equal_nan=True)
    # during the link-down interval every follower's view of the leader ages
    k = round(1.45 / short_cfg.Ts)
    assert np.all(a.message_age[k, 1:, 0] >= 0.4)


def test_lost_leader_turns_stale_and_the_run_goes_on(short_cfg):
    res = dmpc.run(short_cfg, impairments=Impairments(link_down=("1:0:0.5:100",)),
                   comms=CommsOptions(max_age=3))
    m = res.metrics
    assert m["comms"]["stale_uses"] > 0 and m["failures"] == 0
    assert m["min_distance"] >= short_cfg.d_safe


def test_cli_impairment_options(tmp_path):
    from dmpc.cli import main

    rc = main(["run", "--scenario", "circle", "--duration", "1", "--no-plots", "--no-progress",
               "--loss", "0.5", "--delay", "0.1", "--out", str(tmp_path)])
    assert rc == 0
    import json

    m = json.loads((tmp_path / "circle" / "metrics.json").read_text())
    assert m["comms"]["impairments"]["loss"] == 0.5
    assert main(["run", "--scenario", "circle", "--loss", "2", "--out", str(tmp_path)]) == 2
    assert main(["run", "--scenario", "circle", "--mode", "real-time",
                 "--out", str(tmp_path)]) == 2
