"""The staged schedule (``staged.carried_sharpness``): with ``orientation.carry_sharpness``
(off by default) a richer model's solve starts at the sharpness of the simpler plan's kept
continuation stage and runs only the continuation's re-solves left after the simpler
plan's. Checked on the schedule's own rule (sharpness,
stage counts) and on its result: every mode's plan no worse than the simpler mode's under
the hard C recomputed by the numpy reference (tests/reference.py) from the plans' cameras."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from test_staged import GOAL, MODES, START, hard_known, options, two_clusters

from nlpplan.planner import Planner
from nlpplan.planner.staged import carried_sharpness
from nlpplan.solvers.continuation import CONTINUATION_FACTOR, CONTINUATION_STAGES


def carry(opts, on: bool):
    return dataclasses.replace(opts, orientation=dataclasses.replace(opts.orientation,
                                                                     carry_sharpness=on))


def stage(sharpness: list[float], kept: int) -> dict:
    return {"orientation": "yaw", "kept": kept,
            "continuation": [{"sharpness": s, "gap": 0.0} for s in sharpness]}


@pytest.mark.parametrize(("kept", "factor", "left"), [(0, 1, CONTINUATION_STAGES),
                                                      (1, CONTINUATION_FACTOR,
                                                       CONTINUATION_STAGES - 1),
                                                      (2, CONTINUATION_FACTOR**2,
                                                       CONTINUATION_STAGES - 2)])
def test_carried_sharpness_is_the_kept_stages(kept, factor, left):
    X, prior = two_clusters(1, 10)
    opts = carry(options("free"), True)
    data = Planner(opts, len(X)).data(X, prior, START, GOAL, X.mean(axis=0))
    s0 = float(data.sharpness)
    stages = [stage([0.1], 0), stage([s0 * CONTINUATION_FACTOR**k for k in range(3)], kept)]
    d, m = carried_sharpness(data, stages, opts)
    assert d.sharpness == pytest.approx(s0 * factor, rel=1e-12) and m == left
    np.testing.assert_array_equal(d.prior6, data.prior6)  # only the sharpness changes
    np.testing.assert_array_equal(d.points, data.points)
    # off (the default), or nothing before (the simplest model): the configured
    # sharpness, every stage
    for st, o in ((stages, carry(opts, False)), (stages, options("free")), ([], opts)):
        d, m = carried_sharpness(data, st, o)
        assert d is data and m == CONTINUATION_STAGES


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 5])
def test_carried_schedule_never_worse_than_the_simpler_mode(seed):
    # the scene of test_staged at 4x its sharpness: the oriented plans need the
    # continuation there, so that the carried schedule differs from the restarted one
    X, prior = two_clusters(seed)
    opts = carry(options("free"), True)
    opts = dataclasses.replace(opts, visibility=dataclasses.replace(opts.visibility,
                                                                    sharpness=0.4))
    pl = Planner(opts, len(X))
    data = pl.data(X, prior, START, GOAL, X.mean(axis=0))
    sol = pl.plan(data)
    stages, plans = sol.extra["stages"], sol.extra["stage_plans"]
    assert [st["orientation"] for st in stages] == list(MODES)
    # every stage's plan under the numpy reference's hard C, from its own cameras
    costs = [hard_known(SimpleNamespace(rotations=R, path=np.vstack(
        [START, np.reshape(w[: 3 * (len(R) - 2)], (-1, 3)), GOAL])), data) for _, R, w in plans]
    np.testing.assert_allclose(costs, [st["hard_cost"] for st in stages], rtol=1e-8)
    for k, (simpler, richer) in enumerate(zip(costs[1:-1], costs[2:], strict=True)):
        assert richer <= simpler * (1 + 1e-9), (seed, k, costs)  # free <= yaw-pitch <= yaw
    assert costs[-1] <= costs[0] * (1 + 1e-9), (seed, costs)  # free <= look-at
    tol = opts.visibility.gap_tol
    for st, c in zip(stages, costs, strict=True):
        # the kept continuation stage: the first of least hard C within gap_tol, else the
        # last; the returned plan (the guard's choice) is no worse than it (numpy's C)
        cont = st["continuation"]
        within = [k for k, x in enumerate(cont) if x["gap"] <= tol]
        rule = min(within, key=lambda k: cont[k]["hard"]) if within else len(cont) - 1
        assert st["kept"] == rule, (seed, st)
        assert c <= cont[rule]["hard"] * (1 + 1e-8), (seed, c, cont)
    for before, after in zip(stages[:-1], stages[1:], strict=True):
        kept = before["continuation"][before["kept"]]["sharpness"]
        cont = after["continuation"]
        assert cont[0]["sharpness"] == pytest.approx(kept, rel=1e-12), (seed, stages)
        # never sharper than a plan of the mode alone may get
        assert cont[-1]["sharpness"] <= 0.4 * CONTINUATION_FACTOR**CONTINUATION_STAGES
        assert all(c["gap"] > tol for c in cont[:-1])
    # the schedule is exercised: some stage starts sharper than the configured sharpness
    assert any(st["continuation"][0]["sharpness"] > 0.4 for st in stages[1:]), stages
