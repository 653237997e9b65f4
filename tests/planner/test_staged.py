"""Staged starts (``planner.staged``): each orientation mode's plan is never worse than the
simpler mode's, estimated-pose plans never worse than known-pose ones under the marginal
criterion. The hard costs are recomputed with the independent numpy references
(tests/reference.py, tests/reference_marginal.py) from the plans' own cameras."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_solvers import INTR, UP

import reference as ref
import reference_marginal as refm
from nlpplan.model.information import matrix_from_sym3
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.planner.staged import convert_variables, simpler_options
from nlpplan.problem import ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions

MODES = ("look-at", "yaw", "yaw-pitch", "free")
KMAT = INTR.matrix()
START, GOAL = np.array([7.0, 0.0, 0.0]), np.array([-15.0, 0.0, 0.0])


def two_clusters(seed: int, n: int = 80):
    """``configs/two_sides.yaml``'s kind of scene: two clusters 7-9 m either side of the
    path (x in [-9, -1]), isotropic prior 1 / (0.2 m)^2; the points' mean height is the
    path's, so that the look-at cameras on the straight path have pitch 0 (the modes
    share the pitch settings there)."""
    rng = np.random.default_rng(seed)
    h = n // 2
    X = np.vstack([rng.uniform([-9.0, 7.0, -1.5], [-1.0, 9.0, 1.5], (h, 3)),
                   rng.uniform([-9.0, -9.0, -1.5], [-1.0, -7.0, 1.5], (n - h, 3))])
    X[:, 2] -= X[:, 2].mean()
    return X, np.repeat((np.eye(3) / 0.2**2)[None], n, axis=0)


def options(mode: str, poses: str = "known", staged: bool = True, **solver) -> PlannerOptions:
    o = PlannerOptions(INTR, alpha=1e-7, q=3.0, sharpness=0.1, orientation=mode, pitch=0.0,
                       pitch_limits=(-0.6, 0.6),
                       goal_orientation="look-at" if mode == "look-at" else "free",
                       poses=poses, solver=SolverOptions(**{
                           "name": "ipopt", "compiled": False, "max_iter": 200, "tol": 1e-8,
                           "hessian": "exact", **solver}))
    return dataclasses.replace(
        o, orientation=dataclasses.replace(o.orientation, staged=staged),
        poses=dataclasses.replace(o.poses, staged=staged))


def plan(opts: PlannerOptions, X, prior):
    pl = Planner(opts, len(X))
    data = pl.data(X, prior, START, GOAL, X.mean(axis=0))
    return pl.plan(data), data


def hard_known(sol, data) -> float:
    """Known-pose hard C = U + alpha D of the plan's own cameras (numpy reference)."""
    Ls = [ref.information(KMAT, INTR.k1, INTR.k2, INTR.width, INTR.height, R, p,
                          data.points, data.sigma, None)
          for R, p in zip(sol.rotations[1:], sol.path[1:], strict=True)]
    U = ref.uncertainty(prior_matrix(data), Ls)
    return U + data.alpha * ref.path_cost(sol.path, data.q, data.offset)


def prior_matrix(data):
    return matrix_from_sym3(data.prior6)


def hard_marginal(sol, data, sigmas=(0.02, 0.2)) -> float:
    """Marginal hard C: the mean trace of the point blocks of the dense joint covariance
    of points and future poses (numpy reference) plus alpha D."""
    Rs, Ps = sol.rotations[1:], sol.path[1:]
    w = [refm.weights_hard(KMAT, INTR.k1, INTR.k2, INTR.width, INTR.height, R, p,
                           data.points) for R, p in zip(Rs, Ps, strict=True)]
    H = refm.joint_information(KMAT, INTR.k1, INTR.k2, data.points, prior_matrix(data), Rs,
                               Ps, w, data.sigma, *sigmas)
    cov = refm.point_marginals(H, len(data.points))
    U = float(np.mean(np.trace(cov, axis1=1, axis2=2)))
    return U + data.alpha * ref.path_cost(sol.path, data.q, data.offset)


# ------------------------------------------------------------------ conversion
@pytest.mark.parametrize("target", ["yaw", "yaw-pitch", "free"])
def test_converted_variables_give_the_simpler_cameras(target):
    # Random cameras a yaw camera at pitch 0 can take (yaw-pitch: any pitch within the
    # limits; free: any rotation): written in the target's variables they are the same.
    rng = np.random.default_rng(4)
    X, prior = two_clusters(1, 10)
    K = 3
    shape = ProblemShape(len(X), K, INTR, orientation=target, pitch=0.0,
                         pitch_limits=(-0.6, 0.6), goal_orientation="free")
    pr = ViewPathProblem(shape)
    pl = Planner(options(target), len(X))
    data = pl.data(X, prior, START, GOAL, X.mean(axis=0))
    w = pr.straight_waypoints(START, GOAL) + rng.normal(0, 0.5, 3 * K)
    Rs = np.empty((K + 2, 3, 3))
    for j in range(K + 2):
        pitch = 0.0 if target == "yaw" else rng.uniform(-0.5, 0.5)
        psi = rng.uniform(-np.pi, np.pi)
        # rows x_c = h x u, y_c = z_c x x_c, z_c = cos(pitch) h + sin(pitch) u
        h = np.array([np.cos(psi), np.sin(psi), 0.0])
        z = np.cos(pitch) * h + np.sin(pitch) * UP
        x = np.cross(h, UP)
        R = np.vstack([x, np.cross(z, x), z])
        if target == "free":
            R = Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix() @ R
        Rs[j] = R
    x = convert_variables(pr, Rs, w, data)
    np.testing.assert_allclose(x[:3 * K], w, atol=0)
    np.testing.assert_allclose(pr.rotations(x, data)[1:], Rs[1:], atol=1e-10)


def test_simpler_options_chain():
    chain = []
    o = options("free", poses="estimated")
    while o is not None:
        chain.append((o.poses.mode, o.orientation.mode, o.orientation.goal))
        o = simpler_options(o)
    assert chain == [("estimated", "free", "free"), ("known", "free", "free"),
                     ("known", "yaw-pitch", "free"), ("known", "yaw", "free"),
                     ("known", "look-at", "look-at")]
    # yaw at a pitch outside the limits is no yaw-pitch camera: yaw-pitch starts from look-at
    o = dataclasses.replace(options("yaw-pitch"), orientation=dataclasses.replace(
        options("yaw-pitch").orientation, pitch=0.8))
    assert simpler_options(o).orientation.mode == "look-at"
    assert simpler_options(options("free", staged=False)) is None


# ------------------------------------------------------------------ never worse
@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_each_mode_never_worse_than_the_simpler_one(seed):
    X, prior = two_clusters(seed)
    costs, sols = {}, {}
    for mode in MODES:
        sol, data = plan(options(mode), X, prior)
        costs[mode], sols[mode] = hard_known(sol, data), sol
        np.testing.assert_allclose(costs[mode], sol.extra["hard_cost"], rtol=1e-8)
    # free <= yaw-pitch <= yaw (1e-9: the numpy reference's rounding): each contains the one
    # before at these pitch settings
    for simpler, richer in zip(MODES[1:-1], MODES[2:], strict=True):
        assert costs[richer] <= costs[simpler] * (1 + 1e-9), (seed, costs)
    # yaw at pitch 0 contains the look-at cameras only where they have pitch 0: yaw is never
    # worse than the look-at plan's cameras turned to pitch 0 (built here in numpy), and
    # below the look-at plan itself where that turn changes nothing
    la = sols["look-at"]
    turned = np.array([yaw_camera(R) for R in la.rotations])
    c_turned = hard_known(dataclasses.replace(la, rotations=turned), data)
    assert costs["yaw"] <= c_turned * (1 + 1e-9), (seed, costs, c_turned)
    if np.allclose(turned[1:], la.rotations[1:], atol=1e-9):
        assert costs["yaw"] <= costs["look-at"] * (1 + 1e-9), (seed, costs)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 4])
def test_never_worse_with_the_trust_region_solver(seed):
    """The chain's order by construction does not depend on the solver: the same with
    ``trust-region`` (and its C, an independent solver's, never above IPOPT's look-at)."""
    X, prior = two_clusters(seed)
    costs = {}
    for mode in MODES:
        sol, data = plan(options(mode, name="trust-region", hessian=None), X, prior)
        costs[mode] = hard_known(sol, data)
        np.testing.assert_allclose(costs[mode], sol.extra["hard_cost"], rtol=1e-8)
    for simpler, richer in zip(MODES[1:-1], MODES[2:], strict=True):
        assert costs[richer] <= costs[simpler] * (1 + 1e-9), (seed, costs)
    assert costs["free"] <= costs["look-at"] * (1 + 1e-9), (seed, costs)


def yaw_camera(R):
    """The zero-roll camera of ``R``'s heading at pitch 0 (rows x_c, y_c, z_c)."""
    z = R[2] - (R[2] @ UP) * UP
    z = z / np.linalg.norm(z)
    x = np.cross(z, UP)
    return np.vstack([x, np.cross(z, x), z])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_estimated_poses_never_worse_than_the_known_pose_plan(seed):
    X, prior = two_clusters(seed, 40)
    known, data = plan(options("look-at"), X, prior)
    est, data_m = plan(options("look-at", poses="estimated"), X, prior)
    c_known, c_est = hard_marginal(known, data_m), hard_marginal(est, data_m)
    np.testing.assert_allclose(c_est, est.extra["hard_cost"], rtol=1e-8)
    assert c_est <= c_known * (1 + 1e-9), (seed, c_est, c_known)
    assert [st["poses"] for st in est.extra["stages"]] == ["known", "estimated"]
