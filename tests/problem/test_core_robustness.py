"""The core's numbers stay finite or fail clearly: information that overflows (a tiny pixel
noise, a prior with inf) is a SceneError, never LAPACK's "Eigenvalues did not converge" or a
NaN cost; CasADi's WARNING lines never reach stderr, the result's message says it."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from nlpplan.errors import SceneError
from nlpplan.model.camera import Intrinsics, rotation_numeric
from nlpplan.model.information import (
    INFO_MAX,
    check_positive_definite,
    information_from_views,
    singular_points,
    trace_inv_sym3_array,
)
from nlpplan.problem import ProblemData, ProblemShape, ViewPathProblem
from nlpplan.solvers import SolverOptions, make_solver
from nlpplan.solvers.base import casadi_warnings

INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)
UP = np.array([0.0, 0.0, 1.0])
HIST = [np.array([3.0, 0.0, 0.2]), np.array([2.0, 0.0, 0.0])]


def _scene(sigma=1.0, n=8):
    X = np.random.default_rng(0).uniform([-1.0, 3.0, -0.5], [1.0, 4.0, 0.5], (n, 3))
    c = X.mean(0)
    R = [rotation_numeric(h, c, UP) for h in HIST]
    return X, c, R


@pytest.mark.parametrize("sigma", [1e-300, 1e-150, 0.0, -1.0, float("nan"), float("inf")])
def test_a_pixel_noise_that_overflows_the_information_is_refused(sigma):
    X, _, R = _scene()
    with pytest.raises(SceneError, match=r"pixel noise sigma must be a finite number >= "
                                         r"1e-40 px"):
        information_from_views(INTR, X, R, HIST, sigma)
    # the smallest accepted noise still gives finite information, 1/sigma^2 times sigma 1's
    small = information_from_views(INTR, X, R, HIST, 1e-40)
    assert np.all(np.isfinite(small))
    np.testing.assert_allclose(small * 1e-80, information_from_views(INTR, X, R, HIST, 1.0),
                               rtol=1e-12)


def test_a_non_finite_or_huge_prior_is_a_scene_error_not_a_linalg_error():
    X, c, R = _scene()
    good = information_from_views(INTR, X, R, HIST, 1.0)
    for bad_value in (np.inf, np.nan, 1e95):
        prior = good.copy()
        prior[3, 0] = bad_value
        bad, ev = singular_points(prior)  # no LinAlgError: that row is not positive definite
        assert 3 in bad and np.all(np.isnan(ev[3])) == (not np.isfinite(bad_value))
        with pytest.raises(SceneError, match=r"prior information of point 3 \(and 0 more\) is "
                                             r"not finite or beyond 1e\+90"):
            check_positive_definite(prior)
        with pytest.raises(SceneError, match="point 3"):
            ProblemData(X, prior, HIST[-1], [-3.0, 0.2, 0.1], c, alpha=1e-6)
    # the premise of INFO_MAX: beyond it the closed-form trace of the inverse is not finite
    with np.errstate(all="ignore"):
        big = np.array([[1e110, 1e110, 1e110, 0.5e110, 0.1e110, 0.2e110]])
        assert not np.all(np.isfinite(trace_inv_sym3_array(big)))
        ok = np.array([[INFO_MAX, INFO_MAX, INFO_MAX, 0.5 * INFO_MAX, 0.1 * INFO_MAX,
                        0.2 * INFO_MAX]])
        inv = np.trace(np.linalg.inv(np.array([[1, .5, .1], [.5, 1, .2], [.1, .2, 1]])))
        assert trace_inv_sym3_array(ok)[0] == pytest.approx(inv / INFO_MAX, rel=1e-9)
    with pytest.raises(SceneError, match="pixel noise sigma"):
        ProblemData(X, good, HIST[-1], [-3.0, 0.2, 0.1], c, alpha=1e-6, sigma=1e-300)


@pytest.mark.parametrize("name", ["ipopt", "sqp"])
def test_casadi_warnings_stay_off_stderr_and_reach_the_message(name, capfd):
    X, c, R = _scene()
    data = ProblemData(X, information_from_views(INTR, X, R, HIST, 1.0), HIST[-1],
                       [-3.0, 0.2, 0.1], c, alpha=1e-6)
    problem = ViewPathProblem(ProblemShape(len(X), 2, INTR, edge_inset=0.0))
    solver = make_solver(name, problem, SolverOptions(name=name, hessian="gauss-newton"))
    sol = solver.solve(data, w0=np.full(6, 1e200))  # |w|^2 overflows: NaN derivatives
    err = capfd.readouterr().err
    assert "WARNING" not in err and "CasADi" not in err, err
    assert sol.status.value == "nonfinite"
    assert "CasADi warned: nlp_" in sol.message and "NaN detected" in sol.message


def test_other_stderr_text_passes_through(capsys):
    with casadi_warnings() as warned:
        sys.stderr.write('CasADi - 2026 WARNING("s:nlp_f failed: NaN detected.") [x.cpp:1]\n')
        sys.stderr.write("something else\n")
    assert warned == ["nlp_f failed: NaN detected"]
    assert capsys.readouterr().err == "something else\n"
