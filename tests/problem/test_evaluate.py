"""``Problem.evaluate`` (one buffered evaluator per Function, kept by the problem) and the
endpoint look-at rotations each problem computes once: against the numpy reference, for
alternating parameter vectors (a buffer that kept the previous ``p`` would fail), on the
virtual machine's problem and on the point kernels."""

from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import information_from_views, matrix_from_sym3
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem

UP = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0, k1=-0.05, k2=0.01)
N, K = 30, 3


def _data(seed: int, start) -> ProblemData:
    rng = np.random.default_rng(seed)
    X = rng.uniform([-1.5, 3.0, -0.8], [1.5, 5.0, 0.8], (N, 3))
    c = X.mean(0)
    hist = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]
    L0 = information_from_views(INTR, X, [rotation_numeric(h, c, UP) for h in hist], hist,
                                1.0)
    return ProblemData(X, L0, np.asarray(start, float), np.array([-2.0, 0.0, 0.3]), c,
                       alpha=3e-6, q=2.0, sharpness=0.08, sigma=1.3)


def _reference(data: ProblemData, P: np.ndarray) -> tuple[float, float, float]:
    """``(smooth U, hard U, D)`` of the path ``P`` by the tests' numpy reference."""
    Km = INTR.matrix()
    prior = matrix_from_sym3(data.prior6)
    out = []
    for sharp in (data.sharpness, None):
        Ls = [ref.information(Km, INTR.k1, INTR.k2, INTR.width, INTR.height,
                              ref.look_at(cam, data.interest, UP), cam, data.points,
                              data.sigma, sharp) for cam in P[1:]]
        out.append(ref.uncertainty(prior, Ls))
    return out[0], out[1], ref.path_cost(P, data.q, data.offset)


def _check(pr) -> None:
    rng = np.random.default_rng(7)
    cases = [_data(1, [2.0, 0.0, 0.0]), _data(2, [2.2, 0.3, 0.1])]
    for data in cases:  # the endpoints' look-at rotations, each computed once
        R0, RG = pr.endpoint_rotations(data)
        np.testing.assert_allclose(R0, ref.look_at(data.start, data.interest, UP), atol=1e-12)
        np.testing.assert_allclose(RG, ref.look_at(data.goal, data.interest, UP), atol=1e-12)
        R0[:] = 0.0  # a caller's change of the returned array must not reach the next call
        np.testing.assert_allclose(pr.endpoint_rotations(data)[0],
                                   ref.look_at(data.start, data.interest, UP), atol=1e-12)
    for _ in range(3):  # alternate the two parameter vectors
        for data in cases:
            w = pr.straight_waypoints(data.start, data.goal) + rng.normal(0, 0.2, 3 * K)
            p = pr.pack(data)
            U_s, U_h, D = _reference(data, pr.path(w, data.start, data.goal))
            C, U, D_k, Phi = (float(v[0]) for v in pr.evaluate("cost", w, p))
            assert U == pytest.approx(U_s, rel=1e-6)
            assert D_k == pytest.approx(D, rel=1e-10)
            assert C == pytest.approx(U_s + data.alpha * D, rel=1e-6)
            hard = pr.evaluate("evaluate_hard", w, p)
            assert float(hard[0][0]) == pytest.approx(U_h, rel=1e-6)
            assert hard[1].shape == (N,)
            e = pr.evaluate("constraints", w, p)[0]
            W = w.reshape(-1, 3)
            sums = (np.linalg.norm(W - data.start, axis=1)
                    + np.linalg.norm(W - data.goal, axis=1))
            np.testing.assert_allclose(e[:K], sums, rtol=1e-12)
            # copies: the next evaluation does not overwrite what the caller kept
            kept = hard[0].copy()
            pr.evaluate("evaluate_hard", w + 0.1, p)
            assert hard[0][0] == kept[0]


def test_evaluate_on_the_virtual_machine():
    _check(ViewPathProblem(ProblemShape(N, K, INTR, edge_inset=0.0)))


@pytest.mark.compiler
def test_evaluate_on_the_point_kernels(tmp_path, monkeypatch):
    from nlpplan.codegen import build
    from nlpplan.codegen.kernels.problem import PointKernels

    compiler = build.find_compiler()
    if compiler is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path))
    _check(PointKernels(ProblemShape(N, K, INTR, edge_inset=0.0), compiler).problem(N))
