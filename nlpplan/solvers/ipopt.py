"""IPOPT through CasADi's ``nlpsol``.

The cost is scaled by ``1 / C(w0)`` (a parameter, so nothing is rebuilt): with U ~ 1e-4
IPOPT's absolute tolerances would otherwise be meaningless; for the same reason the
variables are the unit-free ``x`` of ``solvers.units`` (waypoints from the start in
straight-path waypoint spacings, the length constraints divided by that spacing), not the
waypoints in scene units. The gradient is supplied as
``2 Jr^T r`` from the explicitly chained residual Jacobian; the Hessian is the
Gauss-Newton ``2 Jr^T Jr`` plus the exact constraint curvature (``hessian:
gauss-newton``), the exact Hessian assembled per point (``exact``, see
``problem.terms.known_poses``) or IPOPT's L-BFGS (``lbfgs``).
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
from nlpplan.solvers.units import numeric_units, symbolic_units

_STATUS = {
    "Solve_Succeeded": SolveStatus.SUCCESS,
    "Solved_To_Acceptable_Level": SolveStatus.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITER,
    "Maximum_WallTime_Exceeded": SolveStatus.TIME_LIMIT,
    "Maximum_CpuTime_Exceeded": SolveStatus.TIME_LIMIT,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
    "Invalid_Number_Detected": SolveStatus.NONFINITE,
}

# Gauss-Newton line search. The GN model underestimates the curvature of U (H_GN^-1 H has
# eigenvalues above 1 at the optima), so full steps overshoot; IPOPT's filter accepts them
# and cycles. The penalty (Armijo) line search with a demanding Armijo constant rejects the
# overshoots. Its watchdog is not implemented, hence 0. At tol = 1e-8 a step's decrease
# (~ |g|^2 / H of the scaled cost) is at rounding level, the Armijo test fails at random and
# IPOPT runs on before accepting: stop as ACCEPTABLE once the scaled cost changes by less
# than ``acceptable_obj_change_tol`` for ``acceptable_iter`` iterations at dual
# infeasibility <= acceptable_tol. Measurements: benchmarks/README.md. The exact and L-BFGS
# Hessians keep IPOPT's defaults. All overridable through solver.options ("ipopt.xxx").
GN_OPTIONS = {"line_search_method": "penalty", "watchdog_shortened_iter_trigger": 0,
              "eta_phi": 0.25, "acceptable_iter": 3, "acceptable_obj_change_tol": 1e-14}

# Warm-start settings (see docs/architecture.md): start from the previous primal-dual point
# with a small barrier parameter and small bound pushes.
WARM_OPTIONS = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-6,
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}


class IpoptSolver(Solver):
    """IPOPT on the view-path NLP; ``config``: its ``SolverOptions``."""

    name = "ipopt"
    hessians = ("exact", "gauss-newton", "lbfgs")  # exact first: the default

    def __init__(self, problem, config):
        super().__init__(problem, config)
        pr = problem
        w, p = pr.w_sym, pr.p_sym
        ps, s = pr.layout.solver_symbols(p)
        # IPOPT solves in the unit-free variables x of ``solvers.units``: w = o + u x, the
        # length rows of the constraints times gs.
        x = ca.MX.sym("x", pr.n_variables)
        o, u, gs = symbolic_units(pr, p)
        # A compiled problem's objective is a compiled call (no derivatives: supplied below;
        # a Function of its own, so the constraints' Jacobian never differentiates it).
        f = ca.Function("f_w", [w, ps], [s * pr.objective])(o + u * x, ps)
        e = ca.Function("e_w", [w, p], [pr.e_expr])(o + u * x, p)
        self._nlp = {"x": x, "p": ps, "f": f, "g": gs * e}
        C, g = pr.gradient(w, p)
        grad_w = ca.Function("grad_w", [w, ps], [s * C, s * g])
        fx, gx = grad_w(o + u * x, ps)
        self._fns = {"grad_f": ca.Function("grad_f", [x, ps], [fx, u * gx],
                                           ["x", "p"], ["f", "grad_f_x"])}
        if self.hessian in ("gauss-newton", "exact"):
            lam_f = ca.MX.sym("lam_f")
            lam_g = ca.MX.sym("lam_g", pr.n_constraints)
            Hc = pr.constraint_hessian(w, p, lam_g)
            Hf = pr.gn_hessian if self.hessian == "gauss-newton" else pr.hessian
            hess_w = ca.Function("hess_w", [w, ps, lam_f, lam_g], [lam_f * s * Hf(w, p) + Hc])
            H = hess_w(o + u * x, ps, lam_f, gs * lam_g)
            self._fns["hess_lag"] = ca.Function(
                "hess_lag", [x, ps, lam_f, lam_g], [ca.triu((u @ u.T) * H)],
                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        # solver.options checked against IPOPT's and CasADi's own option lists, once
        self._backend = validate_solver_options("ipopt", self.config.options)
        self._monitor = Monitor(self.name, w.numel(), pr.n_constraints, pr.layout.solver_size)
        self._solvers: dict[bool, ca.Function] = {}
        # Both solvers now: a re-solve builds nothing, and a bad backend option fails here.
        for warm in (False, True):
            self._solver(warm)

    def _solver(self, warm: bool) -> ca.Function:
        if warm not in self._solvers:
            sopt = self.config
            ipopt = {"print_level": 0, "max_iter": int(sopt.max_iter), "tol": float(sopt.tol),
                     "sb": "yes"}
            if self.hessian == "gauss-newton":
                ipopt.update(GN_OPTIONS)
            if sopt.time_limit is not None:
                ipopt["max_wall_time"] = float(sopt.time_limit)
            if self.hessian == "lbfgs":
                ipopt["hessian_approximation"] = "limited-memory"
            if warm:
                ipopt.update(WARM_OPTIONS)
            opts = {"print_time": False, "error_on_fail": False, "ipopt": ipopt,
                    "grad_f": self._fns["grad_f"], **self.problem.nlpsol_options,
                    "iteration_callback": self._monitor}
            if "hess_lag" in self._fns:
                opts["hess_lag"] = self._fns["hess_lag"]
            # Backend options pass through untouched ("ipopt.xxx" keys or top-level nlpsol keys).
            for key, value in self._backend.items():
                if key.startswith("ipopt."):
                    ipopt[key[len("ipopt."):]] = value
                else:
                    opts[key] = value
            try:
                self._solvers[warm] = ca.nlpsol(f"ipopt_{'warm' if warm else 'cold'}", "ipopt",
                                                self._nlp, opts)
            except RuntimeError as err:  # what the option lists could not tell
                raise SolverError(backend_error_message(err, sopt.options, plugin="ipopt"),
                                  key=OPTIONS_KEY) from None
        return self._solvers[warm]

    def solve(self, data: ProblemData, w0=None, bound: float = math.inf,
              warm: SolveResult | None = None) -> SolveResult:
        w0, pd, c0, scale, args, use_warm = self.nlpsol_args(data, w0, bound, warm)
        units = numeric_units(self.problem, data.start, data.goal)
        args["x0"] = units.to_x(w0)
        args["ubg"] = units.g_scale * args["ubg"]
        if "lbx" in args:  # the pitch limits: angles, unit 1 and offset 0
            args["lbx"], args["ubx"] = units.to_x(args["lbx"]), units.to_x(args["ubx"])
        solver = self._solver(use_warm)
        self._monitor.reset(None, scale, self.on_iteration, units.to_w)
        t0 = time.perf_counter()
        try:
            with casadi_warnings() as warned:
                sol = solver(**args)
        except RuntimeError as err:  # CasADi raises on evaluation errors in some versions
            raise_if_interrupted(err)
            return self.result(w0, data, pd, SolveStatus.FAILED, str(err).splitlines()[0], 0,
                               time.perf_counter() - t0, [c0])
        seconds = time.perf_counter() - t0
        stats = solver.stats()
        text = stats.get("return_status", "unknown")
        if text == USER_STOP and not self._monitor.stopped:  # a Ctrl-C stopped it
            raise KeyboardInterrupt("IPOPT solve interrupted (User_Requested_Stop)")
        status = _STATUS.get(text, SolveStatus.SUCCESS if stats.get("success") else
                             SolveStatus.FAILED)
        if self._monitor.stopped:
            status, text = SolveStatus.STOPPED, "stopped by the iteration callback"
        objs = list(stats.get("iterations", {}).get("obj", []))
        history = [o / scale for o in objs] if objs else [c0]
        w = units.to_w(np.asarray(sol["x"]).ravel())
        # the multipliers of the unit-free problem (a warm start's, of the same problem)
        extra = {"lam_g": np.asarray(sol["lam_g"]).ravel(),
                 "lam_x": np.asarray(sol["lam_x"]).ravel(), "warm": use_warm}
        return self.result(w, data, pd, status, with_warnings(text, warned),
                           stats.get("iter_count", len(objs)), seconds, history, extra)
