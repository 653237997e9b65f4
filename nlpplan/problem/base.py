"""The problem's data types and evaluation protocol (what every problem implements).

``ProblemShape`` fixes the structure of a symbolic problem, ``ParamLayout`` the flat
parameter vector, ``ProblemData`` the numeric values of one solve; ``Problem`` is the
evaluation protocol the solvers use (implemented by ``viewpath.ViewPathProblem`` in CasADi's
virtual machine and by ``nlpplan.codegen.CompiledProblem`` as compiled C);
``BufferedFunction`` evaluates any of its Functions through one persistent buffer.
"""


from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError, SceneError
from nlpplan.model import cost as costs
from nlpplan.model import criteria
from nlpplan.model.camera import (
    ORIENTATION_DOF,
    ORIENTATIONS,
    PITCH_MARGIN,
    Intrinsics,
    check_rotation,
    heading_pitch_roll,
    pose_function,
)
from nlpplan.model.information import check_information_range, check_sigma, sym3_from_matrix
from nlpplan.model.rig import check_rig
from nlpplan.model.visibility_model import GLOBAL_PARAMS, N_POINT_PARAMS, check_params
from nlpplan.problem.terms.visibility import VISIBILITY_INSET, LogisticVisibility

SCALARS = ("alpha", "beta", "q", "offset", "sharpness", "sigma", "gamma")
# Entries of the solvers' parameter after the problem's: the cost scale 1 / C(w0) of the
# nlpsol-based solvers (IPOPT, SQP, the C export).
SOLVER_SCALARS = ("scale",)
# The 9-entry rotation parameters (vec of a 3 x 3 world-to-camera rotation), after n_eff.
ROTATIONS = ("start_rotation", "goal_rotation")


# The visibility models (``ProblemShape.visibility_model``): the field-of-view test alone, or
# times the learned detection probability (``model.visibility_model``).
VISIBILITY_MODELS = ("fov", "learned")

# Free waypoints of the look-at modes keep this fraction of |goal - start| from the
# interest point (ProblemShape.interest_margin, terms.clearance).
INTEREST_MARGIN = 1e-3


@dataclass(frozen=True)
class ProblemShape:
    """Everything that fixes the structure of the symbolic problem (and its compiled code).

    Parameters
    ----------
    n_points : N, points in the structure estimate.
    n_free : K, free waypoints between start and goal (M = K + 2 cameras).
    intrinsics : camera intrinsics (constants of the graph).
    up : world up vector.
    residual_form : "vector" (default) or "scalar" path residuals (see ``cost``).
    obstacles : obstacle objects (hashable). Soft ones (``hard`` false) add ``psi(x)`` to
        the cost (see ``cost.obstacle_residual``); hard ones add constraints that keep the
        margin on every whole segment (``constraints.obstacle_constraints``).
    segment_samples : interior samples per segment for the obstacle potential.
    parallelization : CasADi map parallelization, "serial" or "openmp".
    measure : per-point measure ``c_i`` of the criterion (``criteria.check_measure``)
        ("trace" for ``a-opt`` and ``relative-a``, "logdet" for ``d-opt``; see
        ``model.criteria``): the only part of the criterion that changes the graph.
    edge_inset : centre of the smooth visibility's logistic edges inside the image border
        [ramp widths], >= 0 (``information.visibility_weight``; default
        ``terms.visibility.VISIBILITY_INSET``, the planner's too).
    orientation : how the free cameras' rotations are parametrized, one of
        ``camera.ORIENTATIONS`` (default "look-at": no orientation variables; see
        ``model.camera``). The variables are ``x = [w (3K); theta]``, ``theta`` the
        ``orientation_dof`` angles [rad] of each oriented camera, camera after camera.
    pitch : the fixed pitch of ``yaw`` [rad] (positive looks up), ``|pitch| < pi/2``.
    pitch_limits : ``(lower, upper)`` pitch bounds of ``yaw-pitch`` [rad] (variable
        bounds), within ``(-pi/2, pi/2)``.
    goal_orientation : "look-at" (default: the goal camera looks at the interest point; in
        ``yaw`` and ``yaw-pitch`` as the mode's camera can: the look-at heading at the
        fixed pitch, or the look-at pitch clipped to the limits, zero roll),
        "free" (its orientation is a variable too, like the waypoints') or "given" (the
        parameter ``goal_rotation``, ``ProblemData.goal_rotation``); the start's is the
        current camera's (the parameter ``start_rotation``) and never a variable.
    turning : whether the graph has the turning cost ``gamma T`` (``cost.turning_cost``;
        off: ``gamma`` is ignored and the graph is the one without it).
    max_turn : the largest rotation angle between consecutive cameras [rad] (a constraint
        per segment, IPOPT and SQP), in (0, pi]; inf for none. Needs ``turning``.
    rig : the cameras of a multi-camera rig (``model.rig.RigCamera``), ``()`` for the one
        planning camera: the poses are then the body's and every camera is a view
        (``problem.views.rig_views``); the parameter ``sigma`` is the first camera's.
    interest_margin : the interest clearance's margin relative to ``|goal - start|``
        (``terms.clearance``: free waypoints of the look-at modes are kept that far from
        the interest point, where their rotations degenerate), >= 0; 0: no clearance term.
    visibility_model : "fov" (default: the field-of-view test, smooth or hard) or
        "learned": every view's weight times the point's detection probability
        (``model.visibility_model.detection_probability``), whose per-point parameters
        (``ParamLayout`` ``vis``, ``ProblemData.visibility_params``) and two globals
        (``far_coef``, ``axis_coef``) are parameters of the problem.
    """

    n_points: int
    n_free: int
    intrinsics: Intrinsics
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    residual_form: str = "vector"
    obstacles: tuple = ()
    segment_samples: int = 4
    parallelization: str = "serial"
    measure: str = "trace"
    edge_inset: float = VISIBILITY_INSET
    orientation: str = "look-at"
    pitch: float = 0.0
    pitch_limits: tuple[float, float] = (-1.2, 1.2)
    goal_orientation: str = "look-at"
    turning: bool = False
    max_turn: float = float("inf")
    rig: tuple = ()
    interest_margin: float = INTEREST_MARGIN
    visibility_model: str = "fov"

    def __post_init__(self):
        object.__setattr__(self, "rig", check_rig(self.rig))
        if self.visibility_model not in VISIBILITY_MODELS:
            raise ConfigError(f"visibility_model must be one of {VISIBILITY_MODELS}, got "
                              f"{self.visibility_model!r}")
        if not self.interest_margin >= 0:
            raise ConfigError(f"ProblemShape.interest_margin must be >= 0, got "
                              f"{self.interest_margin!r}", key="ProblemShape.interest_margin")
        if not self.edge_inset >= 0:
            raise ConfigError(f"ProblemShape.edge_inset must be >= 0, got {self.edge_inset!r}",
                              key="ProblemShape.edge_inset")
        if self.n_points < 1:
            raise ConfigError(f"ProblemShape.n_points must be >= 1, got {self.n_points}",
                              key="ProblemShape.n_points")
        if self.n_free < 1:
            raise ConfigError(f"ProblemShape.n_free must be >= 1, got {self.n_free}",
                              key="ProblemShape.n_free")
        if self.residual_form not in costs.RESIDUAL_FORMS:
            raise ConfigError(f"ProblemShape.residual_form must be one of "
                              f"{costs.RESIDUAL_FORMS}, got {self.residual_form!r}",
                              key="ProblemShape.residual_form")
        criteria.check_measure(self.measure)
        check_orientation(self.orientation, self.pitch, self.pitch_limits,
                          self.goal_orientation)
        object.__setattr__(self, "pitch", float(self.pitch))
        object.__setattr__(self, "pitch_limits", tuple(float(v) for v in self.pitch_limits))
        mt = float(self.max_turn)
        if not (mt == float("inf") or (np.isfinite(mt) and 0 < mt <= np.pi)):
            raise ConfigError(f"ProblemShape.max_turn must be an angle in (0, pi] rad or inf "
                              f"(none), got {self.max_turn!r}", key="ProblemShape.max_turn")
        if mt != float("inf") and not self.turning:
            raise ConfigError("ProblemShape.max_turn needs turning=True (the turn terms are in "
                              "the graph)", key="ProblemShape.max_turn")

    @property
    def visibility(self) -> LogisticVisibility:
        """The visibility model (``terms.visibility.LogisticVisibility`` at ``edge_inset``)."""
        return LogisticVisibility(self.edge_inset)

    @property
    def learned(self) -> bool:
        """Whether the views' weights carry the learned detection probability."""
        return self.visibility_model == "learned"

    @property
    def n_cameras(self) -> int:
        """M, cameras on the path including start and goal."""
        return self.n_free + 2

    @property
    def n_future(self) -> int:
        """F = K + 1 cameras whose images are still to be taken (free waypoints and goal)."""
        return self.n_free + 1

    @property
    def orientation_dof(self) -> int:
        """Orientation variables per oriented camera (0 for look-at)."""
        return ORIENTATION_DOF[self.orientation]

    @property
    def n_oriented(self) -> int:
        """Cameras with orientation variables: the K waypoints, and the goal when its
        orientation is free (0 for look-at)."""
        if self.orientation_dof == 0:
            return 0
        return self.n_free + (self.goal_orientation == "free")

    @property
    def n_theta(self) -> int:
        """Orientation variables in all."""
        return self.orientation_dof * self.n_oriented

    @property
    def n_variables(self) -> int:
        """Length of the variable vector ``x = [w; theta]``: 3K + ``n_theta``."""
        return 3 * self.n_free + self.n_theta

    def key(self) -> str:
        """Stable hash of the shape and the CasADi version (names generated code)."""
        text = repr((self, ca.__version__))
        if not self.rig:  # the keys of shapes without a rig are those before rigs
            text = text.replace(", rig=()", "")
        # and those of the field-of-view test those before the learned model
        text = text.replace(", visibility_model='fov'", "")
        return hashlib.sha256(text.encode()).hexdigest()[:16]


GOAL_ORIENTATIONS = ("look-at", "free", "given")
# Tolerance of the rotation checks (orthonormality, det 1, the roll and pitch of a given goal
# rotation in the yaw modes) [1, rad].
ROTATION_ATOL = 1e-6


def constraint_groups(shape: ProblemShape) -> list[tuple[str, str, slice]]:
    """The rows of ``Problem.constraints`` by what they keep, in order: ``(key, label,
    rows)`` with ``"bound"`` (the K ellipsoid sums), ``"obstacles[i]"`` for each hard
    obstacle (``i`` its index in ``shape.obstacles``; rows as
    ``constraints.obstacle_constraints`` writes them) and ``"max_turn"`` (the M - 1 turn
    measures). What the never-worse guard checks (in Python and in the C export)."""
    M, K = shape.n_cameras, shape.n_free
    groups, k = [("bound", "the ellipsoid bound", slice(0, K))], K
    for i, ob in enumerate(shape.obstacles):
        if not ob.hard:
            continue
        n = {"sphere": M - 1, "map": M - 1, "halfspace": K}.get(
            ob.kind, (M - 1) * (shape.segment_samples + 2))
        groups.append((f"obstacles[{i}]", f"hard obstacles[{i}] ({ob.kind})", slice(k, k + n)))
        k += n
    if np.isfinite(shape.max_turn):
        groups.append(("max_turn", "camera.max_turn", slice(k, k + M - 1)))
    return groups


def check_orientation(mode: str, pitch: float, limits, goal: str) -> None:
    """Raise ``ConfigError`` naming the bad orientation setting and what is accepted."""
    if mode not in ORIENTATIONS:
        raise ConfigError(f"ProblemShape.orientation must be one of {ORIENTATIONS}, got "
                          f"{mode!r}", key="ProblemShape.orientation")
    if goal not in GOAL_ORIENTATIONS:
        raise ConfigError(f"ProblemShape.goal_orientation must be one of {GOAL_ORIENTATIONS}, "
                          f"got {goal!r}", key="ProblemShape.goal_orientation")
    top = np.pi / 2 - PITCH_MARGIN
    if not (np.isfinite(pitch) and abs(pitch) < top):
        raise ConfigError(f"ProblemShape.pitch must be a finite angle in (-{top:.4f}, "
                          f"{top:.4f}) rad, got {pitch!r}", key="ProblemShape.pitch")
    lim = tuple(limits)
    ok = len(lim) == 2 and all(isinstance(v, (int, float)) and np.isfinite(v) for v in lim)
    if not (ok and -top < lim[0] < lim[1] < top):
        raise ConfigError("ProblemShape.pitch_limits must be [lower, upper] with "
                          f"-{top:.4f} < lower < upper < {top:.4f} rad, got {limits!r}",
                          key="ProblemShape.pitch_limits")


def check_goal_rotation(R, orientation: str, pitch: float, pitch_limits, up,
                        error=SceneError) -> np.ndarray:
    """The given goal rotation ``R`` (3 x 3 world-to-camera) checked for the orientation
    mode: a rotation (``camera.check_rotation``), and in the yaw modes one the camera can
    take (zero roll; ``yaw``: the pitch ``pitch``; ``yaw-pitch``: a pitch within
    ``pitch_limits``) [rad]; ``error`` naming what is wrong and what is accepted."""
    keys = ("ProblemShape.goal_orientation", "ProblemData.goal_rotation")
    if R is None:
        raise error("ProblemShape.goal_orientation given needs the goal rotation "
                    "(ProblemData.goal_rotation): a 3 x 3 world-to-camera rotation, got "
                    "none", key=keys)
    try:
        R = check_rotation(R, "ProblemData.goal_rotation", error, ROTATION_ATOL)
    except error as err:
        raise error(str(err), key=keys[1]) from None
    if orientation not in ("yaw", "yaw-pitch"):
        return R
    _, p, roll = heading_pitch_roll(R, up)
    lo, hi = (pitch, pitch) if orientation == "yaw" else tuple(pitch_limits)
    if abs(roll) > ROTATION_ATOL or not lo - ROTATION_ATOL <= p <= hi + ROTATION_ATOL:
        want = (f"pitch {pitch:.6g} rad (ProblemShape.pitch)" if orientation == "yaw"
                else f"pitch in [{lo:.6g}, {hi:.6g}] rad (ProblemShape.pitch_limits)")
        raise error(f"ProblemData.goal_rotation: ProblemShape.orientation {orientation} takes "
                    f"rotations of zero roll and {want}; the given one has roll {roll:.6g} "
                    f"rad and pitch {p:.6g} rad",
                    key=("ProblemData.goal_rotation", "ProblemShape.orientation",
                         "ProblemShape.pitch", "ProblemShape.pitch_limits"))
    return R


class ParamLayout:
    """Layout of the flat parameter vector: ``X`` (3N), ``L0`` (6N, SYM3 per point),
    ``start`` (3), ``goal`` (3), ``interest`` (3), then ``SCALARS``, the per-point criterion
    weights ``rho`` (N) and their normalizer ``n_eff`` (1), the start camera's rotation
    ``start_rotation`` (9) and the goal's ``goal_rotation`` (9) (world-to-camera 3 x 3,
    column-major: ``vec(R)``; the turning cost's first camera, and the goal camera with
    ``goal_orientation: given``), then the solvers' own ``SOLVER_SCALARS`` (the cost
    ``scale``). The criterion is ``U = (1/n_eff) sum_i rho_i c_i`` (``model.criteria``).
    With ``learned`` (the shape's learned visibility) the rotations are followed by the
    points' visibility parameters ``vis`` (7N, point after point,
    ``visibility_model.POINT_PARAMS``) and the globals ``far_coef``, ``axis_coef``.

    The problem's Functions take the first ``size`` entries (``p``); the nlpsol-based
    solvers and the C export take all ``solver_size`` (``[p; scale]``, see
    ``solver_symbols`` and ``solver_vector``). ``slices`` names every entry of both.
    """

    def __init__(self, n_points: int, learned: bool = False):
        self.n_points = n_points
        self.learned = bool(learned)
        sizes = [("X", 3 * n_points), ("L0", 6 * n_points), ("start", 3), ("goal", 3),
                 ("interest", 3)] + [(s, 1) for s in SCALARS] + [("rho", n_points),
                                                                ("n_eff", 1)] \
            + [(name, 9) for name in ROTATIONS]
        if self.learned:
            sizes += [("vis", N_POINT_PARAMS * n_points)] + [(g, 1) for g in GLOBAL_PARAMS]
        self.slices: dict[str, slice] = {}
        k = 0
        for name, n in sizes:
            self.slices[name] = slice(k, k + n)
            k += n
        self.size = k
        for name in SOLVER_SCALARS:
            self.slices[name] = slice(k, k + 1)
            k += 1
        self.solver_size = k

    def index(self, name: str) -> int:
        """Index of the one-entry parameter ``name`` (a scalar or a solver scalar)."""
        sl = self.slices[name]
        if sl.stop - sl.start != 1:
            raise KeyError(f"parameter {name!r} has {sl.stop - sl.start} entries, not one")
        return sl.start

    def pack(self, values: ProblemData, rotations) -> np.ndarray:
        """Flat numeric parameter vector of ``values`` (``size`` entries) with the start's
        and the goal's rotations ``rotations`` (two 3 x 3: ``Problem.pack`` resolves the
        defaults of ``values.start_rotation`` and ``values.goal_rotation``)."""
        p = np.empty(self.size)
        p[self.slices["X"]] = values.points.reshape(-1)
        p[self.slices["L0"]] = values.prior6.reshape(-1)
        for name in ("start", "goal", "interest"):
            p[self.slices[name]] = getattr(values, name)
        for name in SCALARS:
            p[self.slices[name]] = getattr(values, name)
        p[self.slices["rho"]] = values.weights()
        p[self.slices["n_eff"]] = values.normalizer()
        for name, R in zip(ROTATIONS, rotations, strict=True):
            p[self.slices[name]] = np.asarray(R, dtype=float).reshape(3, 3).ravel(order="F")
        if self.learned:
            params, globals_ = values.visibility()
            p[self.slices["vis"]] = params.reshape(-1)
            for name, v in zip(GLOBAL_PARAMS, globals_, strict=True):
                p[self.slices[name]] = v
        return p

    def solver_vector(self, p: np.ndarray, scale: float) -> np.ndarray:
        """The solvers' parameter ``[p; scale]`` (``solver_size`` entries) of ``p``."""
        out = np.empty(self.solver_size)
        out[: self.size] = p
        out[self.index("scale")] = scale
        return out

    def solver_symbols(self, p: ca.MX) -> tuple[ca.MX, ca.MX]:
        """``(ps, scale)``: the solvers' symbolic parameter ``[p; scale]`` of the problem's
        parameter symbol ``p`` (``p_sym``), and its scale entry."""
        if self.solver_size != self.size + 1 or self.index("scale") != self.size:
            raise AssertionError("the solver parameter is p followed by the scale")
        scale = ca.MX.sym("scale")
        return ca.vertcat(p, scale), scale


@dataclass
class ProblemData:
    """Numeric values of the parameters of one solve.

    Attributes
    ----------
    points : (N, 3) structure estimate [scene units].
    prior : (N, 3, 3) or (N, 6) prior information [1 / scene unit^2].
    start, goal, interest : (3,) positions [scene units].
    alpha : path weight [1 / scene unit^(q-2)]; beta : obstacle weight; q : path exponent;
    offset : path offset d [scene units]; sharpness : visibility sharpness [1/px];
    sigma : pixel noise [px]; gamma : turning weight (``cost.turning_cost``; used when the
    problem has the turning term) [1 / rad^2 in the units of C].
    point_weights : (N,) criterion weights ``rho_i >= 0`` (finite), or None: all 1. A point
        of weight 0 changes neither the cost nor any derivative (its residual is 0 with a
        zero Jacobian row); its position and prior still need to be finite and its prior
        positive definite: give a masked point any valid prior, e.g. the identity.
    n_effective : normalizer ``n_eff > 0`` of ``U = (1/n_eff) sum_i rho_i c_i``, or None: N
        (e.g. the number of points of weight 1 when the others are masked with 0).
    start_rotation : (3, 3) world-to-camera rotation of the start camera (the current
        camera's: the turning cost's first segment turns from it), or None: the start's
        look-at rotation towards ``interest``.
    goal_rotation : (3, 3) world-to-camera rotation of the goal camera, used with
        ``goal_orientation: given`` (needed then), ignored otherwise; None: the goal's
        look-at rotation.
    visibility_params : (N, 7) per-point parameters of the learned visibility model
        (``model.visibility_model.POINT_PARAMS``: unit mean observing direction, intercept,
        angle coefficient, mean log distance, scale coefficient), needed by a problem with
        ``visibility_model: learned``, ignored otherwise; None: none.
    visibility_globals : its two global coefficients ``(far_coef, axis_coef)``
        (``GLOBAL_PARAMS``), needed with ``visibility_params``.
    """

    points: np.ndarray
    prior: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    interest: np.ndarray
    alpha: float
    q: float = 2.0
    offset: float = 0.0
    beta: float = 1.0
    sharpness: float = 0.1
    sigma: float = 1.0
    point_weights: np.ndarray | None = None
    gamma: float = 0.0
    n_effective: float | None = None
    start_rotation: np.ndarray | None = None
    goal_rotation: np.ndarray | None = None
    visibility_params: np.ndarray | None = None
    visibility_globals: tuple[float, float] | None = None
    prior6: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=float).reshape(-1, 3)
        prior = np.asarray(self.prior, dtype=float)
        is_matrix = prior.shape[-2:] == (3, 3)
        self.prior6 = sym3_from_matrix(prior) if is_matrix else prior.reshape(-1, 6)
        for name in ("start", "goal", "interest"):
            setattr(self, name, np.asarray(getattr(self, name), dtype=float).reshape(3))
        # NaN-free costs: the closed-form traces overflow beyond these (SceneError)
        check_information_range(self.prior6)
        self.sigma = check_sigma(self.sigma)
        n = self.points.shape[0]
        if self.point_weights is not None:
            rho = np.asarray(self.point_weights, dtype=float)
            if rho.shape != (n,):
                raise SceneError(f"point_weights must have one entry per point ({n}), got "
                                 f"shape {rho.shape}")
            if not np.all(np.isfinite(rho) & (rho >= 0)):
                i = int(np.flatnonzero(~(np.isfinite(rho) & (rho >= 0)))[0])
                raise SceneError(f"point_weights must be finite and >= 0, got {rho[i]!r} at "
                                 f"point {i}")
            self.point_weights = rho
        if self.n_effective is not None:
            n_eff = float(self.n_effective)
            if not (np.isfinite(n_eff) and n_eff > 0):
                raise SceneError(f"n_effective must be a finite number > 0, got {n_eff!r}")
            self.n_effective = n_eff
        for name in ROTATIONS:
            R = getattr(self, name)
            if R is not None:
                setattr(self, name, check_rotation(R, name, SceneError, ROTATION_ATOL))
        if self.visibility_params is not None:
            self.visibility_params = check_params(self.visibility_params, n)
            g = np.asarray(self.visibility_globals if self.visibility_globals is not None
                           else (), dtype=float).reshape(-1)
            if g.shape != (len(GLOBAL_PARAMS),) or not np.all(np.isfinite(g)):
                raise SceneError(f"visibility_globals must be {len(GLOBAL_PARAMS)} finite "
                                 f"numbers {GLOBAL_PARAMS} with visibility_params, got "
                                 f"{self.visibility_globals!r}")
            self.visibility_globals = (float(g[0]), float(g[1]))

    def visibility(self) -> tuple[np.ndarray, tuple[float, float]]:
        """``(visibility_params, visibility_globals)``; ``SceneError`` when there are none
        (a problem with the learned visibility model needs them)."""
        if self.visibility_params is None:
            raise SceneError("the learned visibility model needs the points' visibility "
                             "parameters (ProblemData.visibility_params, (N, 7), and "
                             "visibility_globals); fit them from the map's observations "
                             "(scenes.visibility_evidence.fit_visibility) or use the "
                             "field-of-view model")
        return self.visibility_params, self.visibility_globals

    def weights(self) -> np.ndarray:
        """The criterion weights ``rho`` (N): ``point_weights``, or all 1."""
        n = self.points.shape[0]
        return np.ones(n) if self.point_weights is None else self.point_weights

    def normalizer(self) -> float:
        """The normalizer ``n_eff``: ``n_effective``, or N."""
        return float(self.points.shape[0] if self.n_effective is None else self.n_effective)


class BufferedFunction:
    """A CasADi Function of ``(w, p)`` evaluated through one persistent buffer.

    A plain call allocates the work memory on every call (the exact Hessian's is tens of MB
    at benchmark sizes, page-faulted each time: see benchmarks/README.md) and converts the
    arguments to DM; here ``w``, ``p`` and the outputs are numpy arrays the buffer reads and
    writes in place. Needs dense inputs and outputs (``usable``). The outputs are
    overwritten by the next call: copy what you keep.
    """

    def __init__(self, f: ca.Function):
        self.w = np.zeros(f.nnz_in(0))
        self.p = np.zeros(f.nnz_in(1))
        self.out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._buf, self._eval = f.buffer()  # the buffer must outlive its trigger
        self._buf.set_arg(0, memoryview(self.w))
        self._buf.set_arg(1, memoryview(self.p))
        for i, o in enumerate(self.out):
            self._buf.set_res(i, memoryview(o))

    @staticmethod
    def usable(f: ca.Function) -> bool:
        """Whether ``f`` has the two dense inputs and dense outputs a buffer needs."""
        return (f.n_in() == 2 and all(f.sparsity_in(i).is_dense() for i in range(2))
                and all(f.sparsity_out(i).is_dense() for i in range(f.n_out())))

    def __call__(self, x) -> list[np.ndarray]:
        self.w[:] = x
        self._eval()
        if self._buf.ret():
            raise RuntimeError(f"evaluation failed (return code {self._buf.ret()})")
        return self.out


def numeric_evaluator(f: ca.Function, p: np.ndarray, buffer: BufferedFunction | None = None):
    """``x -> [outputs]`` of ``f(x, p)`` as flat numpy arrays (column-major): through
    ``buffer`` (a ``BufferedFunction`` of ``f``) when given, else plain DM calls."""
    if buffer is None:
        pd = ca.DM(p)
        return lambda x: [np.asarray(v).ravel(order="F") for v in f(ca.DM(x), pd)]
    buffer.p[:] = p
    return buffer


def _function_property(name: str, doc: str) -> property:
    def get(self) -> ca.Function:
        return self.function(name)

    get.__doc__ = doc
    return property(get)


LOOK_AT_MEMO = 64  # endpoint look-at rotations a problem keeps (``endpoint_rotations``)


class Problem(ABC):
    """The evaluation protocol of the view-path NLP, what every solver uses.

    Implemented by ``ViewPathProblem`` (CasADi Functions in the virtual machine) and by
    ``nlpplan.codegen.CompiledProblem`` (the same Functions compiled to C). Every
    evaluation is a CasADi Function of ``(w, p)`` (``w``: 3K free waypoints, ``p``:
    ``layout.size`` parameters), callable on numbers and on symbols alike; an
    implementation provides them through ``function(name)`` for every name in
    ``FUNCTIONS``.

    Attributes every implementation sets
    ------------------------------------
    shape : ProblemShape; layout : ParamLayout.
    n_residuals, n_constraints : lengths of ``r`` and of ``e``.
    w_sym, p_sym : the MX symbols the symbolic NLP is written in.
    C_expr, e_expr : the cost and the constraints in ``w_sym, p_sym`` (the symbolic NLP,
        for solvers that differentiate it).
    path_terms : SX Function ``(w, start, goal, q, offset)`` of the path terms.
    future_poses : SX Function ``(x, start, goal, c, goal_R) -> (Pf, Rf, J)`` of the
        future cameras' positions and rotations (see ``viewpath``; ``goal_R`` the 9 entries
        of the ``goal_rotation`` parameter).
    initial_function : SX Function ``(w, start, goal, c) -> x``: the waypoints ``w`` (3K)
        completed with the orientation variables of the look-at cameras there
        (``camera.look_at_angles``; pitches clipped to the limits); ``x = w`` for look-at.
    """

    # Evaluation Functions, by name: see the properties of the same names.
    FUNCTIONS = ("cost", "residual", "residual_jac", "gradient", "gn_hessian", "hessian",
                 "constraint_hessian", "constraints", "evaluate_hard")
    compiled = False  # whether the Functions run as compiled C
    # Evaluations beyond ``FUNCTIONS`` that ``function`` and ``buffered`` also take, for the
    # solvers that can use them: ``"lm_normal"``, LM's normal equations ``|r|^2, Jr^T r,
    # Jr^T Jr`` in one pass (the point kernels' ``KernelProblem``).
    EXTRA_FUNCTIONS: tuple[str, ...] = ()
    # Whether the future poses are estimated with the points (the marginal U): what the
    # pose-aware solver paths (paper-lm's residual, the C export's data) switch on.
    pose_aware = False
    # The mapped per-point Functions by name that a problem with numpy callbacks calls (the
    # estimated-pose term's numpy coupling): what ``codegen`` compiles for it; empty else.
    leaves: Mapping[str, ca.Function] = MappingProxyType({})
    # The attributes every implementation sets (a compiled problem takes all of its base's).
    ATTRIBUTES = ("shape", "layout", "n_residuals", "n_constraints", "w_sym", "p_sym",
                  "C_expr", "e_expr", "path_terms", "future_poses", "initial_function",
                  "pose_aware", "cache_key", "build_time_s")

    shape: ProblemShape
    layout: ParamLayout
    n_residuals: int
    n_constraints: int
    w_sym: ca.MX
    p_sym: ca.MX
    C_expr: ca.MX
    e_expr: ca.MX
    path_terms: ca.Function
    future_poses: ca.Function
    initial_function: ca.Function
    build_time_s: float

    @property
    def cache_key(self) -> str:
        """Key of the compiled code of this problem: its shape's (``ProblemShape.key``); a
        problem whose Functions differ for the same shape names its own."""
        return self.shape.key()

    @abstractmethod
    def function(self, name: str) -> ca.Function:
        """The evaluation Function ``name`` (one of ``FUNCTIONS``)."""

    @property
    @abstractmethod
    def objective(self) -> ca.MX:
        """The cost ``C`` as an nlpsol objective in ``w_sym, p_sym``."""

    @property
    @abstractmethod
    def nlpsol_options(self) -> dict:
        """Options an nlpsol on ``objective`` needs (merged into the solvers' own)."""

    cost = _function_property("cost", "``C, U, D, Phi = cost(w, p)`` (smooth visibility).")
    residual = _function_property("residual", "``r = residual(w, p)`` with ``|r|^2 = C``.")
    residual_jac = _function_property(
        "residual_jac", "``r, Jr = residual_jac(w, p)`` (``Jr`` dense ``len(r) x 3K``).")
    gradient = _function_property("gradient", "``C, g = gradient(w, p)``, ``g = 2 Jr^T r``.")
    gn_hessian = _function_property(
        "gn_hessian", "``H = gn_hessian(w, p)``: Gauss-Newton ``2 Jr^T Jr`` (3K x 3K).")
    hessian = _function_property("hessian", "``H = hessian(w, p)``: exact Hessian of ``C``.")
    constraint_hessian = _function_property(
        "constraint_hessian", "``H = constraint_hessian(w, p, lam_g)``: Hessian of "
        "``lam_g . e``.")
    constraints = _function_property(
        "constraints", "``e, Je = constraints(w, p)``: ellipsoid sums, then the hard "
        "obstacle constraints, and their Jacobian.")
    evaluate_hard = _function_property(
        "evaluate_hard", "``U, traces, D, Phi, criterion, values = evaluate_hard(w, p)``: hard "
        "visibility (``U`` the mean trace over the points of positive weight).")

    def with_points(self, n_points: int) -> Problem | None:
        """This problem's formulas on ``n_points`` points where that builds and compiles
        nothing (the point kernels' ``KernelProblem``), else None: what the report of a
        ``cost.subset`` plan evaluates all points with."""
        return None

    def buffered(self, name: str) -> BufferedFunction | None:
        """A new ``BufferedFunction`` of the Function ``name``, or None where a buffer
        cannot evaluate it (sparse inputs or outputs)."""
        f = self.function(name)
        return BufferedFunction(f) if BufferedFunction.usable(f) else None

    def evaluate(self, name: str, x, p) -> list[np.ndarray]:
        """The outputs of the Function ``name`` at the variables ``x`` and the packed
        parameters ``p`` (numpy or DM) as flat numpy arrays (copies; a matrix column-major):
        through one ``buffered`` evaluator per name kept by the problem, so that ``p`` is
        copied into its buffer, not converted to a DM on every call (at 10^4 points that
        conversion cost more than the point kernels' evaluation); a plain call where no
        buffer applies. What the planner's guard, report and continuation evaluate with."""
        cache = self.__dict__.setdefault("_evaluators", {})
        if name not in cache:
            cache[name] = self.buffered(name)
        buf = cache[name]
        x = np.asarray(x, dtype=float).ravel()
        if buf is None:
            return [np.asarray(v, dtype=float).ravel(order="F")
                    for v in self.function(name)(ca.DM(x), ca.DM(p))]
        buf.p[:] = np.asarray(p, dtype=float).ravel()
        return [o.copy() for o in buf(x)]

    # ----------------------------------------------------------------- helpers
    def pack(self, data: ProblemData) -> np.ndarray:
        """Flat parameter vector; checks that ``data`` has this problem's size."""
        n = self.shape.n_points
        if data.points.shape[0] != n or data.prior6.shape[0] != n:
            raise SceneError(
                f"problem built for {self.shape.n_points} points, got points "
                f"{data.points.shape} and prior {data.prior6.shape}"
            )
        return self.layout.pack(data, self.endpoint_rotations(data))

    def endpoint_rotations(self, data: ProblemData) -> tuple[np.ndarray, np.ndarray]:
        """``(R_start, R_goal)`` (3 x 3 each) the parameters carry: ``data``'s, or the
        look-at rotations (guarded, unchecked) where it has none; the goal's checked
        against the shape with ``goal_orientation: given`` (``check_goal_rotation``)."""
        pose = pose_function(self.shape.up)
        # a plan asks for the same endpoints' rotations a dozen times (each pack, report,
        # guard candidate): each pair is computed once (a CasADi call costs 0.1 ms)
        memo = self.__dict__.setdefault("_look_at", {})

        def look(p):
            key = (np.asarray(p, float).tobytes(), np.asarray(data.interest, float).tobytes())
            if key not in memo:
                if len(memo) >= LOOK_AT_MEMO:
                    memo.clear()
                memo[key] = np.asarray(pose(p, data.interest)).reshape(3, 3, order="F")
            return memo[key].copy()

        R0 = look(data.start) if data.start_rotation is None else data.start_rotation
        if self.shape.goal_orientation == "given":
            sh = self.shape
            return R0, check_goal_rotation(data.goal_rotation, sh.orientation, sh.pitch,
                                           sh.pitch_limits, sh.up)
        return R0, look(data.goal) if data.goal_rotation is None else data.goal_rotation

    def constraint_upper(self, bound: float) -> np.ndarray:
        """Upper bounds of ``constraints``: ``L`` for the ellipsoid sums, 0 for the hard
        obstacle constraints, ``turn_measure(max_turn)`` for the M - 1 turns when
        ``shape.max_turn`` is finite (they come last; lower bounds are all ``-inf``)."""
        ub = np.zeros(self.n_constraints)
        ub[: self.shape.n_free] = bound
        if np.isfinite(self.shape.max_turn):
            ub[self.n_constraints - (self.shape.n_cameras - 1):] = \
                costs.turn_measure_of_angle(self.shape.max_turn)
        return ub

    def constraint_is_length(self) -> np.ndarray:
        """Which rows of ``constraints`` are lengths [scene units] (the ellipsoid sums, the
        hard obstacles), as opposed to the turn rows (an angle measure, last, with a finite
        ``shape.max_turn``): ``solvers.units`` divides the lengths by the solve's length."""
        rows = np.ones(self.n_constraints, dtype=bool)
        for key, _, group in constraint_groups(self.shape):
            if key == "max_turn":
                rows[group] = False
        return rows

    @property
    def n_variables(self) -> int:
        """Length of the variable vector ``x = [w (3K); theta]``."""
        return self.shape.n_variables

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of the variables (``n_variables``): unbounded but for the
        pitch of ``yaw-pitch``, kept within ``shape.pitch_limits`` [rad]."""
        n = self.shape.n_variables
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        if self.shape.orientation == "yaw-pitch":
            pitch = slice(3 * self.shape.n_free + 1, n, 2)
            lo[pitch], hi[pitch] = self.shape.pitch_limits
        return lo, hi

    def initial_variables(self, w, data: ProblemData) -> np.ndarray:
        """The full variable vector from ``w``: ``w`` itself when it has
        ``n_variables`` entries, else waypoints (3K) completed with the orientation
        variables closest to the look-at cameras there (``initial_function``)."""
        sh = self.shape
        w = np.asarray(w, dtype=float).reshape(-1)
        if w.size == sh.n_variables or w.size != 3 * sh.n_free:
            return w
        x = self.initial_function(w, data.start, data.goal, data.interest)
        return np.asarray(x, dtype=float).ravel()

    def rotations(self, x, data: ProblemData) -> np.ndarray:
        """World-to-camera rotations (M, 3, 3), start to goal, of the cameras of ``x``
        (waypoints alone for look-at, else the full ``[w; theta]``): the start's is
        ``data.start_rotation`` (None: its look-at rotation, guarded, unchecked), the others
        those the problem optimizes (the goal's the given one with ``goal_orientation:
        given``)."""
        x = self.initial_variables(x, data)
        R0, RG = self.endpoint_rotations(data)
        _, Rf, _ = self.future_poses(x, data.start, data.goal, data.interest,
                                     RG.ravel(order="F"))
        Rf = np.asarray(Rf).reshape(9, -1, order="F")
        Rs = np.column_stack([R0.ravel(order="F"), Rf])
        return Rs.T.reshape(-1, 3, 3).transpose(0, 2, 1)

    def straight_waypoints(self, start, goal) -> np.ndarray:
        """Free waypoints of the equally spaced straight path (3K)."""
        t = np.arange(1, self.shape.n_free + 1) / (self.shape.n_free + 1)
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        return (start[None, :] + t[:, None] * (goal - start)[None, :]).reshape(-1)

    def path(self, w, start, goal) -> np.ndarray:
        """Full path (M, 3), start to goal, from the free waypoints ``w``."""
        w = np.asarray(w, float).reshape(-1)[: 3 * self.shape.n_free]
        return np.vstack([np.asarray(start, float).reshape(1, 3), w.reshape(-1, 3),
                          np.asarray(goal, float).reshape(1, 3)])




class SymbolicProblem(Problem):
    """A problem whose Functions are CasADi Functions run by CasADi's virtual machine,
    kept in ``_functions`` by name, with the symbolic cost ``C_expr`` as the nlpsol
    objective (``viewpath.ViewPathProblem``, ``marginal.MarginalViewPathProblem``)."""

    _functions: dict[str, ca.Function]

    def function(self, name: str) -> ca.Function:
        return self._functions[name]

    @property
    def objective(self) -> ca.MX:
        """The symbolic cost ``C_expr`` (CasADi differentiates it where asked)."""
        return self.C_expr

    @property
    def nlpsol_options(self) -> dict:
        return {}
