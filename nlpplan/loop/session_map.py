"""The map of an online session: images with their poses, keypoint tracks by point id, and
the points that have entered the map.

A point enters once it is seen in ``min_views`` images whose viewing rays span at least
``min_parallax_deg`` (the largest angle between two of its rays); it is triangulated
(``estimation.triangulate``) and then, with every other map point, refined by the bundle
adjustment over every observation so far (``estimation.bundle_adjust``, poses known). A map
point whose reprojection error in any of its images exceeds ``max_reprojection_px`` after
the adjustment is dropped as an outlier (and never re-enters). The prior of every point is
the information of the images that really observed it
(``information_from_views`` with the observation masks).

Estimated poses (``pose_prior_sigma`` given, ``cost.poses: estimated``): an image's pose is
a measurement (odometry, GNSS) with an isotropic Gaussian prior (rotation [rad], position
[scene units]) unless it is added as known (held fixed: the history, the gauge). The
adjustment is then the full one of ``gtsam_ba.FullBundleAdjustment`` (points and measured
poses jointly, gtsam's Levenberg-Marquardt), ``rotations``/``centres`` hold the estimated
poses (triangulation, the outlier test and the next plan's start use them), and each
point's prior is its marginal information from the adjustment (``Sigma_i^-1``, the pose
uncertainty included), the same model the pose-aware planner plans with.

Cameras: each image has its own camera (``add``'s ``camera``, by default ``intrinsics``, the
planning camera) and pixel noise (``add``'s ``sigma``, by default ``sigma``: a rig camera's
own): triangulation, the adjustment, the outlier test and the priors project each image
with its camera, and each image's information in the priors is ``J^T J / sigma_k^2``
with its own noise (the adjustment itself is unweighted). Estimated poses (gtsam) take
one camera and one noise for all images.

Work and memory: with known poses (``MapOptions.sparse``, the default) the adjustment, the
priors, the outlier test and the triangulation of new points work on the flat observations
(``loop.map_adjust``; the map keeps each image's observations as arrays beside the tracks):
``O(observations)`` per update. ``sparse`` False (the reference) and measured poses build
dense (images x map points) arrays: ``O(I N)``.

Incremental updates (``MapOptions.full_every`` > 1, known poses): with the poses fixed every
point's adjustment is its own problem (no point couples to another: the BA graph has no
edges between points), so after an image only the points it observed (the new ones among
them) can move. Those are adjusted over the images that observed them, and only their
priors are rebuilt and only they are tested as outliers; every ``full_every``-th image (and
on ``PointMap.adjust_all``) the whole map is, as without the option. The two agree to the
adjustment's tolerance (a converged point that is adjusted again moves by rounding-level
steps; tests and benchmarks/kernels.md). With measured poses the adjustment is joint and
every update is full.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nlpplan.errors import SessionError
from nlpplan.estimation import _view_projections, bundle_adjust, triangulate
from nlpplan.loop.map_adjust import (
    Observations,
    adjust_points,
    depths,
    finish,
    triangulate_points,
)
from nlpplan.loop.map_cameras import MapCameras
from nlpplan.loop.map_evidence import MapEvidence, VisibilityState
from nlpplan.loop.sources import Views
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import singular_points


@dataclass(frozen=True)
class MapOptions:
    """When a point enters and leaves the map.

    Attributes
    ----------
    min_views : images that must observe a point before it is triangulated, >= 2.
    min_parallax_deg : smallest largest angle between two of its viewing rays [deg], >= 0.
    max_reprojection_px : a map point with a larger reprojection error [px] in any of its
        images after the adjustment is dropped; None keeps every point.
    full_every : every this many images the whole map is adjusted; in between only the
        points the image observed (module notes: incremental updates). 1 (default): every
        image adjusts the whole map.
    sparse : known poses: the adjustment, the priors and the outlier test on flat
        observations (``loop.map_adjust``: work proportional to the observations, the same
        iteration as ``bundle_adjust``); False: ``bundle_adjust`` on dense (images x points)
        arrays (the reference; the same maps to rounding).
    compiled : evaluate the map's projections (the adjustment, the priors: their
        Jacobians, or ``sparse`` False the view information; the outlier and in-view tests)
        in compiled C (``codegen.kernels.pointwise``: the same formulas, many points per
        instruction) instead of CasADi's virtual machine; without a compiler, or if it fails,
        the virtual machine with one warning.
    visibility_every : the learned visibility model's global weights are refit every this
        many images (``loop.map_evidence``; the per-point parameters follow every image).
    visibility_min_pairs : usable (point, image) pairs the first fit needs (before: the
        field-of-view model).
    """

    min_views: int = 2
    min_parallax_deg: float = 1.0
    max_reprojection_px: float | None = 4.0
    full_every: int = 1
    sparse: bool = True
    compiled: bool = False
    visibility_every: int = 1
    visibility_min_pairs: int = 100

    def __post_init__(self):
        if int(self.min_views) != self.min_views or self.min_views < 2:
            raise SessionError(f"min_views must be an integer >= 2 (a point needs two rays "
                               f"to be triangulated), got {self.min_views!r}")
        if not (np.isfinite(self.min_parallax_deg) and 0 <= self.min_parallax_deg < 180):
            raise SessionError("min_parallax_deg must be a number in [0, 180) [deg], got "
                               f"{self.min_parallax_deg!r}")
        r = self.max_reprojection_px
        if r is not None and not (np.isfinite(r) and r > 0):
            raise SessionError(f"max_reprojection_px must be a number > 0 [px] or None, got "
                               f"{r!r}")
        if isinstance(self.full_every, bool) or int(self.full_every) != self.full_every \
                or self.full_every < 1:
            raise SessionError("full_every must be an integer >= 1 (images between two "
                               f"adjustments of the whole map), got {self.full_every!r}")
        for name, v in (("visibility_every", self.visibility_every),
                        ("visibility_min_pairs", self.visibility_min_pairs)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise SessionError(f"{name} must be an integer >= 1, got {v!r}")


@dataclass
class PointMap:
    """Images, tracks and map points of a session (see the module notes).

    Attributes
    ----------
    pose_prior_sigma : (rotation [rad], position [scene units]) prior of a measured pose,
        None when every pose is known (the module notes).
    rotations, centres : per image, world-to-camera (3, 3) and centre (3,) [scene units]:
        the given poses, or with measured poses the current estimates.
    measured : per image, the measured pose ``(R, centre)``, None for a known pose.
    image_ids : per image, the caller's id.
    cameras : per image, its ``Intrinsics`` (``intrinsics`` unless ``add`` was given one).
    sigmas : per image, its pixel noise [px] (``sigma`` unless ``add`` was given one).
    tracks : point id -> list of (image index, u, v) [px].
    ids : (N,) point ids of the map, in the order they entered.
    points : (N, 3) map points [scene units]; prior : (N, 6) their information
        [1 / scene unit^2] (SYM3).
    dropped : point ids removed as outliers or as degenerate.
    """

    intrinsics: Intrinsics
    sigma: float
    options: MapOptions = field(default_factory=MapOptions)
    pose_prior_sigma: tuple[float, float] | None = None
    rotations: list = field(default_factory=list)
    measured: list = field(default_factory=list)
    centres: list = field(default_factory=list)
    image_ids: list = field(default_factory=list)
    cameras: list = field(default_factory=list)
    sigmas: list = field(default_factory=list)
    tracks: dict = field(default_factory=dict)
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    prior: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    dropped: set = field(default_factory=set)
    last_rms_px: float = 0.0
    _cams: MapCameras = field(init=False, repr=False, compare=False)
    # point id -> rank of its track's creation (the order of ``tracks``)
    _order: dict = field(init=False, repr=False, compare=False, default_factory=dict)
    _ranks: int = field(init=False, repr=False, compare=False, default=0)
    # per image: (T,) point ids and (T, 2) pixels of its observations (the tracks, flat)
    _log: list = field(init=False, repr=False, compare=False, default_factory=list)
    evidence: MapEvidence = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        self._cams = MapCameras(self.options.compiled)
        self.evidence = MapEvidence(int(self.options.visibility_every),
                                    int(self.options.visibility_min_pairs))
        if self.pose_prior_sigma is not None:
            from nlpplan.loop.gtsam_ba import check_camera

            check_camera(self.intrinsics)

    @property
    def n_points(self) -> int:
        return int(self.ids.size)

    def add(self, image_id, R, center, observations, known: bool = True,
            camera: Intrinsics | None = None, sigma: float | None = None) -> dict:
        """Record one image and update the map; ``known`` False: its pose is a measurement
        (needs ``pose_prior_sigma``); ``camera``: the image's camera (None: ``intrinsics``);
        ``sigma``: its pixel noise [px] (None: ``sigma``).
        Returns counts ``entered``, ``dropped``, ``observed`` (keypoints of this image) and
        the adjustment's ``rms_px``."""
        camera = _checked_camera(self, camera)
        sigma = checked_sigma(self, sigma)
        if not known and self.pose_prior_sigma is None:
            raise SessionError("a measured (not known) image pose needs the pose prior of "
                               "estimated poses (PointMap.pose_prior_sigma)",
                               key="PointMap.pose_prior_sigma")
        k = len(self.centres)
        saved = (list(self.rotations), list(self.centres), self.ids, self.points, self.prior,
                 set(self.dropped), self.last_rms_px)
        mark = self.evidence.mark()
        self.cameras.append(camera)
        self.sigmas.append(sigma)
        self.rotations.append(R)
        self.centres.append(center)
        self.measured.append(None if known else (R, center))
        self.image_ids.append(image_id)
        try:
            self._log.append(_record(self, k, observations))
            entered = self._enter_new(observations)
            touched = self._touched(observations, k)
            n_dropped = self._refine() if touched is None else self._refine_points(touched)
            self.evidence.record(self, k, observations, np.setdiff1d(self.ids, saved[2]))
        except BaseException:  # nothing of a refused image stays: the map is as before
            _undo(self, k, saved)
            self.evidence.undo(mark)
            raise
        return {"entered": entered, "dropped": n_dropped, "observed": len(observations),
                "rms_px": self.last_rms_px,
                "adjusted": self.n_points + n_dropped if touched is None else touched.size}

    def visibility(self) -> VisibilityState:
        """The learned visibility model of the current points (``MapEvidence.state``)."""
        return self.evidence.state(self)

    def check_camera(self, camera) -> Intrinsics:
        """``camera`` (None: ``intrinsics``) if an image may be added with it, else
        ``SessionError``."""
        return _checked_camera(self, camera)

    def _information(self, X, masks, views=None) -> np.ndarray:
        """(N, 6) information of ``X`` from the images ``views`` (None: all) that observed
        them (``masks``), each with its camera and noise (``MapCameras.information``)."""
        views = list(range(len(self.centres))) if views is None else list(views)
        return self._cams.information([self.cameras[k] for k in views],
                                      [self.rotations[k] for k in views],
                                      [self.centres[k] for k in views], X, masks,
                                      [self.sigmas[k] for k in views])

    def _projections(self, views):
        return self._cams.projections([self.cameras[k] for k in views])

    def _project(self, k: int, X) -> np.ndarray:
        """Pixels (N, 2) of the points ``X`` in image ``k``."""
        return self._cams.project(self.cameras[k], self.rotations[k], self.centres[k], X)

    def adjust_all(self) -> int:
        """Adjust the whole map now (the full update); returns the points dropped."""
        return self._refine()

    def _touched(self, observations, k: int):
        """Indices (into ``ids``) of the map points image ``k`` observed, or None when this
        update adjusts the whole map (``full_every``, measured poses)."""
        every = int(self.options.full_every)
        if every == 1 or (k + 1) % every == 0 or any(m is not None for m in self.measured):
            return None
        return np.flatnonzero(np.isin(self.ids, np.fromiter(observations, np.int64,
                                                             len(observations))))

    def _refine_points(self, idx: np.ndarray) -> int:
        """``_refine`` of the map points ``idx`` alone over the images that observed them
        (the others keep their points and priors: module notes); the rms is theirs."""
        if not idx.size:
            return 0
        new = self.ids.size - self.prior.shape[0]  # entered now (observed: all in idx)
        self.prior = np.vstack([self.prior, np.zeros((new, 6))])
        if self.options.sparse:
            X, info, L, keep = _adjust_flat(self, idx)
        else:
            X, info, L, keep = _adjust_dense(self, idx)
        self.points[idx], self.prior[idx] = X, L
        gone = idx[~keep]
        self.dropped.update(int(p) for p in self.ids[gone])
        stay = np.ones(self.ids.size, dtype=bool)
        stay[gone] = False
        self.ids, self.points, self.prior = self.ids[stay], self.points[stay], self.prior[stay]
        self.last_rms_px = float(info["rms_px"])
        return int(gone.size)

    def _candidates(self, fresh=None) -> list:
        """Ids not yet in the map, never dropped, with enough views and parallax; only
        those in ``fresh`` when given (the ids the last image observed: with fixed poses no
        other track changed since the last test)."""
        o = self.options
        cos_min = np.cos(np.radians(o.min_parallax_deg))
        if fresh is not None:
            out = _fresh_candidates(self, fresh)
        else:
            in_map = set(self.ids.tolist())
            out = [pid for pid, t in self.tracks.items() if len(t) >= o.min_views
                   and pid not in in_map and pid not in self.dropped]
        if o.min_parallax_deg <= 0 or not out:
            return out
        return [pid for pid, c in zip(out, _min_cosines(self, out), strict=True)
                if c <= cos_min]

    def _dense(self, ids) -> tuple[list, list]:
        """Per image, (N, 2) pixels (NaN where unseen) and (N,) masks of the points ``ids``."""
        n_img, n = len(self.centres), len(ids)
        obs = np.full((n_img, n, 2), np.nan)
        masks = np.zeros((n_img, n), dtype=bool)
        tracks = self.tracks
        flat = [(i, *t) for i, pid in enumerate(ids) for t in tracks[pid]]
        if flat:
            a = np.array(flat)
            i, k = a[:, 0].astype(np.intp), a[:, 1].astype(np.intp)
            obs[k, i] = a[:, 2:]
            masks[k, i] = True
        return list(obs), list(masks)

    def _enter_new(self, fresh=None) -> int:
        """Triangulate the candidates and append those in front of their cameras."""
        fixed = all(m is None for m in self.measured)  # poses that never move
        cand = self._candidates(fresh if fixed else None)
        if not cand:
            return 0
        X, ok = _triangulate(self, cand)
        cand = np.asarray(cand, dtype=np.int64)
        self.dropped.update(int(p) for p in cand[~ok])
        self.ids = np.concatenate([self.ids, cand[ok]])
        self.points = np.vstack([self.points, X[ok]])
        return int(ok.sum())

    def _refine(self) -> int:
        """Bundle adjustment of every map point over every observation, outliers dropped,
        prior rebuilt; returns the number of points dropped."""
        if not self.ids.size:
            return 0
        ids = self.ids.tolist()
        if any(m is not None for m in self.measured):
            obs, masks = self._dense(ids)
            X, info, L = self._full_adjustment(obs, masks)
            keep = _inliers(self, X, L, list(range(len(self.centres))), obs, masks)
        elif self.options.sparse:
            X, info, L, keep = _adjust_flat(self, np.arange(self.ids.size))
        else:
            X, info, L, keep = _adjust_dense(self, np.arange(self.ids.size))
        self.dropped.update(int(p) for p in self.ids[~keep])
        self.ids, self.points, self.prior = self.ids[keep], X[keep], L[keep]
        self.last_rms_px = float(info["rms_px"])
        return int((~keep).sum())

    def _full_adjustment(self, obs, masks):
        """Points and measured poses jointly (``gtsam_ba.FullBundleAdjustment``); the
        estimated poses replace ``rotations``/``centres``; returns the points, the
        adjustment's info and the marginal point information (N, 6)."""
        from nlpplan.loop.gtsam_ba import FullBundleAdjustment

        views = Views(list(self.rotations), list(self.centres), obs, masks,
                      list(self.measured))
        ba = FullBundleAdjustment(self.intrinsics, self.sigma, *self.pose_prior_sigma)
        X, info = ba.refine(views, self.points)
        for j, (R, c) in enumerate(ba.last["poses"]):
            if self.measured[j] is not None:
                self.rotations[j], self.centres[j] = R, c
        return X, info, ba.last["information"]


def _record(pmap: PointMap, k: int, observations) -> tuple[np.ndarray, np.ndarray]:
    """Append image ``k``'s observations (a mapping: one entry per point id) to the tracks;
    its (T,) point ids and (T, 2) pixels [px] (the ``_log`` entry)."""
    keys = list(observations)
    try:
        uv = np.array(list(observations.values()), dtype=float).reshape(len(keys), -1) \
            if keys else np.zeros((0, 2))
    except (TypeError, ValueError):
        uv = None
    if uv is None or uv.shape[1:] != (2,):
        raise SessionError("observations must map each point id to one pixel (u, v) [px]")
    tracks, order, rank = pmap.tracks, pmap._order, pmap._ranks
    try:
        for pid, u, v in zip(keys, uv[:, 0].tolist(), uv[:, 1].tolist(), strict=True):
            track = tracks.get(pid)
            if track is None:
                tracks[pid] = [(k, u, v)]
                order[pid], rank = rank, rank + 1
            else:
                track.append((k, u, v))
    finally:
        pmap._ranks = rank
    return np.array(keys, dtype=np.int64).reshape(-1), uv


def _view_functions(pmap: PointMap, views) -> list:
    """Per image of ``views``, its projection (compiled, else CasADi's)."""
    fs = pmap._projections(views)
    return fs if fs is not None else _view_projections(None, [pmap.cameras[k] for k in
                                                              views], len(views))


def _flat(pmap: PointMap, ids) -> tuple[Observations, list]:
    """The observations of the points ``ids`` (indices into ``ids``) in the images
    that observed any of them (view indices into the returned list of images)."""
    ids = np.asarray(ids, dtype=np.int64)
    if not pmap._log or not ids.size:
        return Observations.of([], [], np.zeros((0, 2)), ids.size, 0), []
    pid = np.concatenate([a for a, _ in pmap._log])
    uv = np.concatenate([b for _, b in pmap._log])
    img = np.repeat(np.arange(len(pmap._log)), [a.size for a, _ in pmap._log])
    order = np.argsort(ids, kind="stable")
    at = np.minimum(np.searchsorted(ids[order], pid), ids.size - 1)
    hit = ids[order][at] == pid
    used = np.unique(img[hit])
    return Observations.of(order[at[hit]], np.searchsorted(used, img[hit]), uv[hit],
                           ids.size, used.size), used.tolist()


def _adjust_flat(pmap: PointMap, idx) -> tuple[np.ndarray, dict, np.ndarray, np.ndarray]:
    """Known poses, ``options.sparse``: the map points ``idx`` adjusted over every
    observation (``map_adjust``); their points, the adjustment's info, priors and the
    keep test (``_keep``)."""
    obs, used = _flat(pmap, pmap.ids[idx])
    fs = _view_functions(pmap, used)
    Rs, cs = [pmap.rotations[j] for j in used], [pmap.centres[j] for j in used]
    X, info = adjust_points(fs, Rs, cs, obs, pmap.points[idx])
    L, worst = finish(fs, Rs, cs, obs, X, [pmap.sigmas[j] for j in used])
    return X, info, L, _keep(pmap, L, worst)


def _adjust_dense(pmap: PointMap, idx) -> tuple[np.ndarray, dict, np.ndarray, np.ndarray]:
    """``_adjust_flat`` with ``bundle_adjust`` on dense arrays (the images that
    observed any of the points)."""
    obs, masks = pmap._dense(pmap.ids[idx].tolist())
    used = [j for j in range(len(pmap.centres)) if masks[j].any()]
    Rs, cs = [pmap.rotations[j] for j in used], [pmap.centres[j] for j in used]
    obs, masks = [obs[j] for j in used], [masks[j] for j in used]
    X, info = bundle_adjust([pmap.cameras[j] for j in used], Rs, cs, obs, masks,
                            pmap.points[idx], underdetermined="keep",
                            projection=pmap._projections(used))
    L = pmap._information(X, masks, used)
    return X, info, L, _inliers(pmap, X, L, used, obs, masks)


def _triangulate(pmap: PointMap, cand) -> tuple[np.ndarray, np.ndarray]:
    """The tracks ``cand`` triangulated from every image that observed them, and
    which are finite and in front of each of those images (the depth
    ``z_c . (X - p)`` of ``camera.project``)."""
    if pmap.options.sparse and all(m is None for m in pmap.measured):
        obs, used = _flat(pmap, cand)
        Rs, cs = [pmap.rotations[k] for k in used], [pmap.centres[k] for k in used]
        X = triangulate_points([pmap.cameras[k] for k in used],
                               _view_functions(pmap, used), Rs, cs, obs)
        ok = np.all(np.isfinite(X), axis=1)
        behind = np.bincount(obs.point, weights=~(depths(Rs, cs, obs, X) > 0),
                             minlength=obs.n)
        return X, ok & (behind == 0)
    obs, masks = pmap._dense(cand)
    used = [k for k in range(len(pmap.centres)) if masks[k].any()]
    X = triangulate([pmap.cameras[k] for k in used], [pmap.rotations[k] for k in used],
                    [pmap.centres[k] for k in used], [obs[k] for k in used],
                    [masks[k] for k in used], projection=pmap._projections(used))
    ok = np.all(np.isfinite(X), axis=1)
    for k in used:
        depth = (X - np.asarray(pmap.centres[k])) @ np.asarray(pmap.rotations[k])[2]
        ok &= ~masks[k] | (depth > 0)
    return X, ok


def _fresh_candidates(pmap: PointMap, fresh) -> list:
    """The ids of ``fresh`` with a track of ``min_views`` or more, not in the map and
    never dropped, in the tracks' order (of creation: of first entry in ``_log``)."""
    f = np.unique(np.fromiter(fresh, np.int64))
    if not pmap._log or not f.size:
        return []
    logged, first, counts = np.unique(np.concatenate([a for a, _ in pmap._log]),
                                      return_index=True, return_counts=True)
    at = np.minimum(np.searchsorted(logged, f), logged.size - 1)
    ok = (logged[at] == f) & (counts[at] >= pmap.options.min_views)
    ok &= ~np.isin(f, pmap.ids) & ~np.isin(f, np.fromiter(pmap.dropped, np.int64,
                                                            len(pmap.dropped)))
    return f[ok][np.argsort(first[at[ok]], kind="stable")].tolist()


def reprojection_rms(pmap: PointMap, X: np.ndarray, ids) -> float:
    """RMS [px] over every observation in ``pmap`` of the points ``ids`` placed at ``X``
    (N, 3); NaN without an observation (an empty map has no error, not a zero one)."""
    obs, masks = pmap._dense(list(ids))
    X = np.asarray(X, dtype=float)
    total, count = 0.0, 0
    for k in range(len(pmap.centres)):  # the map's projection (compiled when it is)
        if not masks[k].any():
            continue
        r = pmap._project(k, X[masks[k]]) - obs[k][masks[k]]
        total += float(np.sum(r * r))
        count += int(masks[k].sum())
    return float(np.sqrt(total / count)) if count else float("nan")


def _rays(pmap: PointMap, track) -> np.ndarray:
    """Unit viewing rays (world frame) of a track's observations (distortion ignored,
    enough for a parallax test)."""
    idx = [t[0] for t in track]
    cams = [pmap.cameras[j] for j in idx]
    m = np.array([[(u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0]
                  for c, (_, u, v) in zip(cams, track, strict=True)])
    Rs = np.asarray([pmap.rotations[j] for j in idx])
    d = np.einsum("nji,nj->ni", Rs, m)  # R^T m
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _undo(pmap: PointMap, k: int, saved) -> None:
    """Forget image ``k`` (the last) and restore the map ``saved`` before it."""
    (pmap.rotations, pmap.centres, pmap.ids, pmap.points, pmap.prior, pmap.dropped,
     pmap.last_rms_px) = saved
    for lst in (pmap.cameras, pmap.sigmas, pmap.measured, pmap.image_ids, pmap._log):
        del lst[k:]
    for pid in [p for p, t in pmap.tracks.items() if t and t[-1][0] == k]:
        pmap.tracks[pid].pop()
        if not pmap.tracks[pid]:
            del pmap.tracks[pid]
            del pmap._order[pid]


def _checked_camera(pmap: PointMap, camera) -> Intrinsics:
    """``camera`` (None: ``intrinsics``) if an image may be added with it, else
    ``SessionError`` (not an ``Intrinsics``; another camera with estimated poses)."""
    if camera is None:
        return pmap.intrinsics
    if not isinstance(camera, Intrinsics):
        raise SessionError(f"camera must be an Intrinsics (the image's camera), got "
                           f"{type(camera).__name__}")
    if pmap.pose_prior_sigma is not None and camera != pmap.intrinsics:
        raise SessionError("PoseOptions.mode estimated adjusts every image with one camera "
                           "(the planning camera); this image's camera differs from it",
                           key="PoseOptions.mode")
    return camera


def checked_sigma(pmap: PointMap, sigma) -> float:
    """``sigma`` [px] (None: the map's) if an image may be added with it, else
    ``SessionError`` (not a positive number; another noise with estimated poses)."""
    if sigma is None:
        return float(pmap.sigma)
    ok = isinstance(sigma, (int, float, np.floating, np.integer)) and not isinstance(sigma,
                                                                                       bool)
    s = float(sigma) if ok else float("nan")
    if not (np.isfinite(s) and s > 0):
        raise SessionError(f"an image's sigma must be a positive number [px], got {sigma!r}")
    if pmap.pose_prior_sigma is not None and s != float(pmap.sigma):
        raise SessionError(f"cost.poses: estimated adjusts every image with one pixel noise "
                           f"(the planning camera's sigma {pmap.sigma!r} px); this image's "
                           f"is {s!r} px")
    return s


def _inliers(pmap: PointMap, X, L, views, obs, masks) -> np.ndarray:
    """``_keep`` with the worst reprojection error over the images ``views`` (indices)
    and their dense ``obs``, ``masks``."""
    worst = np.zeros(X.shape[0])
    if pmap.options.max_reprojection_px is not None:
        for k, o, m in zip(views, obs, masks, strict=True):
            uv = pmap._project(k, X)
            e = np.where(m, np.linalg.norm(uv - np.nan_to_num(o), axis=1), 0.0)
            worst = np.maximum(worst, e)
    return _keep(pmap, L, worst)


def _keep(pmap: PointMap, L, worst) -> np.ndarray:
    """Which points keep: the worst reprojection error [px] of a point over its
    observations within ``max_reprojection_px``, and a positive definite prior."""
    keep = np.ones(L.shape[0], dtype=bool)
    if pmap.options.max_reprojection_px is not None:
        keep &= ~(worst > pmap.options.max_reprojection_px)
    bad, _ = singular_points(L)
    keep[bad] = False
    return keep



def _min_cosines(pmap: PointMap, ids) -> np.ndarray:
    """Per track of ``ids``, the smallest cosine between two of its unit viewing rays
    (world frame; distortion ignored, enough for a parallax test)."""
    obs, masks = pmap._dense(ids)
    n, n_img = len(ids), len(pmap.centres)
    d = np.full((n, n_img, 3), np.nan)
    for k, c in enumerate(pmap.cameras):
        m = masks[k]
        if m.any():
            uv = obs[k][m]
            ray = np.column_stack([(uv[:, 0] - c.cx) / c.fx, (uv[:, 1] - c.cy) / c.fy,
                                   np.ones(uv.shape[0])])
            d[m, k] = ray @ np.asarray(pmap.rotations[k])  # R^T m
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    cos = np.einsum("nid,njd->nij", d, d)
    return np.nanmin(cos.reshape(n, -1), axis=1)
