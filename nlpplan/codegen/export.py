"""Embedded export (``nlpplan codegen``): a planner in plain C for one shape (N, K).

The whole solve is CasADi's ``sqpmethod`` + ``qrqp`` with the Gauss-Newton Hessian, as
``nlpplan.solvers.sqp`` runs it in Python (``sqp_nlp`` builds the same NLP and options,
without the Python iteration callback), generated to C that needs only libm. The export
folder holds:

- ``nlpplan_generated.c/.h``: CasADi's generated code of nine functions:
  ``nlpplan_solve`` (the NLP solver), ``nlpplan_cost`` (C, U, D, Phi), ``nlpplan_bounds``
  (the ellipsoid bounds of the straight path, as ``Planner.bounds``), ``nlpplan_kkt``
  (dual and primal infeasibility: the status, since the generated solver reports none) and
  ``nlpplan_weights`` (the criterion's weights ``rho`` of the prior and the caller's point
  weights, as ``Planner.planning_data``; ``model.criteria``);
  ``nlpplan_hard_cost`` (C under the hard visibility test, what each hard constraint
  group is broken by and whether the path is valid: ``nlpplan_plan``'s never-worse guard,
  the rules of ``planner.guard``, returns the initial path unless the solution is strictly
  better);
  ``nlpplan_initial`` (the variables of the initial waypoints with the look-at cameras'
  orientation, and the variable bounds) and ``nlpplan_rotations`` (the cameras' rotations);
  ``nlpplan_look_at`` (the start's and the goal's look-at rotations: the defaults of the
  C API's start and goal rotations);
- ``nlpplan_planner.h/.c``: our C API (``nlpplan_plan``; documented in the header), with
  every work array on the heap;
- ``example.c``: reads ``nlpplan_scene.txt`` and prints the planned path, one camera per
  line ``x y z``, start to goal;
- ``Makefile`` (``make && ./example``), ``nlpplan_scene.txt`` (the scene's data),
  ``README.md`` and ``export.json`` (what was exported, sizes).

``export_planner(problem, data, options, out_dir, ...)`` takes the problem, its data and
the solver options; ``nlpplan.app.export`` builds them from a config (``nlpplan codegen``).

The pose-aware problem (``problem.marginal.MarginalViewPathProblem``, ``cost.poses:
estimated``) exports the same way: its parameter has the two pose prior sigmas
(``MarginalParamLayout``), which the C API takes as inputs (``rotation_sigma``,
``position_sigma``) and the scene file carries in version 4 (``SCENE_VERSION_POSES``);
``U``, the bounds and the never-worse guard are then the marginal ones.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from nlpplan._atomic import atomic_folder
from nlpplan._version import __version__
from nlpplan.errors import ConfigError, SolverError
from nlpplan.model import constraints as cons
from nlpplan.model import cost as costs
from nlpplan.model import criteria
from nlpplan.model.camera import pose_function
from nlpplan.model.rig import describe_rig
from nlpplan.problem import SCALARS, ProblemData, ViewPathProblem
from nlpplan.problem.base import ROTATION_ATOL, constraint_groups
from nlpplan.problem.poses import camera_rotations
from nlpplan.solvers.base import SolverOptions
from nlpplan.solvers.continuation import CONTINUATION_FACTOR, CONTINUATION_STAGES
from nlpplan.solvers.sqp import sqp_nlpsol

TEMPLATES = ("nlpplan_planner.h", "nlpplan_planner.c", "example.c", "Makefile", "README.md")
GENERATED = "nlpplan_generated"
SCENE_FILE = "nlpplan_scene.txt"
BOUND_CODES = {"none": 0, "paper": 1, "tight": 2}  # 3: a given L (C API only)
# The scalars of the scene file, in its order (example.c reads them so).
SCENE_SCALARS = ("alpha", "beta", "q", "offset", "sharpness", "sigma")
# Scene-file versions: 2 (known poses), 3 (2 plus the line "rotation_sigma position_sigma"
# after n_eff; written for pose-aware exports, read by every example.c).
POSE_SIGMAS = ("rotation_sigma", "position_sigma")  # problem.marginal.POSE_SCALARS


def pose_aware(problem) -> bool:
    """Whether ``problem`` is the pose-aware (marginal) one."""
    return problem.pose_aware


def sqp_nlp(problem: ViewPathProblem, options: SolverOptions, name: str = "sqp") -> ca.Function:
    """The SQP solver's nlpsol (``nlpplan.solvers.sqp.sqp_nlpsol``, Gauss-Newton) without
    its Python iteration callback, so that it generates to C. ``options.options`` pass
    through when ``options.name`` is ``sqp`` (other solvers' options mean nothing here)."""
    return sqp_nlpsol(problem, options, name, options=options.name == "sqp")


def as_configured(options: SolverOptions) -> bool:
    """Whether ``options`` ask for the exported solver (sqp, Gauss-Newton, its default)."""
    return options.name == "sqp" and options.hessian in (None, "gauss-newton")


def turning_value(problem: ViewPathProblem, x, p):
    """``T`` (``cost.turning_cost`` over ``poses.camera_rotations``, as the planner's
    report) of the variables ``x`` at the parameters ``p`` (MX); None without the turning
    term."""
    if not problem.shape.turning:
        return None
    lay = problem.layout.slices
    Rs = camera_rotations(problem.shape, x, p[lay["start"]], p[lay["goal"]],
                          p[lay["interest"]], p[lay["start_rotation"]], p[lay["goal_rotation"]])
    return costs.turning_cost(Rs)


def turning_term(problem: ViewPathProblem, x, p):
    """``gamma T`` of ``turning_value`` (MX); 0 without the turning term."""
    T = turning_value(problem, x, p)
    return ca.MX(0) if T is None else p[problem.layout.slices["gamma"]] * T


def hard_violation(problem: ViewPathProblem, e):
    """The largest hard constraint value minus its upper bound (``planner.hard_violations``:
    the hard obstacles, the max_turn rows) of the constraint values ``e`` (MX); ``-inf``
    without hard constraints."""
    K = problem.shape.n_free
    if problem.n_constraints <= K:
        return ca.MX(-math.inf)
    return ca.mmax(e[K:] - ca.DM(problem.constraint_upper(0.0)[K:]))


def bounds_function(problem: ViewPathProblem) -> ca.Function:
    """``(paper, tight, violation) = nlpplan_bounds(p)``: the ellipsoid bounds of the
    straight path from ``constraints`` (as ``Planner.bounds``) and the largest hard-obstacle
    violation of the straight path (``-inf`` without hard obstacles; a positive value means
    no bound is valid)."""
    pr = problem
    shape = pr.shape
    N, K = shape.n_points, shape.n_free
    lay = pr.layout.slices
    p = ca.MX.sym("p", pr.layout.size)
    start, goal = p[lay["start"]], p[lay["goal"]]
    t = ca.DM(np.arange(1, K + 1) / (K + 1)).T  # 1 x K
    w0 = ca.vec(ca.repmat(start, 1, K) + ca.mtimes(goal - start, t))
    if shape.n_theta:  # the straight path's look-at cameras (Problem.initial_variables)
        w0 = pr.initial_function(w0, start, goal, p[lay["interest"]])
    _, U0, D0, Phi0 = pr.cost(w0, p)
    alpha, beta, q, offset = (p[lay[s]] for s in ("alpha", "beta", "q", "offset"))
    L0 = ca.reshape(p[lay["L0"]], 6, N)
    # U_0 under the problem's criterion, at its weights (as Planner.criterion_prior).
    c0 = criteria.point_measure(shape.measure, L0)
    u_prior = ca.sum2(p[lay["rho"]].T * c0) / p[lay["n_eff"]]
    # gamma T(P0) among the initial path's other terms (Theorem 1, as Planner.bounds)
    kw = dict(n_cameras=shape.n_cameras, q=q, alpha=alpha, offset=offset, d_initial=D0,
              beta_phi_initial=beta * Phi0 + turning_term(pr, w0, p))
    paper = cons.paper_bound(u_prior=u_prior, **kw)
    tight = cons.tight_bound(u_initial=U0, **kw)
    e, _ = pr.constraints(w0, p)
    viol = hard_violation(pr, e)
    return ca.Function("nlpplan_bounds", [p], [paper, tight, viol], ["p"],
                       ["paper", "tight", "violation"])


def kkt_function(problem: ViewPathProblem) -> ca.Function:
    """``(du, pr) = nlpplan_kkt(x, p, lam_g, ubg, lam_x)``: the infinity norms
    ``sqpmethod`` tests, of the scaled Lagrangian gradient ``s g + Je^T lam_g + lam_x``
    (``lam_x``: the variable bounds' multipliers, zero without bounds) and of the
    constraint violation ``max(e - ubg, 0)`` (``p``: the solver's parameter, the scale
    included)."""
    pr = problem
    lay = pr.layout
    x = ca.MX.sym("x", pr.w_sym.numel())
    ps = ca.MX.sym("p", lay.solver_size)
    lam_g = ca.MX.sym("lam_g", pr.n_constraints)
    ubg = ca.MX.sym("ubg", pr.n_constraints)
    lam_x = ca.MX.sym("lam_x", pr.w_sym.numel())
    p, s = ps[:lay.size], ps[lay.index("scale")]
    _, g = pr.gradient(x, p)
    e, Je = pr.constraints(x, p)
    grad = s * g + ca.mtimes(Je.T, lam_g)
    du = ca.norm_inf(grad + lam_x if pr.shape.n_theta else grad)
    viol = ca.fmax(ca.mmax(e - ubg), 0) if pr.n_constraints else ca.MX(0)
    return ca.Function("nlpplan_kkt", [x, ps, lam_g, ubg, lam_x], [du, viol],
                       ["x", "p", "lam_g", "ubg", "lam_x"], ["du", "pr"])


def orientation_functions(problem: ViewPathProblem) -> list[ca.Function]:
    """``(x, lbx, ubx) = nlpplan_initial(w, p)``: the variables of the waypoints ``w``
    (3K) with the look-at cameras' orientation (``Problem.initial_function``) and the
    variable bounds (the pitch limits); ``R = nlpplan_rotations(x, p)``: the M cameras'
    world-to-camera rotations, 9 numbers per camera, row-major (``Problem.rotations``: the
    start's the parameter ``start_rotation``, the goal's ``goal_rotation`` when given)."""
    pr = problem
    lay = pr.layout.slices
    K = pr.shape.n_free
    w = ca.MX.sym("w", 3 * K)
    x = ca.MX.sym("x", pr.w_sym.numel())
    p = ca.MX.sym("p", pr.layout.size)
    start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
    lbx, ubx = (ca.DM(b) for b in pr.variable_bounds())
    init = ca.Function("nlpplan_initial", [w, p], [pr.initial_function(w, start, goal, c),
                                                   lbx, ubx],
                       ["w", "p"], ["x", "lbx", "ubx"])
    _, Rf, _ = pr.future_poses(x, start, goal, c, p[lay["goal_rotation"]])
    Rs = ca.horzcat(p[lay["start_rotation"]], Rf)  # 9 x M, column-major 3 x 3 each
    rows = ca.vertcat(*[ca.vec(ca.reshape(Rs[:, j], 3, 3).T) for j in range(Rs.shape[1])])
    rot = ca.Function("nlpplan_rotations", [x, p], [rows], ["x", "p"], ["R"])
    return [init, rot]


def weights_function(n_points: int, criterion: str) -> ca.Function:
    """``rho = nlpplan_weights(L0, weights)``: the criterion's weights (N) of the prior
    (6N, SYM3 per point) times the caller's point weights (N), as
    ``criteria.criterion_weights``."""
    L0 = ca.SX.sym("L0", 6, n_points)
    mask = ca.SX.sym("weights", n_points)
    rho = mask
    if criterion == "relative-a":
        rho = mask / criteria.point_measure("trace", L0).T
    return ca.Function("nlpplan_weights", [ca.vec(L0), mask], [rho], ["L0", "weights"],
                       ["rho"])




def guard_groups(problem: ViewPathProblem) -> list[tuple[str, str]]:
    """``(key, label)`` of the constraint groups the C guard checks, in the order of
    ``nlpplan_hard_cost``'s ``excess`` (``problem.base.constraint_groups``, then the pitch
    limits when the variables are bounded)."""
    groups = [(k, label) for k, label, _ in constraint_groups(problem.shape)]
    lo, hi = problem.variable_bounds()
    if np.any(np.isfinite(lo) | np.isfinite(hi)):
        groups.append(("pitch_limits", "camera.pitch_limits"))
    return groups


def hard_cost_function(problem: ViewPathProblem) -> ca.Function:
    """``(C, excess, invalid) = nlpplan_hard_cost(w, p, L)``: ``V + alpha D + beta Phi +
    gamma T`` (V the criterion) with the hard visibility test (``evaluate_hard``, what
    ``Planner.evaluate`` reports); per group of ``guard_groups`` the amount it is broken
    by (0 within its tolerance: ``HARD_TOL``, times ``max(1, L)`` for the ellipsoid bound
    ``L``); ``invalid`` 1 for a rotation that is none (``|R R^T - I| > ROTATION_ATOL`` or
    det <= 0), 2 for a camera more than ``FAR_FACTOR`` times the scene's size from the
    start, else 0. The rules of ``planner.guard``, for ``nlpplan_plan``'s guard."""
    w, p = problem.w_sym, problem.p_sym
    L = ca.MX.sym("L")
    sh, lay = problem.shape, problem.layout.slices
    _, _, D, Phi, V, _ = problem.evaluate_hard(w, p)
    e, _ = problem.constraints(w, p)
    C = costs.total_cost(V, D, Phi, turning_value(problem, w, p), p[lay["alpha"]],
                         p[lay["beta"]], p[lay["gamma"]])
    excess = []
    for key, _, rows in constraint_groups(sh):
        if rows.stop <= rows.start:
            excess.append(ca.MX(0))
            continue
        top = ca.mmax(e[rows.start:rows.stop])
        over, tol = top, cons.HARD_TOL
        if key == "bound":
            over, tol = top - L, cons.HARD_TOL * ca.fmax(1.0, L)
        elif key == "max_turn":
            over = top - costs.turn_measure_of_angle(sh.max_turn)
        excess.append(ca.if_else(over > tol, over, 0))
    lo, hi = problem.variable_bounds()
    idx = np.flatnonzero(np.isfinite(lo) | np.isfinite(hi))
    if idx.size:
        xb = ca.vertcat(*[w[int(i)] for i in idx])
        over = ca.mmax(ca.fmax(ca.DM(lo[idx]) - xb, xb - ca.DM(hi[idx])))
        excess.append(ca.if_else(over > cons.HARD_TOL, over, 0))
    start, goal, c = p[lay["start"]], p[lay["goal"]], p[lay["interest"]]
    Pf, Rf, _ = problem.future_poses(w, start, goal, c, p[lay["goal_rotation"]])
    bad = ca.MX(0)
    for j in range(sh.n_future):
        R = ca.reshape(Rf[:, j], 3, 3)
        dev = ca.mmax(ca.fabs(ca.mtimes(R, R.T) - ca.DM.eye(3)))
        bad = ca.fmax(bad, ca.if_else(ca.logic_or(dev > ROTATION_ATOL, ca.det(R) <= 0), 1, 0))
    X = ca.reshape(p[lay["X"]], 3, sh.n_points)
    pts = ca.horzcat(X, goal, c) - ca.repmat(start, 1, sh.n_points + 2)
    size = ca.fmax(1.0, ca.sqrt(ca.mmax(ca.sum1(pts * pts))))
    cams = Pf - ca.repmat(start, 1, sh.n_future)
    far = ca.sqrt(ca.mmax(ca.sum1(cams * cams)))
    invalid = ca.if_else(far > cons.FAR_FACTOR * size, 2, ca.if_else(bad > 0, 1, 0))
    return ca.Function("nlpplan_hard_cost", [w, p, L], [C, ca.vertcat(*excess), invalid],
                       ["w", "p", "L"], ["C", "excess", "invalid"])


def look_at_function(problem: ViewPathProblem) -> ca.Function:
    """``(R_start, R_goal) = nlpplan_look_at(p)``: the start's and the goal's look-at
    rotations (``camera.pose_function``, row-major 3 x 3): the C API's rotations where the
    caller gives none (``ProblemData``'s defaults)."""
    lay = problem.layout.slices
    p = ca.MX.sym("p", problem.layout.size)
    pose = pose_function(problem.shape.up)
    rows = [ca.vec(ca.reshape(pose(p[lay[k]], p[lay["interest"]]), 3, 3).T)
            for k in ("start", "goal")]
    return ca.Function("nlpplan_look_at", [p], rows, ["p"], ["R_start", "R_goal"])


def export_functions(problem: ViewPathProblem, options: SolverOptions,
                     criterion: str = "a-opt") -> list[ca.Function]:
    """The nine generated functions (see the module notes)."""
    w, p = problem.w_sym, problem.p_sym
    cost = ca.Function("nlpplan_cost", [w, p], problem.cost(w, p), ["w", "p"],
                       ["C", "U", "D", "Phi"])
    return [sqp_nlp(problem, options, "nlpplan_solve"), cost, bounds_function(problem),
            kkt_function(problem), weights_function(problem.shape.n_points, criterion),
            hard_cost_function(problem), *orientation_functions(problem),
            look_at_function(problem)]


def _num(x: float) -> str:
    """Shortest text that reads back as exactly ``x`` (C ``strtod`` accepts inf and nan)."""
    return repr(float(x))


# example.c reads these and version 2 (no gamma, no rotations); version 4 is version 3
# with the pose prior sigmas (pose-aware exports), version 5 version 3 with the learned
# visibility model's parameters at the end
SCENE_VERSION, SCENE_VERSION_POSES, SCENE_VERSION_LEARNED = 3, 4, 5


def scene_text(name: str, data, n_free: int, bound_kind: str, w0,
               rotations=None, poses: bool = False, learned: bool = False) -> str:
    """The data file ``example.c`` reads (format documented in the header lines): version
    ``SCENE_VERSION``, ``SCENE_VERSION_POSES`` with the pose prior sigmas of ``data``
    when ``poses``, or ``SCENE_VERSION_LEARNED`` with its learned visibility parameters
    (``ProblemData.visibility``) when ``learned``; ``rotations`` the start's and the goal's
    rotations (``Problem.endpoint_rotations``; None: ``data``'s, which must then hold
    both)."""
    R0, RG = (data.start_rotation, data.goal_rotation) if rotations is None else rotations
    version = (SCENE_VERSION_POSES if poses else SCENE_VERSION_LEARNED if learned
               else SCENE_VERSION)
    lines = [
        f"# nlpplan scene '{name}' for the exported planner (nlpplan {__version__}).",
        "# Whitespace-separated numbers; '#' starts a comment. In order: the tag",
        f"# 'nlpplan-scene {version}', N and K, N lines 'x y z' (points), N lines",
        "# 'a11 a12 a13 a22 a23 a33' (prior information), N lines 'w' (point weights),",
        "# start, goal, interest (x y z), alpha beta q offset sharpness sigma, n_eff (the",
        "# criterion's normalizer),",
        *(["# (version 4) the future poses' prior sigmas 'rotation [rad] position [unit]',"]
          if poses else []),
        "# the bound kind (0 none, 1 paper, 2 tight, 3 given) and",
        "# L (used by kind 3), then K lines 'x y z': the initial free waypoints; then",
        "# (version 3) gamma (the turning weight) and the start's and the goal's",
        "# world-to-camera rotations, 3 lines of a row each (version 2 ends after the",
        "# waypoints: gamma 0, the look-at rotations).",
        *(["# (version 5) then N lines 'nx ny nz intercept angle_coef log_dist_mean",
           "# scale_coef' (the learned visibility model's parameters per point) and one",
           "# line 'far_coef axis_coef' (its globals)."] if learned else []),
        f"nlpplan-scene {version}",
        f"{data.points.shape[0]} {n_free}",
    ]
    lines += [" ".join(_num(v) for v in row) for row in data.points]
    lines += [" ".join(_num(v) for v in row) for row in data.prior6]
    lines += [_num(v) for v in data.weights()]
    for vec in (data.start, data.goal, data.interest):
        lines.append(" ".join(_num(v) for v in vec))
    lines.append(" ".join(_num(getattr(data, s)) for s in SCENE_SCALARS))
    lines.append(_num(data.normalizer()))
    if poses:
        lines.append(" ".join(_num(getattr(data, s)) for s in POSE_SIGMAS))
    lines.append(f"{BOUND_CODES[bound_kind]} inf")
    lines += [" ".join(_num(v) for v in row) for row in np.asarray(w0).reshape(-1, 3)]
    lines.append(_num(data.gamma))
    for R in (R0, RG):
        lines += [" ".join(_num(v) for v in row) for row in np.asarray(R).reshape(3, 3)]
    if learned:
        params, globals_ = data.visibility()
        lines += [" ".join(_num(v) for v in row) for row in params]
        lines.append(" ".join(_num(v) for v in globals_))
    return "\n".join(lines) + "\n"


def rig_comment(rig) -> str:
    """The scene file's comment lines on its rig section (empty without a rig)."""
    if not rig:
        return ""
    return ("# After the rotations: 'rig M' and M lines 'k fx fy cx cy width height model "
            "distortion... sigma rotation (body-to-camera, 9 row-major) position (3, body "
            "coordinates)': the rig compiled into this planner (the poses are the body's). It "
            "is checked, not read: example refuses a scene whose rig differs from the "
            "compiled one (change the rig with nlpplan codegen).\n")


def rig_section(rig) -> str:
    """The scene file's last lines with a rig: ``rig M`` and one line per camera
    (``model.rig.describe_rig``); empty without one."""
    if not rig:
        return ""
    return "\n".join([f"rig {len(rig)}", *describe_rig(rig)]) + "\n"


def _rig_macros(rig) -> dict[str, str]:
    """``RIG_CAMERAS`` and ``RIG_TOKENS`` (the C initializer of the rig section's tokens,
    NULL-terminated: what example.c compares a scene's rig with)."""
    tokens = [t for line in describe_rig(rig) for t in line.split()]
    return {"RIG_CAMERAS": str(len(rig)),
            "RIG_TOKENS": "".join(f"{json.dumps(t)}, " for t in tokens) + "NULL"}


def _header_macros(problem: ViewPathProblem, options: SolverOptions) -> dict[str, str]:
    shape = problem.shape
    layout = problem.layout
    lay = layout.slices
    macros = {
        "N_POINTS": str(shape.n_points), "N_FREE": str(shape.n_free),
        "N_VARIABLES": str(shape.n_variables), "N_THETA": str(shape.n_theta),
        "ORIENTATION": shape.orientation,
        "N_CONSTRAINTS": str(problem.n_constraints), "N_PARAM": str(layout.size),
        "N_SOLVER_PARAM": str(layout.solver_size), "P_SCALE": str(layout.index("scale")),
        "MAX_ITER": str(int(options.max_iter)), "TOL": _num(options.tol),
        "HARD_TOL": _num(cons.HARD_TOL),
        "UP_X": _num(shape.up[0]), "UP_Y": _num(shape.up[1]), "UP_Z": _num(shape.up[2]),
        "VERSION": __version__, "CASADI_VERSION": ca.__version__,
    }
    for key in ("X", "L0", "start", "goal", "interest", *SCALARS, "rho", "n_eff"):
        macros[f"P_{key.upper()}"] = str(lay[key].start)
    macros.update(_rotation_macros(problem))
    # the pose-aware layout's two sigmas (unused, -1, in a known-pose export)
    macros["POSE_AWARE"] = str(int(pose_aware(problem)))
    for key in POSE_SIGMAS:
        macros[f"P_{key.upper()}"] = str(lay[key].start) if pose_aware(problem) else "-1"
    macros["POSES"] = "estimated" if pose_aware(problem) else "known"
    # the learned visibility model's parameters (unused, -1, with the field of view)
    macros["LEARNED"] = str(int(shape.learned))
    macros["VISIBILITY_MODEL"] = shape.visibility_model
    for key in ("vis", "far_coef", "axis_coef"):
        macros[f"P_{key.upper()}"] = str(lay[key].start) if shape.learned else "-1"
    return macros


def _rotation_macros(problem: ViewPathProblem) -> dict[str, str]:
    """The template fields of the turning cost and the start and goal rotations."""
    shape, lay = problem.shape, problem.layout.slices
    n_turn = shape.n_cameras - 1 if np.isfinite(shape.max_turn) else 0
    ub = problem.constraint_upper(0.0)
    pitch_lo, pitch_hi = ((shape.pitch, shape.pitch) if shape.orientation == "yaw"
                          else shape.pitch_limits)
    return {
        "P_START_ROTATION": str(lay["start_rotation"].start),
        "P_GOAL_ROTATION": str(lay["goal_rotation"].start),
        "TURNING": str(int(shape.turning)), "N_TURN": str(n_turn),
        "TURN_UB": _num(ub[-1] if n_turn else 0.0),
        "GOAL_GIVEN": str(int(shape.goal_orientation == "given")),
        "GOAL_ORIENTATION": shape.goal_orientation,
        "YAW_MODE": str(int(shape.orientation in ("yaw", "yaw-pitch"))),
        "PITCH_LO": _num(pitch_lo), "PITCH_HI": _num(pitch_hi),
        "ROTATION_ATOL": _num(ROTATION_ATOL),
        "N_GUARD": str(len(guard_groups(problem))),
        "GUARD_LABELS": ", ".join(json.dumps(label) for _, label in guard_groups(problem)),
    }


def _fill(text: str, values: dict[str, str]) -> str:
    """Replace the ``@KEY@`` fields of a template (C braces rule out ``str.format``)."""
    for key, value in values.items():
        text = text.replace(f"@{key}@", value)
    left = sorted(set(re.findall(r"@([A-Z_]+)@", text)))
    if left:
        raise RuntimeError(f"unfilled template fields {left}")
    return text


def continuation_macros(gap_tol: float | None) -> dict[str, str]:
    """The template fields of the sharpness continuation (``solvers.continuation``'s
    schedule; ``gap_tol`` None: one solve at the configured sharpness)."""
    if gap_tol is not None and not (math.isfinite(gap_tol) and gap_tol > 0):
        raise ConfigError(f"the continuation's gap_tol must be a finite number > 0 (or None: "
                          f"no continuation), got {gap_tol!r}", key="visibility.gap_tol")
    return {"CONTINUATION": str(int(gap_tol is not None)),
            "CONTINUATION_STAGES": str(CONTINUATION_STAGES),
            "CONTINUATION_FACTOR": _num(CONTINUATION_FACTOR),
            "GAP_TOL": _num(1.0 if gap_tol is None else gap_tol)}


def continuation_info(gap_tol: float | None) -> dict | None:
    """``export.json``'s record of the compiled continuation (None: one solve)."""
    return None if gap_tol is None else {
        "gap_tol": gap_tol, "stages": CONTINUATION_STAGES, "factor": CONTINUATION_FACTOR}


def _write_sources(tmp: Path, problem: ViewPathProblem, options: SolverOptions,
                   name: str, criterion: str, gap_tol: float | None) -> bool:
    """The generated C and the filled templates; whether ``options`` ask for the export's
    solver."""
    cg = ca.CodeGenerator(f"{GENERATED}.c", {"with_header": True, "main": False})
    for f in export_functions(problem, options, criterion):
        cg.add(f)
    cg.generate(str(tmp) + os.sep)
    macros = _header_macros(problem, options)
    macros["CRITERION"] = criterion
    macros.update(continuation_macros(gap_tol))
    macros.update(_rig_macros(problem.shape.rig))
    same = as_configured(options)
    macros.update(NAME=name, SOLVER_NOTE="" if same else (
        f"\n * (the config asks for {options.name} with the "
        f"{options.hessian or 'default'} Hessian; the export always runs this SQP)"))
    pkg = resources.files("nlpplan.codegen") / "templates"
    for template in TEMPLATES:
        text = (pkg / template).read_text(encoding="utf-8")
        (tmp / template).write_text(_fill(text, macros), encoding="utf-8")
    return same


def export_planner(problem: ViewPathProblem, data: ProblemData, options: SolverOptions,
                   out_dir: str | os.PathLike, *, name: str, bound_kind: str, w0=None,
                   extra: dict | None = None, started: float | None = None,
                   criterion: str = "a-opt", finish=None,
                   gap_tol: float | None = None) -> dict:
    """Write the embedded planner of ``problem`` to ``out_dir`` (replaced atomically).

    Parameters
    ----------
    problem : the symbolic problem (its shape is the exported one; never a compiled one):
        ``ViewPathProblem`` or the pose-aware ``MarginalViewPathProblem``.
    data : the scene's parameter values, written to ``nlpplan_scene.txt`` (its
        ``point_weights``, not yet multiplied by the criterion's: the C code does that; a
        ``MarginalProblemData`` for the pose-aware problem: its sigmas too).
    options : solver options; ``max_iter`` and ``tol`` are used (and ``options`` when the
        solver is ``sqp``); the solve is always SQP with the Gauss-Newton Hessian (the route
        that generates self-contained C).
    out_dir : folder to create.
    name : the scene's name; bound_kind : "none", "paper" or "tight" (``BOUND_CODES``).
    w0 : (3K,) initial free waypoints of the scene file; None: the straight path.
    extra : more JSON-ready entries of ``export.json`` (e.g. the config).
    started : ``time.perf_counter()`` when the export's work began (for ``export_s``).
    finish : called with the finished temporary folder before it replaces ``out_dir``
        (the command line writes its output marker there).
    criterion : ``cost.criterion`` (``model.criteria.CRITERIA``); its measure must be the
        problem's and have a residual form (the SQP is Gauss-Newton: not ``d-opt``).
    gap_tol : the sharpness continuation's ``visibility.gap_tol`` [-]: the C planner runs
        ``planner.refine.sharpen``'s schedule (``solvers.continuation``); None: it solves
        once at the scene's sharpness (``visibility.continuation: false``).

    Returns
    -------
    dict (also ``export.json``): shape, files and their sizes [bytes], generation time [s],
    the Python plan's inputs needed to reproduce it (initial path, bound kind), ``extra``.
    """
    t0 = time.perf_counter() if started is None else started
    if bound_kind not in BOUND_CODES:
        raise ConfigError(f"bound kind must be one of {tuple(BOUND_CODES)}, got {bound_kind!r}")
    criteria.check_criterion(criterion)
    if criteria.measure_of(criterion) != problem.shape.measure:
        raise ConfigError(f"criterion {criterion!r} has the measure "
                          f"{criteria.measure_of(criterion)!r}, the problem "
                          f"{problem.shape.measure!r}", key="criterion")
    if not criteria.has_residual(problem.shape.measure):
        raise SolverError(f"the C export solves with Gauss-Newton SQP, which needs a residual "
                          f"form, and criterion {criterion!r} has none: export a-opt or "
                          "relative-a, or plan d-opt in Python (ipopt or lm, hessian exact)",
                          key="criterion")
    if pose_aware(problem) and criterion != "a-opt":
        raise SolverError(f"criterion {criterion!r} with estimated poses: the exported "
                          "pose-aware planner weighs every point 1/N (a-opt); export a-opt, or "
                          "plan relative-a with estimated poses in Python", key="criterion")
    if pose_aware(problem) and problem.shape.learned:
        raise SolverError("the exported pose-aware planner takes the field-of-view visibility "
                          "model: export estimated poses with visibility_model fov, or plan "
                          "them with the learned model in Python", key="visibility_model")
    K = problem.shape.n_free
    w0 = problem.straight_waypoints(data.start, data.goal) if w0 is None else w0
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_folder(out, finish=finish) as tmp:
        same = _write_sources(tmp, problem, options, name, criterion, gap_tol)
        (tmp / SCENE_FILE).write_text(rig_comment(problem.shape.rig) + scene_text(
            name, data, K, bound_kind, w0, problem.endpoint_rotations(data),
            poses=pose_aware(problem), learned=problem.shape.learned)
            + rig_section(problem.shape.rig))
        files = {f.name: f.stat().st_size for f in sorted(tmp.iterdir())}
        info = {
            "name": name, "n_points": problem.shape.n_points, "n_free": K,
            "n_constraints": problem.n_constraints, "solver": "sqp (sqpmethod + qrqp), "
            "gauss-newton", "max_iter": int(options.max_iter), "tol": options.tol,
            "solver_as_configured": same,
            "bound": bound_kind, "criterion": criterion, "casadi": ca.__version__,
            "continuation": continuation_info(gap_tol),
            "poses": "estimated" if pose_aware(problem) else "known",
            "visibility_model": problem.shape.visibility_model, "nlpplan": __version__,
            "files": files, "export_s": time.perf_counter() - t0, **(extra or {}),
        }
        (tmp / "export.json").write_text(json.dumps(info, indent=2, default=str))
    return info
