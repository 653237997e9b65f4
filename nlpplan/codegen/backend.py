"""Which implementation of the problem a planner solves: the point kernels, CasADi's
generated code, or CasADi's virtual machine.

``solver.kernels`` (``SolverOptions.kernels``) and ``solver.compiled`` decide:

- the point kernels (``codegen.kernels``: SIMD C, the point count a runtime argument) when
  ``kernels`` is True or None (the default), ``compiled`` is not False, a C compiler is
  found and the kernels cover the shape (``kernel_gap``: known poses, look-at cameras,
  no turning term, one camera per waypoint; either visibility model);
- else CasADi's generated code (``compiled.compile_problem``: one shape per point count);
- else the virtual machine.

``kernels: true`` on a shape the kernels do not cover is a ``ConfigError`` naming what is
not covered (None falls back silently: the plans are the same to rounding). A failed
kernel compile warns once and falls back to CasADi's code.

``ProblemBuilder`` keeps one ``PointKernels`` per shape without its point count, so the
problems of every point count share one compiled library (a growing map compiles nothing
after ``prepare``); ``builds`` records every compile it ran (what, shape key, seconds).
"""

from __future__ import annotations

import dataclasses
import time
import warnings

from nlpplan.codegen import build
from nlpplan.codegen.compiled import compile_problem
from nlpplan.codegen.kernels.problem import PointKernels
from nlpplan.codegen.kernels.source import check_supported
from nlpplan.errors import ConfigError
from nlpplan.problem import Problem, ProblemShape, ViewPathProblem

BACKENDS = ("kernels", "casadi", "vm")  # what ``ProblemBuilder.backend`` returns


def kernel_gap(shape: ProblemShape, poses: str) -> str | None:
    """Why the point kernels do not cover ``shape`` with ``poses`` (None: they do)."""
    if poses != "known":
        return f"cost.poses {poses!r} (the kernels have known poses)"
    if shape.rig:
        return "a camera rig (the kernels have one camera per waypoint)"
    try:
        check_supported(shape)
    except ConfigError as err:
        return str(err)
    return None


@dataclasses.dataclass(frozen=True)
class Build:
    """One compile a ``ProblemBuilder`` ran: ``what`` (``"kernels"``: a shape's point
    kernels, any N; ``"casadi"``: CasADi's code of one point count), the shape's key
    (``ProblemShape.key``, of N = 1 for the kernels), K, and its seconds (generation and
    compilation; 0 when every library came from the compile cache)."""

    what: str
    shape_key: str
    n_free: int
    n_points: int | None
    seconds: float


class ProblemBuilder:
    """Builds a planner's problems (module notes) and keeps the point kernels per shape.

    Parameters
    ----------
    kernels : ``solver.kernels`` (None: wherever they cover the shape).
    compiled : ``solver.compiled`` (False: neither kernels nor CasADi's code).
    coupling : the estimated-pose problems' pose coupling (``ViewPathProblem``):
        ``"numpy"`` (default; compiled: its per-point leaves) or ``"casadi"`` (CasADi's
        products, the arithmetic of the C export).
    """

    def __init__(self, kernels: bool | None = None, compiled: bool | None = None,
                 coupling: str = "numpy"):
        self.kernels = kernels
        self.compiled = compiled
        self.coupling = coupling
        self._point_kernels: dict[ProblemShape, PointKernels | None] = {}
        self.builds: list[Build] = []

    def backend(self, shape: ProblemShape, poses: str) -> str:
        """``"kernels"``, ``"casadi"`` or ``"vm"``: what ``problem`` builds for ``shape``;
        ``ConfigError`` for ``kernels: true`` where the kernels do not apply."""
        if self.compiled is False:
            if self.kernels:
                raise ConfigError("solver.kernels: true needs compiled C (solver.compiled is "
                                  "false)")
            return "vm"
        if self.kernels is False:
            return "casadi"
        gap = kernel_gap(shape, poses)
        if gap is not None and self.kernels:
            raise ConfigError(f"solver.kernels: true, but the point kernels do not cover "
                              f"{gap}; set solver.kernels: null (CasADi's code there) or false")
        if gap is not None or build.find_compiler() is None:
            return "casadi"
        return "kernels"

    def point_kernels(self, shape: ProblemShape) -> PointKernels | None:
        """The ``PointKernels`` of ``shape`` (any N), compiled on first use; None (with one
        warning) when their compile fails."""
        key = dataclasses.replace(shape, n_points=1)
        if key not in self._point_kernels:
            t0 = time.perf_counter()
            try:
                pk = PointKernels(key, build.find_compiler())
            except build.CompileError as err:  # CacheError among them
                warnings.warn(f"solver.kernels: the point kernels failed ({err}); running "
                              "CasADi's generated code instead", RuntimeWarning, stacklevel=2)
                pk = None
            else:
                if pk.compile_time_s > 0:
                    self.builds.append(Build("kernels", key.key(), shape.n_free, None,
                                             time.perf_counter() - t0))
            self._point_kernels[key] = pk
        return self._point_kernels[key]

    def prepare(self, shape: ProblemShape, poses: str) -> str:
        """Compile what ``problem(shape, ...)`` of any point count needs, where that is
        possible without N (the kernels); returns the backend."""
        kind = self.backend(shape, poses)
        if kind == "kernels" and self.point_kernels(shape) is None:
            kind = "casadi"
        return kind

    def problem(self, shape: ProblemShape, poses: str, exact_hessian: bool) -> Problem:
        """The problem of ``shape`` (``poses`` ``known`` or ``estimated``) on its backend;
        ``exact_hessian``: the solver will use the exact Hessian (CasADi's code compiles its
        library now)."""
        if self.prepare(shape, poses) == "kernels":
            return self.point_kernels(shape).problem(shape.n_points)
        base = ViewPathProblem(shape, poses=poses, coupling=self.coupling)
        problem = compile_problem(base, self.compiled, exact_hessian=exact_hessian)
        if problem is not base and problem.compile_time_s > 0:
            self.builds.append(Build("casadi", problem.cache_key, shape.n_free,
                                     shape.n_points, problem.compile_time_s))
        return problem
