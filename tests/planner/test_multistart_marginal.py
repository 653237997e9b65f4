"""Multistart with estimated poses ranks its runs by the hard, pose-aware (marginal) C.

The runs' costs are recomputed from their paths with the independent numpy reference of
the dense joint covariance of points and future poses (tests/reference_marginal.py,
through test_staged.hard_marginal) and their look-at cameras (tests/reference.look_at)."""

from __future__ import annotations

import types

import numpy as np
import pytest
from test_solvers import UP
from test_staged import hard_marginal, options, two_clusters

import reference as ref
from nlpplan.planner import Planner
from nlpplan.planner.staged import simpler_data

START, GOAL = np.array([7.0, 0.0, 0.0]), np.array([-15.0, 0.0, 0.0])


def look_at_plan(path, data):
    """The cameras of a look-at path (M, 3) as ``hard_marginal`` reads a plan."""
    P = np.asarray(path, dtype=float)
    Rs = np.array([ref.look_at(p, data.interest, UP) for p in P])
    return types.SimpleNamespace(path=P, rotations=Rs)


@pytest.mark.slow
def test_multistart_ranks_estimated_pose_runs_by_the_marginal_hard_cost():
    X, prior = two_clusters(2, 30)
    pl = Planner(options("look-at", poses="estimated", multistart=2), len(X))
    data = pl.data(X, prior, START, GOAL, X.mean(axis=0))
    sol = pl.plan(data)
    runs = [e for e in sol.multistart if e["path"] is not None]
    assert len(runs) == 3
    hard = [hard_marginal(look_at_plan(e["path"], data), data) for e in runs]
    starts = [hard_marginal(look_at_plan(e["initial_path"], data), data) for e in runs]
    # every run's reported C is the marginal hard C of its plan, never above its start's
    np.testing.assert_allclose([e["hard_cost"] for e in runs], hard, rtol=1e-7)
    for c, c0 in zip(hard, starts, strict=True):
        assert c <= c0 * (1 + 1e-9), (c, c0)
    # the plan is the run of least marginal hard C, and its report says so
    best = [e["best"] for e in runs].index(True)
    assert hard[best] <= min(hard) * (1 + 1e-9)
    c_plan = hard_marginal(sol, data)
    np.testing.assert_allclose(c_plan, sol.extra["hard_cost"], rtol=1e-7)
    assert c_plan <= min(hard) * (1 + 1e-9)
    # its primary start is the known-pose plan (staged), so it is never worse than that
    known = sol.extra["stage_plans"][0]
    c_known = hard_marginal(look_at_plan(np.asarray(
        pl.simpler().problem_and_solver()[0].path(known[2], data.start, data.goal)), data),
        data)
    assert c_plan <= c_known * (1 + 1e-9), (c_plan, c_known)


def run_plan(R, w, data):
    """The cameras of a run's ``(rotations, w)`` as ``hard_marginal`` reads a plan."""
    K = len(R) - 2
    P = np.vstack([data.start, np.reshape(np.asarray(w)[: 3 * K], (K, 3)), data.goal])
    return types.SimpleNamespace(path=P, rotations=np.asarray(R, dtype=float))


@pytest.mark.slow
def test_estimated_pose_multistart_never_worse_than_single_start_and_known_pose_runs():
    # yaw with estimated poses, multistart 2: the known-pose stage (itself multistart,
    # staged from look-at) ranks its runs by the known-pose C, and its run 0 starts from
    # the look-at multistart plan; every distinct run and the single-start staged plan
    # are references of the pose-aware solve, so the plan's marginal hard C (numpy) is
    # not above any of them (a scene where, without the single-start reference, the
    # multistart plan is above the single-start plan)
    X, prior = two_clusters(2, 30)
    pl = Planner(options("yaw", poses="estimated", multistart=2), len(X))
    data = pl.data(X, prior, START, GOAL, X.mean(axis=0))
    sol = pl.plan(data)
    guard = {g["name"]: g["cost"] for g in sol.extra["guard"]}
    c_plan = hard_marginal(sol, data)
    np.testing.assert_allclose(c_plan, sol.extra["hard_cost"], rtol=1e-7)
    # the single-start staged plan, planned on its own
    single = Planner(options("yaw", poses="estimated"), len(X)).plan(data)
    c_single = hard_marginal(single, data)
    np.testing.assert_allclose(guard["single-start plan"], c_single, rtol=1e-7)
    assert c_plan <= c_single * (1 + 1e-9), (c_plan, c_single)
    # the known-pose stage's own runs, listed by its multistart entries (JSON: paths only)
    known = pl.simpler().plan(simpler_data(data, pl.simpler().options))
    distinct = [e for e in known.multistart if e["path"] is not None and e["same_as"] is None]
    assert distinct and distinct[0]["start"] == 0
    runs = {name: run_plan(R, w, data) for name, R, w in sol.extra["stage_runs"]}
    for e in distinct:
        name = f"yaw run {e['start']}"
        assert name in runs and name in guard, (name, sorted(guard))
        np.testing.assert_allclose(runs[name].path, e["path"], atol=1e-9)
        c_run = hard_marginal(runs[name], data)
        np.testing.assert_allclose(guard[name], c_run, rtol=1e-7)  # converted exactly
        assert c_plan <= c_run * (1 + 1e-9), (name, c_plan, c_run)
    # the look-at stage's runs are references too
    assert any(n.startswith("look-at run ") for n in guard), sorted(guard)
