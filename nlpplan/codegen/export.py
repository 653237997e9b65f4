"""Embedded export (``nlpplan codegen``): a planner in plain C for one shape (N, K).

The whole solve is CasADi's ``sqpmethod`` + ``qrqp`` with the Gauss-Newton Hessian, as
``nlpplan.solvers.sqp`` runs it in Python (``sqp_nlp`` builds the same NLP and options,
without the Python iteration callback), generated to C that needs only libm. The export
folder holds:

- ``nlpplan_generated.c/.h``: CasADi's generated code of four functions:
  ``nlpplan_solve`` (the NLP solver), ``nlpplan_cost`` (C, U, D, Phi), ``nlpplan_bounds``
  (the ellipsoid bounds of the straight path, as ``Planner.bounds``) and ``nlpplan_kkt``
  (dual and primal infeasibility: the status, since the generated solver reports none);
- ``nlpplan_planner.h/.c``: our C API (``nlpplan_plan``; documented in the header), with
  every work array on the heap;
- ``example.c``: reads ``nlpplan_scene.txt`` and prints the planned path, one camera per
  line ``x y z``, start to goal;
- ``Makefile`` (``make && ./example``), ``nlpplan_scene.txt`` (the config's scene),
  ``README.md`` and ``export.json`` (what was exported, sizes).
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

from nlpplan._version import __version__
from nlpplan.model import constraints as cons
from nlpplan.model.information import trace_inv_sym3
from nlpplan.problem import SCALARS, ViewPathProblem

TEMPLATES = ("nlpplan_planner.h", "nlpplan_planner.c", "example.c", "Makefile", "README.md")
GENERATED = "nlpplan_generated"
SCENE_FILE = "nlpplan_scene.txt"
BOUND_CODES = {"none": 0, "paper": 1, "tight": 2}  # 3: a given L (C API only)


def sqp_nlp(problem: ViewPathProblem, solver_cfg, name: str = "sqp") -> ca.Function:
    """The SQP solver's nlpsol (``nlpplan.solvers.sqp.sqp_nlpsol``, Gauss-Newton) without
    its Python iteration callback, so that it generates to C. ``solver.options`` pass
    through when ``solver.name`` is ``sqp`` (other solvers' options mean nothing here)."""
    from nlpplan.solvers.sqp import sqp_nlpsol

    return sqp_nlpsol(problem, solver_cfg, name,
                      options=getattr(solver_cfg, "name", "sqp") == "sqp")


def _as_configured(solver_cfg) -> bool:
    """Whether the config's solver is the exported one (sqp, Gauss-Newton, its default)."""
    return solver_cfg.name == "sqp" and solver_cfg.hessian in (None, "gauss-newton")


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
    _, U0, D0, Phi0 = pr.cost(w0, p)
    alpha, beta, q, offset = (p[lay[s]] for s in ("alpha", "beta", "q", "offset"))
    L0 = ca.reshape(p[lay["L0"]], 6, N)
    u_prior = ca.sum2(trace_inv_sym3(*[L0[k, :] for k in range(6)])) / N
    kw = dict(n_cameras=shape.n_cameras, q=q, alpha=alpha, offset=offset, d_initial=D0,
              beta_phi_initial=beta * Phi0)
    paper = cons.paper_bound(u_prior=u_prior, **kw)
    tight = cons.tight_bound(u_initial=U0, **kw)
    e, _ = pr.constraints(w0, p)
    viol = ca.mmax(e[K:]) if pr.n_constraints > K else ca.MX(-math.inf)
    return ca.Function("nlpplan_bounds", [p], [paper, tight, viol], ["p"],
                       ["paper", "tight", "violation"])


def kkt_function(problem: ViewPathProblem) -> ca.Function:
    """``(du, pr) = nlpplan_kkt(x, p, lam_g, ubg)``: the infinity norms ``sqpmethod`` tests,
    of the scaled Lagrangian gradient ``s g + Je^T lam_g`` and of the constraint violation
    ``max(e - ubg, 0)`` (``p`` with the scale appended)."""
    pr = problem
    x = ca.MX.sym("x", pr.w_sym.numel())
    ps = ca.MX.sym("p", pr.layout.size + 1)
    lam_g = ca.MX.sym("lam_g", pr.n_constraints)
    ubg = ca.MX.sym("ubg", pr.n_constraints)
    p, s = ps[:pr.layout.size], ps[pr.layout.size]
    _, g = pr.gradient(x, p)
    e, Je = pr.constraints(x, p)
    du = ca.norm_inf(s * g + ca.mtimes(Je.T, lam_g))
    viol = ca.fmax(ca.mmax(e - ubg), 0) if pr.n_constraints else ca.MX(0)
    return ca.Function("nlpplan_kkt", [x, ps, lam_g, ubg], [du, viol],
                       ["x", "p", "lam_g", "ubg"], ["du", "pr"])


def export_functions(problem: ViewPathProblem, solver_cfg) -> list[ca.Function]:
    """The four generated functions (see the module notes)."""
    w, p = problem.w_sym, problem.p_sym
    cost = ca.Function("nlpplan_cost", [w, p], problem.cost(w, p), ["w", "p"],
                       ["C", "U", "D", "Phi"])
    return [sqp_nlp(problem, solver_cfg, "nlpplan_solve"), cost, bounds_function(problem),
            kkt_function(problem)]


def _num(x: float) -> str:
    """Shortest text that reads back as exactly ``x`` (C ``strtod`` accepts inf and nan)."""
    return repr(float(x))


def scene_text(name: str, data, n_free: int, bound_kind: str, w0) -> str:
    """The data file ``example.c`` reads (format documented in the header lines)."""
    lines = [
        f"# nlpplan scene '{name}' for the exported planner (nlpplan {__version__}).",
        "# Whitespace-separated numbers; '#' starts a comment. In order: the tag",
        "# 'nlpplan-scene 1', N and K, N lines 'x y z' (points), N lines",
        "# 'a11 a12 a13 a22 a23 a33' (prior information), start, goal, interest (x y z),",
        "# alpha beta q offset sharpness sigma, the bound kind (0 none, 1 paper, 2 tight,",
        "# 3 given) and L (used by kind 3), then K lines 'x y z': the initial free waypoints.",
        "nlpplan-scene 1",
        f"{data.points.shape[0]} {n_free}",
    ]
    lines += [" ".join(_num(v) for v in row) for row in data.points]
    lines += [" ".join(_num(v) for v in row) for row in data.prior6]
    for vec in (data.start, data.goal, data.interest):
        lines.append(" ".join(_num(v) for v in vec))
    lines.append(" ".join(_num(getattr(data, s)) for s in
                          ("alpha", "beta", "q", "offset", "sharpness", "sigma")))
    lines.append(f"{BOUND_CODES[bound_kind]} inf")
    lines += [" ".join(_num(v) for v in row) for row in np.asarray(w0).reshape(-1, 3)]
    return "\n".join(lines) + "\n"


def _header_macros(problem: ViewPathProblem, solver_cfg) -> dict[str, str]:
    shape = problem.shape
    lay = problem.layout.slices
    macros = {
        "N_POINTS": str(shape.n_points), "N_FREE": str(shape.n_free),
        "N_CONSTRAINTS": str(problem.n_constraints), "N_PARAM": str(problem.layout.size),
        "MAX_ITER": str(int(solver_cfg.max_iter)), "TOL": _num(solver_cfg.tol),
        "UP_X": _num(shape.up[0]), "UP_Y": _num(shape.up[1]), "UP_Z": _num(shape.up[2]),
        "VERSION": __version__, "CASADI_VERSION": ca.__version__,
    }
    for key in ("X", "L0", "start", "goal", "interest", *SCALARS):
        macros[f"P_{key.upper()}"] = str(lay[key].start)
    return macros


def _fill(text: str, values: dict[str, str]) -> str:
    """Replace the ``@KEY@`` fields of a template (C braces rule out ``str.format``)."""
    for key, value in values.items():
        text = text.replace(f"@{key}@", value)
    left = sorted(set(re.findall(r"@([A-Z_]+)@", text)))
    if left:
        raise RuntimeError(f"unfilled template fields {left}")
    return text


def export_planner(cfg, out_dir: str | os.PathLike) -> dict:
    """Write the embedded planner of ``cfg``'s scene to ``out_dir`` (replaced atomically).

    Parameters
    ----------
    cfg : nlpplan.app.config.Config; the scene, path (K), cost, visibility, bound and
        ``solver.max_iter``/``tol`` are used; the solve is always SQP with the Gauss-Newton
        Hessian (the route that generates self-contained C).
    out_dir : folder to create.

    Returns
    -------
    dict (also ``export.json``): shape, files and their sizes [bytes], generation time [s],
    and the Python plan's inputs needed to reproduce it (initial path, bound kind).
    """
    from nlpplan.app.options import planner_options
    from nlpplan.planner import Planner
    from nlpplan.scenes.scene import build_scene, interest_point

    if cfg.cost.subset is not None:
        raise ValueError("cost.subset: the C export plans on every point of the scene (its "
                         "subset would have to be chosen in C per solve); remove cost.subset "
                         "or export a scene file holding the subset")
    t0 = time.perf_counter()
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg.with_overrides({"solver.compiled": False})),
                      scene.n_points)
    K = int(cfg.path.waypoints)
    problem = ViewPathProblem(planner.shape(K))
    start = scene.history[-1]
    goal = np.asarray(cfg.path.goal, dtype=float)
    interest = interest_point(cfg.path.interest, scene.points)
    data = planner.data(scene.points, scene.prior, start, goal, interest)
    w0 = problem.straight_waypoints(start, goal)

    from nlpplan.app.experiment import atomic_dir

    with atomic_dir(Path(out_dir)) as tmp:
        cg = ca.CodeGenerator(f"{GENERATED}.c", {"with_header": True, "main": False})
        for f in export_functions(problem, cfg.solver):
            cg.add(f)
        cg.generate(str(tmp) + os.sep)
        macros = _header_macros(problem, cfg.solver)
        same = _as_configured(cfg.solver)
        macros.update(NAME=cfg.name, SOLVER_NOTE="" if same else (
            f"\n * (the config asks for {cfg.solver.name} with the "
            f"{cfg.solver.hessian or 'default'} Hessian; the export always runs this SQP)"))
        pkg = resources.files("nlpplan.codegen") / "templates"
        for name in TEMPLATES:
            text = (pkg / name).read_text(encoding="utf-8")
            (tmp / name).write_text(_fill(text, macros), encoding="utf-8")
        (tmp / SCENE_FILE).write_text(scene_text(cfg.name, data, K, cfg.bound, w0))
        files = {f.name: f.stat().st_size for f in sorted(tmp.iterdir())}
        info = {
            "name": cfg.name, "n_points": scene.n_points, "n_free": K,
            "n_constraints": problem.n_constraints, "solver": "sqp (sqpmethod + qrqp), "
            "gauss-newton", "max_iter": int(cfg.solver.max_iter), "tol": cfg.solver.tol,
            "solver_as_configured": same,
            "bound": cfg.bound, "casadi": ca.__version__, "nlpplan": __version__,
            "files": files, "export_s": time.perf_counter() - t0,
            "config": cfg.to_dict(),
        }
        (tmp / "export.json").write_text(json.dumps(info, indent=2, default=str))
    return info


