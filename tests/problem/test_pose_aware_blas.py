"""The estimated-pose term's numpy coupling (``model.marginal_blas``): its callbacks against
a dense inverse of the joint information and central differences of the value, the
problem's Functions against the CasADi products' (``coupling="casadi"``) in every shape the
term supports (orientation modes, rigs, learned visibility, points of weight 0), and the
compiled leaves (``codegen.compiled.LeafCompiledProblem``) against the virtual machine."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from test_pose_aware import INTR, make_data, waypoints

from nlpplan.model import marginal_blas as blas
from nlpplan.model.information import SYM3
from nlpplan.model.marginal import sym_from_triu, triu_indices
from nlpplan.problem import ProblemShape
from nlpplan.problem.marginal import MarginalViewPathProblem

F, N = 3, 7


def _random_blocks(seed=0):
    """Consistent blocks of a random joint information: ``A_i`` (SPD), ``B_i`` (3 x 6F),
    the cameras' ``C_j`` (6x6 SPD, as triu vectors without the prior), ``rho``."""
    rng = np.random.default_rng(seed)
    A = np.array([m @ m.T + 3 * np.eye(3) for m in rng.normal(size=(N, 3, 3))])
    B = rng.normal(size=(N, 3, 6 * F))
    rows, cols = triu_indices(6)
    Cfull = []
    for _ in range(F):
        m = rng.normal(size=(6, 12))
        Cfull.append(m @ m.T + 40 * np.eye(6))
    Cp = np.column_stack([c[rows, cols] for c in Cfull])
    rho = rng.uniform(0.2, 2.0, N)
    return A, B, Cp, rho


def _inputs(A, B, Cp, rho):
    Ainv = np.linalg.inv(A)
    Bt = np.hstack([b.T for b in B])  # 6F x 3N, point i in columns 3i..3i+2
    Wt = np.hstack([(ai @ b).T for ai, b in zip(Ainv, B, strict=True)])
    return Ainv, Bt, Wt, Cp, np.repeat(rho, 3)[None, :]


def _call(fn, *args):
    out = fn.call([ca.DM(np.atleast_2d(a)) for a in args])
    return [np.asarray(v) for v in out]


def test_value_and_traces_are_the_dense_inverse_of_the_joint_information():
    A, B, Cp, rho = _random_blocks()
    rs, ps = 0.05, 0.3
    Ainv, Bt, Wt, Cp, rho3 = _inputs(A, B, Cp, rho)
    n = 6 * F
    H = np.zeros((3 * N + n, 3 * N + n))
    for i in range(N):
        H[3 * i:3 * i + 3, 3 * i:3 * i + 3] = A[i]
        H[3 * i:3 * i + 3, 3 * N:] = B[i]
        H[3 * N:, 3 * i:3 * i + 3] = B[i].T
    prior = np.diag([rs**-2] * 3 + [ps**-2] * 3)
    for j in range(F):
        k = slice(3 * N + 6 * j, 3 * N + 6 * (j + 1))
        H[k, k] = sym_from_triu(Cp[:, j], 6) + prior
    Sigma = np.linalg.inv(H)
    traces = np.array([np.trace(Sigma[3 * i:3 * i + 3, 3 * i:3 * i + 3]) for i in range(N)])
    known = np.trace(Ainv, axis1=1, axis2=2)
    (V,) = _call(blas.value_callback(N, F), Bt, Wt, Cp, rho3, rs, ps)
    assert V.item() == pytest.approx(float(rho @ (traces - known)), rel=1e-12)
    (quad,) = _call(blas.traces_callback(N, F), Bt, Wt, Cp, rs, ps)
    np.testing.assert_allclose(quad.ravel(), traces - known, rtol=1e-11)


def test_adjoint_outputs_are_central_differences_of_the_value():
    """With ``Wt_i = Bt_i A_i^-1``: ``Rbar_i = dV/dWt_i A_i^-1 + dV/dBt_i`` (the total
    derivative in ``Bt_i``), ``Abar_i = -A_i^-1 Bt_i^T (dV/dWt_i) A_i^-1`` (in ``A_i``,
    symmetrized), ``Abar_trace = Abar - rho A^-2`` and ``dV/dCp_j = -Q_jj`` (triu,
    off-diagonal entries twice): the callback's outputs against differences of ``V``."""
    A, B, Cp, rho = _random_blocks(1)
    rs, ps = 0.04, 0.25
    Ainv, Bt, Wt, Cp, rho3 = _inputs(A, B, Cp, rho)
    ainv6 = np.stack([Ainv[:, r, c] for r, c in SYM3])
    value = blas.value_callback(N, F)
    V, Abar, Abar_t, Rbar, Qd = _call(blas.adjoint_callback(N, F), Bt, Wt, Cp, rho3, ainv6,
                                      rs, ps)
    assert V.item() == pytest.approx(_call(value, Bt, Wt, Cp, rho3, rs, ps)[0].item(),
                                     rel=1e-14)

    def diff(which, arr):
        g = np.zeros_like(arr)
        h = 1e-6 * np.abs(arr).max()
        for idx in np.ndindex(arr.shape):
            up, dn = arr.copy(), arr.copy()
            up[idx] += h
            dn[idx] -= h
            args = {"Bt": Bt, "Wt": Wt, "Cp": Cp}
            vu = _call(value, *[up if k == which else args[k] for k in args], rho3, rs, ps)[0]
            vd = _call(value, *[dn if k == which else args[k] for k in args], rho3, rs, ps)[0]
            g[idx] = (vu - vd).item() / (2 * h)
        return g

    gW, gB, gC = diff("Wt", Wt), diff("Bt", Bt), diff("Cp", Cp)
    for i in range(N):
        c = slice(3 * i, 3 * i + 3)
        np.testing.assert_allclose(Rbar[:, c], gW[:, c] @ Ainv[i] + gB[:, c], rtol=1e-5,
                                   atol=1e-7 * np.abs(Rbar).max())
        a = -Ainv[i] @ Bt[:, c].T @ gW[:, c] @ Ainv[i]
        a = 0.5 * (a + a.T)
        np.testing.assert_allclose(Abar[:, i], [a[r, k] for r, k in SYM3], rtol=1e-5,
                                   atol=1e-7 * np.abs(Abar).max())
        a_t = a - rho[i] * Ainv[i] @ Ainv[i]
        np.testing.assert_allclose(Abar_t[:, i], [a_t[r, k] for r, k in SYM3], rtol=1e-5,
                                   atol=1e-7 * np.abs(Abar_t).max())
    rows, cols = triu_indices(6)
    for j in range(F):
        Qjj = Qd[:, 6 * j:6 * (j + 1)]
        expect = -Qjj[rows, cols] * np.where(rows == cols, 1.0, 2.0)
        np.testing.assert_allclose(gC[:, j], expect, rtol=1e-5,
                                   atol=1e-7 * np.abs(gC).max())


def _rig_case():
    from test_rig_estimated import make

    pr, data, x = make("yaw", n=10, K=2)
    return pr.shape, data, x


def _learned_case():
    from test_learned_problem import INTR as LINTR
    from test_learned_problem import _estimated, _scene, _w

    _, params = _scene()
    shape = ProblemShape(24, 3, LINTR, visibility_model="learned")
    return shape, _estimated(params), _w()


def _plain_case(orientation):
    shape = ProblemShape(20, 3, INTR, orientation=orientation, edge_inset=0.0)
    data = make_data(20, seed=4)
    pr = MarginalViewPathProblem(shape, coupling="casadi")
    return shape, data, pr.initial_variables(waypoints(pr, data), data)


def _weighted_case():
    shape, data, x = _plain_case("look-at")
    rho = np.random.default_rng(2).uniform(0.2, 2.0, 20)
    rho[[3, 11]] = 0.0  # two points outside the estimate (padding)
    return shape, dataclasses.replace(data, point_weights=rho, n_effective=9.0), x


CASES = {"look-at": lambda: _plain_case("look-at"), "yaw": lambda: _plain_case("yaw"),
         "free": lambda: _plain_case("free"), "weights": _weighted_case, "rig": _rig_case,
         "learned": _learned_case}


@pytest.mark.parametrize("case", list(CASES))
def test_numpy_coupling_equals_the_casadi_products(case):
    shape, data, x = CASES[case]()
    ref = MarginalViewPathProblem(shape, coupling="casadi")
    new = MarginalViewPathProblem(shape)
    assert new.leaves and not ref.leaves
    assert new.nlpsol_options["no_nlp_grad"]
    p = ref.pack(data)
    for name in ("cost", "residual", "residual_jac", "gradient", "gn_hessian",
                 "evaluate_hard", "hessian"):
        # the Hessian differences the gradient with steps 1e-5 (1 + |x|): the gradients'
        # rounding (~1e-14 relative) divided by the step
        rtol = 1e-8 if name == "hessian" else 1e-10
        for a, b in zip(ref.function(name).call([x, p]), new.function(name).call([x, p]),
                        strict=True):
            a, b = np.asarray(a), np.asarray(b)
            np.testing.assert_allclose(b, a, rtol=rtol, atol=rtol * np.abs(a).max(),
                                       err_msg=f"{case}: {name}")


@pytest.mark.compiler
@pytest.mark.slow
def test_compiled_leaves_equal_the_virtual_machine(tmp_path, monkeypatch):
    from nlpplan.codegen import build
    from nlpplan.codegen.compiled import CompiledProblem, LeafCompiledProblem, compile_problem
    from nlpplan.errors import ConfigError

    if build.find_compiler() is None:
        pytest.skip("needs a C compiler")
    monkeypatch.setenv("NLPPLAN_CACHE", str(tmp_path))
    shape, data, x = _plain_case("yaw")
    vm = MarginalViewPathProblem(shape)
    with pytest.raises(ConfigError, match="numpy"):
        CompiledProblem(vm, build.find_compiler())
    comp = compile_problem(vm, True)
    assert isinstance(comp, LeafCompiledProblem) and comp.compiled and comp.pose_aware
    assert set(comp.leaves) == set(vm.leaves)
    p = vm.pack(data)
    for name in ("cost", "residual_jac", "gradient", "gn_hessian", "evaluate_hard",
                 "hessian"):
        rtol = 1e-8 if name == "hessian" else 1e-11
        for a, b in zip(vm.function(name).call([x, p]), comp.function(name).call([x, p]),
                        strict=True):
            a, b = np.asarray(a), np.asarray(b)
            np.testing.assert_allclose(b, a, rtol=rtol, atol=rtol * np.abs(a).max(),
                                       err_msg=name)
    again = compile_problem(MarginalViewPathProblem(shape), True)
    assert again.compile_time_s == 0  # from the cache
