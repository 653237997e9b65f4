"""Online planning: a session that maps as images arrive and plans after each one.

``Session(planner_options, session_options)``: ``add_image(image_id, R, center,
observations)`` adds an image with its pose (``R`` world-to-camera, ``center`` in the
world) and its keypoints by point id; the map grows (``session_map.PointMap``: triangulation,
bundle adjustment, outliers dropped, priors from the images that really observed each
point); ``plan()`` plans from the last image's centre to the goal and returns a ``Plan``.
With ``cost.poses: estimated`` (``PlannerOptions.poses``) an added pose is a measurement
with the prior ``cost.pose_prior_sigma`` (unless added ``known=True``), the map's adjustment
estimates the poses with the points (gtsam, extra ``nlpplan[slam]``), the priors are the
points' marginals, and the plans are pose-aware (``problem.marginal``), starting from the
estimated pose of the last image. ``Session.from_options`` of a config lives in
``nlpplan.app.options`` (``session_options``).

Rigs (``PlannerOptions.rig``): every image is added with the pose of the camera that took
it and ``camera=k``, its index in the rig (its intrinsics are the rig's); the session keeps
the body pose of each image (``rig.body_pose``) and plans from the body pose of the last
image added (add the images of one body pose in any order: their body poses agree). A plan's
path and rotations are the body's; ``Plan.rig_views`` gives every camera's pose.

Horizons (``SessionOptions.horizon``). ``shrinking`` (the receding loop's): the first plan
after the goal is set has K = ``PlannerOptions.waypoints`` free waypoints, each image added
after a plan removes one; with none left the plan is the segment to the goal (status
``goal``). ``fixed``: K waypoints ``spacing`` apart towards a target on the line to the
goal, ``(K + 1) spacing`` ahead, until the goal is within that reach; then the goal is the
target with ``ceil(distance / spacing) - 1`` waypoints, and within one spacing the plan is
the segment to the goal. ``spacing`` defaults to the distance at the goal's setting over
K + 1.

Visibility (``PlannerOptions.visibility.model``). ``learned``: the map keeps the model's
evidence as images arrive and refits it (``map_evidence``); each plan uses the map's model
of that moment, or the field-of-view test while the fit lacks evidence
(``session_visibility``: ``Plan.visibility``, ``Plan.visibility_note``). ``fov``: the
field-of-view test, never fitted.

Compiles. The problems are built for capacity buckets of N (``buckets``): one ``Planner``
per bucket, each caching its problem per K, so a map that grows builds one shape per
(bucket, K) touched, and a step builds at most one shape (its own bucket and K). Building
blocks that step (2-3 s for a new shape, 0.1-0.2 s from the compile cache); every
``Plan`` reports whether it built one and how long it took. The solve itself obeys
``solver.time_limit`` (an anytime result with its status).

Compiles (``planners``). On the point kernels (the default where they cover the problem:
known poses, look-at cameras) the point count is a runtime value: every plan is on exactly
the map's points, each K compiles once, and ``warm_up()`` compiles every K the horizon
can need before the first plan, so no step blocks on a compile. Elsewhere the problems are
built for capacity buckets of N (``buckets``): one ``Planner`` per bucket, each caching its
problem per K, so a map that grows builds one shape per (bucket, K) touched, and a step
builds at most one shape (its own bucket and K), blocking that step (2-3 s for a new shape,
0.1-0.2 s from the compile cache). Every ``Plan`` reports whether it built something and
how long it took. The solve itself obeys ``solver.time_limit`` (an anytime result with
its status).

Warm starts (``step.warm_start``, the receding loop's too): the previous plan's free
waypoints and orientation variables, the first dropped when K fell by one, kept when K and
the target are unchanged, otherwise the previous path (from the new centre through its
remaining waypoints to the new target) resampled at K equal arc-length steps: across
buckets and K alike. A plan of the same K and visibility model as the one before also
reuses that solve's result (``Planner.plan``'s ``warm``: LM's damping and last Hessian,
IPOPT's multipliers).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from nlpplan.errors import DegeneratePoseError, SessionError
from nlpplan.loop.buckets import bucket_size, pad_data
from nlpplan.loop.planners import SessionPlanners
from nlpplan.loop.session_map import MapOptions, PointMap, checked_sigma
from nlpplan.loop.session_visibility import (
    fov_options,
    plan_model,
    target_information,
    visibility_data,
)
from nlpplan.loop.step import plan_step, warm_positions
from nlpplan.loop.step import warm_start as next_start
from nlpplan.model.camera import check_pose, check_rotation, rotation_numeric
from nlpplan.model.cost import total_cost
from nlpplan.model.information import trace_inv_sym3_array
from nlpplan.model.rig import body_pose, rig_poses
from nlpplan.planner import Planner, PlannerOptions
from nlpplan.problem.base import ROTATION_ATOL
from nlpplan.scenes.base import CENTROID, interest_point
from nlpplan.solvers import SolveResult

HORIZONS = ("shrinking", "fixed")
# Point ids are stored as int64 (``PointMap.ids``).
POINT_ID_MIN, POINT_ID_MAX = -(2**63), 2**63 - 1


@dataclass(frozen=True)
class SessionOptions:
    """Map management, horizon and buckets of a ``Session`` (the camera, weights, bound and
    solver are the ``PlannerOptions``).

    Attributes
    ----------
    goal : (3,) goal [scene units].
    horizon : one of ``HORIZONS`` (see the module notes).
    spacing : waypoint spacing of the ``fixed`` horizon [scene units]; None: the distance
        to the goal when it is set over K + 1.
    interest : ``"centroid"`` of the current map or a fixed (3,) point [scene units].
    map : ``session_map.MapOptions`` (min_views, min_parallax_deg, max_reprojection_px).
    bucket_base, bucket_growth : bucket sizes ``ceil(base * growth^k)`` (see ``buckets``).
    """

    goal: tuple[float, float, float]
    horizon: str = "shrinking"
    spacing: float | None = None
    interest: str | tuple[float, float, float] = CENTROID
    map: MapOptions = MapOptions()
    bucket_base: int = 256
    bucket_growth: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "goal", _vector3(self.goal, "goal"))
        if self.horizon not in HORIZONS:
            raise SessionError(f"horizon must be one of {HORIZONS}, got {self.horizon!r}")
        if self.spacing is not None and not (np.isfinite(self.spacing) and self.spacing > 0):
            raise SessionError(f"spacing must be a number > 0 [scene units] or None, got "
                               f"{self.spacing!r}")
        if not isinstance(self.interest, str):
            object.__setattr__(self, "interest", _vector3(self.interest, "interest"))
        elif self.interest != CENTROID:
            raise SessionError(f"interest must be {CENTROID!r} or a 3-vector, got "
                               f"{self.interest!r}")
        if not isinstance(self.map, MapOptions):
            raise SessionError(f"map must be a MapOptions, got {type(self.map).__name__}")
        bucket_size(1, self.bucket_base, self.bucket_growth)  # validates both


@dataclass
class Plan:
    """One plan of a session.

    Attributes
    ----------
    path : (M, 3) cameras, the current centre first, the target (goal or horizon end)
        last [scene units]; rotations : (M, 3, 3) world-to-camera (the first the current
        image's, the others looking at the interest point).
    uncertainty U, path_cost D, cost C : hard-visibility report over the N map points.
    start_cost : C of the initial path (the warm start); improved : ``cost <= start_cost``
        (if not, ``path`` is the initial path).
    status, iterations, solve_time_s [s] : of the solve (status ``goal``: nothing to plan).
    n_points N, bucket B, n_free K, compiled : whether this step built a problem shape,
    compile_s : how long that took [s]; target : (3,) the path's end; interest : (3,).
    theta : the plan's orientation variables [rad] (``camera.orientation`` other than
        look-at; None otherwise): the next plan's warm start.
    rig_views : with a rig (``path``, ``rotations`` the body's): per pose on the path a list
        over the rig's cameras of ``(R world-to-camera, centre)``; None otherwise.
    visibility : the model the plan was made and reported with, ``"fov"`` or ``"learned"``
        (``session_visibility``); visibility_note : why ``fov`` when ``learned`` was asked
        for, or where the learned weights come from ("" for ``fov`` asked for).
    """

    path: np.ndarray
    rotations: np.ndarray
    uncertainty: float
    path_cost: float
    cost: float
    start_cost: float
    improved: bool
    status: str
    iterations: int
    solve_time_s: float
    n_points: int
    bucket: int
    n_free: int
    compiled: bool
    compile_s: float
    target: np.ndarray
    interest: np.ndarray
    theta: np.ndarray | None = None
    rig_views: list | None = None
    visibility: str = "fov"
    visibility_note: str = ""

    def to_dict(self) -> dict:
        out = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
               for k, v in self.__dict__.items() if k != "rig_views"}
        if self.rig_views is not None:
            out["rig_views"] = [[{"rotation": R.tolist(), "centre": c.tolist()}
                                 for R, c in views] for views in self.rig_views]
        return out


def _vector3(v, what: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise SessionError(f"{what} must be 3 finite numbers [scene units], got {v!r}")
    return tuple(float(x) for x in a)


class Session:
    """An online mapping and planning session (see the module notes).

    Parameters
    ----------
    planner_options : PlannerOptions (camera, sigma, weights, bound, solver, waypoints K).
    options : SessionOptions (goal, horizon, map management, buckets).
    """

    def __init__(self, planner_options: PlannerOptions, options: SessionOptions):
        if not isinstance(planner_options, PlannerOptions):
            raise SessionError("Session takes PlannerOptions first, got "
                               f"{type(planner_options).__name__}")
        if not isinstance(options, SessionOptions):
            raise SessionError(f"Session takes SessionOptions second, got "
                               f"{type(options).__name__}")
        self.planner_options = planner_options
        self.options = options
        estimated = planner_options.poses.estimated
        self.map = PointMap(planner_options.intrinsics, float(planner_options.sigma),
                            options.map,
                            tuple(planner_options.poses.prior_sigma) if estimated else None)
        # the planners of the options' visibility model, and the field-of-view fallback's
        # of a learned session while its map lacks evidence (``session_visibility``)
        self.planners = SessionPlanners(planner_options, options.bucket_base,
                                        options.bucket_growth)
        self._fallback: SessionPlanners | None = None
        self.visibility = None  # the map's learned model at the last plan (learned asked)
        self._previous: Plan | None = None
        # the last solve's result and its (model, K): the next solve of the same reuses its
        # damping and last Hessian (LM; IPOPT its multipliers)
        self._previous_solve: tuple[str, int, SolveResult] | None = None
        self._bodies: list[tuple[np.ndarray, np.ndarray]] = []  # body pose of each image
        self.set_goal(options.goal)

    @property
    def n_points(self) -> int:
        return self.map.n_points

    @property
    def n_images(self) -> int:
        return len(self.map.centres)

    def set_goal(self, goal) -> None:
        """A new goal [scene units]: the shrinking horizon restarts at K, the fixed one's
        default spacing is taken from the current centre (when there is one)."""
        self.goal = np.array(_vector3(goal, "goal"))
        self._moves = 0
        self._planned_since_goal = False
        self._goal_from = self._current()[1] if self._bodies else None

    def add_image(self, image_id, R, center, observations: Mapping,
                  known: bool | None = None, camera=None) -> dict:
        """Add an image with its pose and keypoints; the map is updated.

        Parameters
        ----------
        image_id : the caller's id of the image (hashable, unique in the session).
        R : (3, 3) world-to-camera rotation (orthonormal, det +1).
        center : (3,) camera centre in the world [scene units].
        observations : mapping point id (int) -> pixel (u, v) [px].
        known : whether the pose is exact (held fixed) or a measurement with the prior
            ``cost.pose_prior_sigma`` (estimated with the points); None: known with
            ``cost.poses: known``, a measurement with ``estimated``.
        camera : the ``Intrinsics`` of the camera that took the image (several cameras:
            each image its own); None: the planning camera (``PlannerOptions.intrinsics``);
            with a rig, the index of the rig's camera that took it (see the module notes).

        Everything is checked before anything is recorded: a refused image leaves the
        session as it was.

        Returns
        -------
        dict: ``entered``, ``dropped`` (points this image added to / removed from the map),
        ``observed`` (its keypoints), ``rms_px`` (the adjustment's RMS [px]), ``n_points``.
        """
        R, center, obs = _check_image(self, image_id, R, center, observations)
        body, camera, sigma = _rig_camera(self.planner_options.rig, camera, R, center)
        camera, sigma = self.map.check_camera(camera), checked_sigma(self.map, sigma)
        if self._planned_since_goal:
            self._moves += 1
        if self._goal_from is None:
            self._goal_from = np.asarray(body[1], float)
        if known is None:
            known = self.map.pose_prior_sigma is None
        info = self.map.add(image_id, R, center, obs, bool(known), camera, sigma)
        self._bodies.append(body)
        info["n_points"] = self.map.n_points
        return info

    def _current(self) -> tuple[np.ndarray, np.ndarray]:
        """The body pose ``(R, centre)`` of the last image (the camera's without a rig)."""
        return tuple(np.asarray(v, float) for v in self._bodies[-1])

    # ------------------------------------------------------------------ planning
    @property
    def builds(self) -> list[tuple[int, int, float]]:
        """Every build, ``(bucket, K, seconds)`` (bucket 0: the point kernels, any N), the
        options' visibility model's, then the field-of-view fallback's."""
        more = self._fallback.builds if self._fallback is not None else []
        return self.planners.builds + more

    def planners_of(self, model: str | None = None) -> SessionPlanners:
        """The ``SessionPlanners`` of the visibility ``model`` (None: the options')."""
        o = self.planner_options
        if model is None or model == o.visibility.model:
            return self.planners
        if self._fallback is None:
            self._fallback = SessionPlanners(fov_options(o), self.options.bucket_base,
                                             self.options.bucket_growth)
        return self._fallback

    def planner(self, n_points: int, model: str | None = None, K: int = 1) -> Planner:
        """The planner of a plan on ``n_points`` points (or a bucket's capacity) with K
        free waypoints and the visibility ``model`` (None: the options')."""
        return self.planners_of(model).planner(n_points, K)[0]

    def warm_up(self) -> float:
        """Build every problem a plan can need (every K from 1 to ``waypoints``) now: on the
        kernels all map sizes, else the current map's bucket (none while the map is empty);
        a learned session also its field-of-view fallback's. Returns the seconds it took."""
        Ks = range(1, int(self.planner_options.waypoints) + 1)
        seconds = self.planners.warm_up(self.n_points, Ks)
        if self.planner_options.visibility.model != "fov":
            seconds += self.planners_of("fov").warm_up(self.n_points, Ks)
            self.planners.warmed = {"seconds": seconds, "n_builds": len(self.builds)}
        return seconds

    def horizon(self, current: np.ndarray) -> tuple[int, np.ndarray]:
        """``(K, target)`` of a plan from ``current`` (K = 0: only the segment is left)."""
        K0 = int(self.planner_options.waypoints)
        if self.options.horizon == "shrinking":
            return max(K0 - self._moves, 0), self.goal
        d = float(np.linalg.norm(self.goal - current))
        s = self.options.spacing
        if s is None:
            base = self._goal_from if self._goal_from is not None else current
            s = max(float(np.linalg.norm(self.goal - base)), d) / (K0 + 1)
        if d <= s:
            return 0, self.goal
        if d <= (K0 + 1) * s:
            return min(K0, max(math.ceil(d / s) - 1, 1)), self.goal
        return K0, current + (K0 + 1) * s * (self.goal - current) / d

    def plan(self) -> Plan:
        """Plan from the last image's centre (see the module notes); ``SessionError`` before
        the map has a point."""
        if not self.map.n_points:
            raise SessionError(f"plan(): the map is empty ({self.n_images} image(s) added; a "
                               f"point enters once {self.options.map.min_views} images see it "
                               f"with {self.options.map.min_parallax_deg} deg of parallax)")
        current_R, current = self._current()
        K, target = self.horizon(current)
        X, prior = self.map.points, self.map.prior
        interest = interest_point(self.options.interest, X)
        _check_target(target, interest, self.planner_options)
        model, note, self.visibility = plan_model(self.planner_options, self.map)
        planners = self.planners_of(model)
        planner, B = planners.planner(X.shape[0], K)
        # the turning cost turns from the last image's actual rotation (add_image's R)
        learned = self.visibility if model == "learned" else None
        data = planner.data(X, prior, current, target, interest, start_rotation=current_R,
                            **visibility_data(learned))
        if K == 0:
            plan = self._segment(planner, data, B, interest, learned)
        else:
            plan = self._solve(planner, data, K, B, interest, planners, model)
        plan.visibility, plan.visibility_note = model, note
        if self.planner_options.rig:
            plan.rig_views = rig_poses(self.planner_options.rig, plan.rotations, plan.path)
        self._previous = plan
        self._planned_since_goal = True
        return plan

    def _segment(self, planner, data, B, interest, learned=None) -> Plan:
        """The plan with no free waypoint left: the segment to the target, reported with
        the hard-visibility U of the prior plus the target's image (``learned``: its
        expected information)."""
        path = np.vstack([data.start, data.goal])
        L = data.prior6 + target_information(self.planner_options, data.points, path,
                                             self._rotations(path, interest), interest,
                                             learned)
        U = float(np.mean(trace_inv_sym3_array(L)))
        D = abs(float(np.linalg.norm(path[1] - path[0])) - data.offset) ** data.q
        C = total_cost(U, D, 0.0, None, data.alpha, 0.0, 0.0)  # no obstacle, no turn
        return Plan(path=path, rotations=self._rotations(path, interest), uncertainty=U,
                    path_cost=D, cost=C, start_cost=C,
                    improved=True, status="goal", iterations=0, solve_time_s=0.0,
                    n_points=data.points.shape[0], bucket=B, n_free=0, compiled=False,
                    compile_s=0.0, target=data.goal.copy(), interest=np.asarray(interest, float))

    def _solve(self, planner: Planner, data, K: int, B: int, interest,
               planners: SessionPlanners, model: str) -> Plan:
        built, compile_s = planners.prepare(planner, B, K)
        w0 = next_start(planner, self._previous, data.start, data.goal, K)
        # Planner.plan is never worse than its start (the one never-worse check: the start
        # path comes back when the plan is worse under the hard visibility test)
        padded = data if B == data.points.shape[0] else pad_data(data, B)
        last = self._previous_solve
        warm = last[2] if last is not None and last[:2] == (model, K) else None
        sol, w, report = plan_step(planner, data, w0, K, solve_data=padded, warm=warm)
        self._previous_solve = (model, K, sol)
        start = planner.report(w0, data, K)
        improved = bool(sol.improved)
        path = np.asarray(report.path, dtype=float)
        rotations = self._rotations(path, interest)
        po = self.planner_options
        if po.orientation.mode != "look-at" or po.orientation.goal == "given":  # as planned
            rotations[1:] = np.asarray(report.rotations, dtype=float)[1:]
        return Plan(path=path, rotations=rotations,
                    uncertainty=report.uncertainty, path_cost=report.path_cost,
                    cost=report.cost, start_cost=start.cost, improved=improved,
                    status=sol.status.value, iterations=int(sol.iterations),
                    solve_time_s=float(sol.solve_time_s), n_points=data.points.shape[0],
                    bucket=B, n_free=K, compiled=built, compile_s=compile_s,
                    target=data.goal.copy(), interest=np.asarray(interest, float),
                    theta=np.asarray(w, float)[3 * K:].copy() if w.size > 3 * K else None)

    def warm_start(self, current, target, K: int) -> np.ndarray:
        """Initial free waypoints (3K) from the previous plan (``step.warm_positions``)."""
        return warm_positions(self._previous, current, target, K)

    def _rotations(self, path: np.ndarray, interest) -> np.ndarray:
        up = self.planner_options.up
        Rs = [self._current()[0]]
        Rs += [rotation_numeric(p, interest, up) for p in path[1:]]
        orient = self.planner_options.orientation
        if orient.goal == "given":  # the target camera's, given
            Rs[-1] = np.asarray(orient.goal_rotation, float).reshape(3, 3)
        return np.array(Rs)


def _check_image(session, image_id, R, center, observations):
    """``(R, center, observations)`` of an image checked for ``Session.add_image``."""
    try:
        hash(image_id)
    except TypeError:
        raise SessionError(f"image_id must be hashable (a number, a string, a tuple), got "
                           f"{type(image_id).__name__}") from None
    if any(_same_id(image_id, seen) for seen in session.map.image_ids):
        raise SessionError(f"image_id {image_id!r} was already added to this session")
    # the check the plan's start rotation gets (ProblemData.start_rotation)
    R = check_rotation(R, "R", SessionError, ROTATION_ATOL)
    center = np.array(_vector3(center, "center"))
    if not isinstance(observations, Mapping):
        raise SessionError("observations must be a mapping point id -> (u, v) [px], got "
                           f"{type(observations).__name__}")
    return R, center, _checked_observations(observations)


def _checked_observations(observations: Mapping) -> dict:
    """``{int id: (2,) float pixel}`` of an image's keypoints, every id and pixel checked:
    all at once, then one by one only to name the first bad entry."""
    keys, values = list(observations), list(observations.values())
    kinds = set(map(type, keys))
    ok = all(issubclass(t, (int, np.integer)) and not issubclass(t, (bool, np.bool_))
             for t in kinds)
    try:
        ids = np.array([int(p) for p in keys] if ok else [], dtype=np.int64)
        uv = np.array(values, dtype=float).reshape(len(keys), -1) if keys else \
            np.zeros((0, 2))
        ok = ok and uv.shape[1] == 2 and bool(np.all(np.isfinite(uv)))
    except (OverflowError, TypeError, ValueError):
        ok = False
    if ok:
        return dict(zip(ids.tolist(), uv, strict=True))
    for pid, value in zip(keys, values, strict=True):  # the first bad entry, named
        if isinstance(pid, bool) or not isinstance(pid, (int, np.integer)):
            raise SessionError(f"observations: point ids must be integers, got {pid!r}")
        if not POINT_ID_MIN <= int(pid) <= POINT_ID_MAX:
            raise SessionError(f"observations: point id {int(pid)} is outside the 64-bit "
                               f"signed range [-2^63, 2^63 - 1] the map stores ids in")
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise SessionError(f"observations[{pid}] must be a finite pixel (u, v) [px], "
                               f"got {value!r}")
    raise SessionError("observations must map point ids to finite pixels (u, v) [px]")


def _rig_camera(rig, camera, R, center):
    """``((R_body, p_body), intrinsics, sigma)`` of an image of camera ``camera``: with a
    rig the rig's camera of that index (its pixel noise), else the camera itself at its
    pose (sigma None: the map's)."""
    if not rig:
        return (R, center), camera, None
    if isinstance(camera, bool) or not isinstance(camera, (int, np.integer)) \
            or not 0 <= int(camera) < len(rig):
        raise SessionError(f"camera must be the index of the rig's camera that took the "
                           f"image, 0 to {len(rig) - 1}, got {camera!r}")
    cam = rig[int(camera)]
    return body_pose(cam, R, center), cam.intrinsics, cam.sigma


def _check_target(target, interest, options: PlannerOptions) -> None:
    """``SessionError`` when the plan's target camera would look at the interest point from
    on it (or along the up vector): its look-at rotation is undefined (as for an image
    there). A target with a given rotation (``goal_orientation: given``) is free."""
    if options.orientation.goal == "given":
        return
    try:
        check_pose(target, interest, options.up, "goal")
    except DegeneratePoseError as err:
        raise SessionError(f"plan(): {err}") from None


def _same_id(a, b) -> bool:
    """Whether two image ids are equal (ids of types that compare elementwise, numpy
    scalars against tuples, count as different rather than raising)."""
    try:
        return bool(a == b)
    except (ValueError, TypeError):
        return False


def fly_simulated(session: Session, source, rotations, centres, trial: int = 0,
                  max_steps: int = 100) -> list[Plan]:
    """Drive ``session`` with a simulated camera (``sources.SimulatedImages`` or any
    ``ImageSource``): the history images at ``rotations``/``centres`` first (image 0 of
    trial ``trial``'s noise for each, as the receding loop's trials >= 1; their poses
    known), then plan, move to the plan's next camera, take its image (keypoints: the
    visible points, ids = their indices), add it, until the goal's image is taken. A source
    with ``pose_measurement`` (``sources.NoisyPoseImages``, for ``cost.poses: estimated``)
    gives the session the measured pose of each image flown instead of the flown one.
    Returns every plan."""
    images = source.capture_history(rotations, centres, trial)
    for k, (R, p, (obs, mask)) in enumerate(zip(rotations, centres, images, strict=True)):
        session.add_image(("history", k), R, p, _keypoints(obs, mask), known=True)
    plans = []
    for step in range(1, max_steps + 1):
        plan = session.plan()
        plans.append(plan)
        R, nxt = plan.rotations[1], plan.path[1]
        obs, mask = source.capture(R, nxt, trial, step)
        measured = source.pose_measurement(R, nxt, trial, step)
        if measured is None:
            session.add_image(("step", step), R, nxt, _keypoints(obs, mask), known=True)
        else:
            Rm, cm = measured
            session.add_image(("step", step), Rm, cm, _keypoints(obs, mask), known=False)
        if plan.n_free == 0 and np.allclose(nxt, session.goal):
            return plans
    raise SessionError(f"fly_simulated: the goal was not reached in {max_steps} steps")


def _keypoints(obs: np.ndarray, mask: np.ndarray) -> dict:
    """Point index -> pixel of the points an image saw."""
    return {int(i): obs[i] for i in np.flatnonzero(mask)}
