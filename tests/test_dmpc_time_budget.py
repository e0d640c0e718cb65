"""A time budget shorter than a solve's set-up still gives one SQP iteration per local solve
(the real-time iteration's minimum): the closed loop is then the one-iteration real-time loop."""

from __future__ import annotations

import numpy as np

import dmpc


def _run(duration=3.0, **over):
    cfg = dmpc.load_scenario("circle", duration=duration, **{"solver.batch": False,
                                                              "solver.real_time": True, **over})
    return dmpc.run(cfg)


def test_a_budget_below_the_set_up_takes_one_iteration_not_zero():
    tiny = _run(**{"solver.max_time": 1e-9})  # spent before any SQP iteration can start
    one = _run(**{"solver.max_iter": 1})
    assert np.all(tiny.sqp_iterations >= 1)
    np.testing.assert_array_equal(tiny.states, one.states)
    np.testing.assert_array_equal(tiny.inputs, one.inputs)
    assert not tiny.fallback.any()  # every one-iteration answer is applied, none falls back
    assert set(np.unique(tiny.status)) <= {"MAX_ITER", "SUCCESS"}


def test_the_shooting_form_keeps_the_same_rule():
    shoot = {"solver.formulation": "shooting", "solver.hessian": "exact",
             "solver.gradient": "analytic", "duration": 1.0}
    tiny = _run(**shoot, **{"solver.max_time": 1e-9})
    one = _run(**shoot, **{"solver.max_iter": 1})
    assert np.all(tiny.sqp_iterations >= 1)
    np.testing.assert_array_equal(tiny.states, one.states)
    np.testing.assert_array_equal(tiny.inputs, one.inputs)
    assert not tiny.fallback.any()
