"""SQP through CasADi's ``sqpmethod`` with the ``qrqp`` QP solver.

This is the route code generation takes (``sqpmethod`` + ``qrqp`` generate C needing only
libm, see ``nlpplan.codegen.export``). The cost is scaled by ``1 / C(w0)`` (a parameter) as
for IPOPT. The Hessian of the Lagrangian is, by ``solver.hessian``:

- ``gauss-newton`` (default): ``2 Jr^T Jr`` plus the exact curvature of the ellipsoid
  constraints, full symmetric (``sqpmethod`` does not take a triangle). Both parts are
  positive semidefinite for the ``g <= L`` multipliers, so every QP is convex.
- ``lbfgs``: ``sqpmethod``'s limited-memory BFGS.

``exact`` is not offered: the exact Hessian is indefinite away from a minimum, casadi 3.8.2's
``eigen-reflect``/``eigen-clip`` convexification fails inside ``sqpmethod`` on this problem
and ``regularize`` takes ~100 iterations; use IPOPT for exact Newton.

``sqpmethod`` has no wall-time limit: a Python iteration callback (``iterations.Monitor``)
records the cost history, reports every iteration to ``on_iteration`` and stops the solve
at ``solver.time_limit``. Backend options pass through untouched:
top-level ``sqpmethod`` keys as they are, ``qpsol_options.xxx`` keys into the QP options.
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from nlpplan.errors import SolverError
from nlpplan.problem import ProblemData
from nlpplan.solvers.backend_options import (
    OPTIONS_KEY,
    backend_error_message,
    validate_solver_options,
)
from nlpplan.solvers.base import (
    USER_STOP,
    Solver,
    SolveResult,
    SolveStatus,
    casadi_warnings,
    raise_if_interrupted,
    with_warnings,
)
from nlpplan.solvers.iterations import Monitor

_STATUS = {
    "Solve_Succeeded": SolveStatus.SUCCESS,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITER,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
    "Invalid_Number_Detected": SolveStatus.NONFINITE,
    "Non_Regular_Sensitivities": SolveStatus.FAILED,
}


# Line search. The Gauss-Newton model underestimates the curvature of U (eigenvalues of
# H_GN^-1 H above 1 at the optima: with r = sqrt(t), 2 r'^2 = t'^2 / (2 t)), so full steps
# overshoot, yet a full step with an overshoot below 2 passes sqpmethod's Armijo test
# (c1 = 1e-4), and the iteration oscillates slowly. A demanding Armijo constant rejects the
# overshoots and halving backtracks far enough (measurements: benchmarks/README.md).
# Overridable through solver.options.
DEFAULT_OPTIONS = {"beta": 0.5, "c1": 0.25, "max_iter_ls": 10}
# With orientation variables (see sqp_nlpsol).
ORIENTED_OPTIONS = {"convexify_strategy": "regularize", "convexify_margin": 1e-6}


def sqp_nlpsol(problem, config, name: str = "sqp", hessian: str = "gauss-newton",
               monitor: ca.Callback | None = None, options: bool = True) -> ca.Function:
    """The ``sqpmethod`` + ``qrqp`` nlpsol of ``problem`` (one construction for the Python
    solver and the C export).

    Parameters
    ----------
    problem : a ``Problem`` (its ``objective`` and ``nlpsol_options`` are used).
    config : SolverOptions, or any object with ``max_iter``, ``tol`` and ``options``.
    name : the nlpsol's name (the generated C function's name in an export).
    hessian : "gauss-newton" or "lbfgs".
    monitor : iteration callback (Python only: none for code generation).
    options : pass ``config.options`` through to sqpmethod.

    Returns
    -------
    nlpsol whose parameter is ``[p; scale]`` (``ParamLayout.solver_symbols``; the cost is
    ``scale C``).
    """
    pr = problem
    w, p = pr.w_sym, pr.p_sym
    ps, s = pr.layout.solver_symbols(p)
    # A compiled problem's cost is a compiled call (no derivatives: all supplied below).
    nlp = {"x": w, "p": ps, "f": s * pr.objective, "g": pr.e_expr}
    C, g = pr.gradient(w, p)
    e, Je = pr.constraints(w, p)
    opts = {
        "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                          "error_on_fail": False},
        "print_time": False, "print_header": False, "print_iteration": False,
        "print_status": False, "error_on_fail": False, **DEFAULT_OPTIONS,
        # lam_p is never used: no Lagrangian gradient in p (nor its generated code)
        "no_nlp_grad": True, "calc_lam_p": False,
        **pr.nlpsol_options,
        "max_iter": int(config.max_iter), "tol_du": float(config.tol),
        "tol_pr": float(config.tol),
        # The explicitly chained gradient (O(MN)), not AD through the map.
        "jac_fg": ca.Function("jac_fg", [w, ps], [s * C, s * g, e, Je], ["x", "p"],
                              ["f", "grad_f_x", "g", "jac_g_x"]),
    }
    if hessian == "gauss-newton":
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", pr.n_constraints)
        H = lam_f * s * pr.gn_hessian(w, p) + pr.constraint_hessian(w, p, lam_g)
        opts["hess_lag"] = ca.Function("hess_lag", [w, ps, lam_f, lam_g], [ca.densify(H)],
                                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    else:
        opts["hessian_approximation"] = "limited-memory"
    if pr.shape.n_theta:
        # The roll about the optical axis barely changes the information (a near-zero
        # Gauss-Newton curvature): qrqp's step is then unusable. A diagonal shift that keeps
        # the Hessian positive definite (sqpmethod's own; overridable in solver.options).
        opts.update(ORIENTED_OPTIONS)
    if monitor is not None:
        opts["iteration_callback"] = monitor
    # solver.options checked against sqpmethod's and qrqp's own option lists
    backend = validate_solver_options("sqp", config.options or {}) if options else {}
    for key, value in backend.items():
        if key.startswith("qpsol_options."):
            opts["qpsol_options"][key[len("qpsol_options."):]] = value
        elif key == "qpsol_options":
            opts["qpsol_options"].update(dict(value))
        else:
            opts[key] = value
    try:
        return ca.nlpsol(name, "sqpmethod", nlp, opts)
    except RuntimeError as err:  # what the option lists could not tell
        raise SolverError(backend_error_message(err, backend, plugin="sqpmethod"),
                          key=OPTIONS_KEY) from None


class SqpSolver(Solver):
    """``sqpmethod`` + ``qrqp`` on the view-path NLP; ``config``: its ``SolverOptions``."""

    name = "sqp"
    hessians = ("gauss-newton", "lbfgs")  # no exact: see the module notes

    def __init__(self, problem, config):
        super().__init__(problem, config)
        self._monitor = Monitor(self.name, problem.w_sym.numel(), problem.n_constraints,
                                problem.layout.solver_size)
        self._solver = sqp_nlpsol(problem, self.config, hessian=self.hessian,
                                  monitor=self._monitor)

    def solve(self, data: ProblemData, w0=None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        w0, pd, c0, scale, args, use_warm = self.nlpsol_args(data, w0, bound, warm)
        self._monitor.reset(self.config.time_limit, scale, self.on_iteration)
        t0 = time.perf_counter()
        try:
            with casadi_warnings() as warned:
                sol = self._solver(**args)
        except RuntimeError as err:  # evaluation errors raise in some CasADi versions
            raise_if_interrupted(err)  # also a KeyboardInterrupt in the monitor
            return self.result(w0, data, pd, SolveStatus.FAILED, str(err).splitlines()[0], 0,
                               time.perf_counter() - t0, [c0])
        seconds = time.perf_counter() - t0
        try:
            stats = self._solver.stats()
        except RuntimeError:  # casadi 3.8.2 fails here after some internal QP errors
            stats = {"return_status": "unknown (stats unavailable)", "success": False,
                     "iter_count": len(self._monitor.objs) - 1}
        text = stats.get("return_status", "unknown")
        stopped, timed_out = self._monitor.stopped, self._monitor.timed_out
        if text == USER_STOP and not (stopped or timed_out):  # stopped, not by the monitor
            raise KeyboardInterrupt("sqpmethod solve interrupted (User_Requested_Stop)")
        if stopped:
            status, text = SolveStatus.STOPPED, "stopped by the iteration callback"
        elif timed_out:
            status = SolveStatus.TIME_LIMIT
        else:
            status = _STATUS.get(text, SolveStatus.SUCCESS if stats.get("success") else
                                 SolveStatus.FAILED)
        history = [o / scale for o in self._monitor.objs] or [c0]
        w = np.asarray(sol["x"]).ravel()
        extra = {"lam_g": np.asarray(sol["lam_g"]).ravel(),
                 "lam_x": np.asarray(sol["lam_x"]).ravel(), "warm": use_warm}
        return self.result(w, data, pd, status, with_warnings(text, warned),
                           stats.get("iter_count", len(history) - 1), seconds, history, extra)
