"""Point weights, n_effective and relative-a in the pose-aware problem: a weight-0 point
changes nothing (padded vs unpadded problem), and the weighted criterion equals the dense
inverse of the joint information (``reference_marginal``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_pose_aware import INTR, make_data, reference_sigma, waypoints

from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem import ProblemShape
from nlpplan.problem.marginal import MarginalViewPathProblem
from nlpplan.solvers import SolverOptions

N, PAD = 20, 5


def _padded(data):
    """``data`` with PAD extra points of weight 0 (identity prior, at the interest point)
    and the real normalizer, as loop.buckets pads."""
    pts = np.vstack([data.points, np.tile(data.interest, (PAD, 1))])
    prior = np.vstack([data.prior6, np.tile([1.0, 0, 0, 1, 0, 1], (PAD, 1))])
    rho = np.concatenate([data.weights(), np.zeros(PAD)])
    return dataclasses.replace(data, points=pts, prior=prior, point_weights=rho,
                               n_effective=data.normalizer())


def test_weight_zero_points_change_nothing():
    data = make_data(N, seed=3)
    rng = np.random.default_rng(4)
    data = dataclasses.replace(data, point_weights=rng.uniform(0.2, 2.0, N), n_effective=13.0)
    small = MarginalViewPathProblem(ProblemShape(N, 3, INTR, edge_inset=0.0))
    big = MarginalViewPathProblem(ProblemShape(N + PAD, 3, INTR, edge_inset=0.0))
    w = waypoints(small, data)
    ps, pb = small.pack(data), big.pack(_padded(data))
    for name in ("cost", "gradient", "hessian", "gn_hessian"):
        out_s, out_b = small.function(name)(w, ps), big.function(name)(w, pb)
        if not isinstance(out_s, tuple):
            out_s, out_b = (out_s,), (out_b,)
        for a, b in zip(out_s, out_b, strict=True):
            a, b = np.asarray(a), np.asarray(b)
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * np.abs(a).max(),
                                       err_msg=name)
    # residual: the padded rows are zero, the others equal
    r_s, J_s = (np.asarray(v) for v in small.residual_jac(w, ps))
    r_b, J_b = (np.asarray(v) for v in big.residual_jac(w, pb))
    keep = np.r_[np.arange(N), np.arange(N + PAD, r_b.shape[0])]
    np.testing.assert_allclose(r_b[keep], r_s, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(J_b[keep], J_s, rtol=1e-12, atol=1e-12 * np.abs(J_s).max())
    assert np.all(r_b[N:N + PAD] == 0) and np.all(J_b[N:N + PAD] == 0)
    crit_s = float(small.evaluate_hard(w, ps)[4])
    assert float(big.evaluate_hard(w, pb)[4]) == pytest.approx(crit_s, rel=1e-12)


def test_weighted_criterion_matches_the_dense_inverse():
    data = make_data(N, seed=5)
    rho = np.random.default_rng(6).uniform(0.1, 3.0, N)
    data = dataclasses.replace(data, point_weights=rho, n_effective=7.5)
    problem = MarginalViewPathProblem(ProblemShape(N, 3, INTR, edge_inset=0.0))
    w = waypoints(problem, data)
    Sigma, _ = reference_sigma(data, w, problem)
    tr = np.trace(Sigma, axis1=1, axis2=2)
    out = problem.evaluate_hard(w, problem.pack(data))
    assert float(out[4]) == pytest.approx(rho @ tr / 7.5, rel=1e-9)
    assert float(out[0]) == pytest.approx(tr.mean(), rel=1e-9)


def test_planner_relative_a_with_estimated_poses():
    data = make_data(N, seed=7)
    opts = PlannerOptions(intrinsics=INTR, alpha=1e-4, q=2.0, waypoints=3, poses="estimated",
                          criterion="relative-a",
                          solver=SolverOptions(name="lm", compiled=False, max_iter=5))
    planner = Planner(opts, N)
    d = planner.data(data.points, data.prior6, data.start, data.goal, data.interest)
    problem, _ = planner.problem_and_solver()
    w = waypoints(problem, d)
    prepared = planner.planning_data(d)
    assert planner.planning_data(prepared) is prepared
    Sigma, _ = reference_sigma(d, w, problem)
    tr0 = np.trace(np.linalg.inv(np.array([[[a, b, c], [b, e, f], [c, f, g]] for a, b, c, e,
                                            f, g in d.prior6])), axis1=1, axis2=2)
    expect = np.mean(np.trace(Sigma, axis1=1, axis2=2) / tr0)
    crit = float(problem.evaluate_hard(w, problem.pack(prepared))[4])
    assert crit == pytest.approx(expect, rel=1e-9)


def test_d_opt_stays_refused_with_estimated_poses():
    from nlpplan.errors import ConfigError

    with pytest.raises(ConfigError, match="relative-a"):
        PlannerOptions(intrinsics=INTR, alpha=1e-4, waypoints=3, poses="estimated",
                       criterion="d-opt", bound="none")


@pytest.mark.parametrize("orientation", ["look-at", "free"])
def test_coupling_hessian_against_the_ad_hessian_of_the_exact_gradient(orientation):
    """The difference Hessian of V (``_coupling_hessian``: forward in the waypoints,
    central in the orientation variables) against CasADi's forward-mode Jacobian of the
    exact gradient (an independent derivative), weighted."""
    import casadi as ca

    from nlpplan.problem.poses import future_poses as _future_poses
    from nlpplan.problem.terms.estimated_poses import (
        MarginalParamLayout,
        _call,
        _coupling_args,
        _coupling_gradient,
        _coupling_hessian,
    )

    data = make_data(N, seed=8)
    rho = np.random.default_rng(9).uniform(0.2, 2.0, N)
    rho[3] = 0.0
    data = dataclasses.replace(data, point_weights=rho, n_effective=11.0)
    shape = ProblemShape(N, 3, INTR, orientation=orientation, edge_inset=0.0)
    lay = MarginalParamLayout(N)
    w_sym, p_sym = ca.MX.sym("w", shape.n_variables), ca.MX.sym("p", lay.size)
    s = lay.slices
    Pf, Rf, Jpose = _future_poses(shape)(w_sym, p_sym[s["start"]], p_sym[s["goal"]],
                                         p_sym[s["interest"]], p_sym[s["goal_rotation"]])
    _, dz = _call(_coupling_gradient(shape), _coupling_args(shape, p_sym), Pf, Rf)
    g = ca.mtimes(Jpose.T, dz)
    ad = ca.Function("ad_hessian", [w_sym, p_sym], [ca.jacobian(g, w_sym)])
    problem = MarginalViewPathProblem(shape)
    p = problem.pack(data)
    rng = np.random.default_rng(4)
    for seed in (1, 2):
        w = problem.initial_variables(waypoints(problem, data, seed=seed), data)
        w[9:] += rng.normal(0, 0.2, w.size - 9)  # oriented away from look-at
        H_ad = np.asarray(ad(w, p))
        H = np.asarray(_coupling_hessian(shape)(w, p))
        np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-14 * np.abs(H).max())
        np.testing.assert_allclose(H, 0.5 * (H_ad + H_ad.T), rtol=0,
                                   atol=2e-4 * np.abs(H_ad).max())
