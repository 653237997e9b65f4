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
planning camera): triangulation, the adjustment, the outlier test and the priors project
each image with its camera. Estimated poses (gtsam) take one camera for all images.

Memory: the adjustment works on dense (images x map points) arrays, built afresh at each
update: ``O(I N)`` per image added.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nlpplan.errors import SessionError
from nlpplan.estimation import bundle_adjust, triangulate
from nlpplan.loop.sources import Views
from nlpplan.model.camera import Intrinsics, project_points
from nlpplan.model.information import information_from_views, singular_points


@dataclass(frozen=True)
class MapOptions:
    """When a point enters and leaves the map.

    Attributes
    ----------
    min_views : images that must observe a point before it is triangulated, >= 2.
    min_parallax_deg : smallest largest angle between two of its viewing rays [deg], >= 0.
    max_reprojection_px : a map point with a larger reprojection error [px] in any of its
        images after the adjustment is dropped; None keeps every point.
    """

    min_views: int = 2
    min_parallax_deg: float = 1.0
    max_reprojection_px: float | None = 4.0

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
    tracks: dict = field(default_factory=dict)
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    prior: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    dropped: set = field(default_factory=set)
    last_rms_px: float = 0.0

    def __post_init__(self):
        if self.pose_prior_sigma is not None:
            from nlpplan.loop.gtsam_ba import check_camera

            check_camera(self.intrinsics)

    @property
    def n_points(self) -> int:
        return int(self.ids.size)

    def add(self, image_id, R, center, observations, known: bool = True,
            camera: Intrinsics | None = None) -> dict:
        """Record one image and update the map; ``known`` False: its pose is a measurement
        (needs ``pose_prior_sigma``); ``camera``: the image's camera (None: ``intrinsics``).
        Returns counts ``entered``, ``dropped``, ``observed`` (keypoints of this image) and
        the adjustment's ``rms_px``."""
        camera = self.check_camera(camera)
        if not known and self.pose_prior_sigma is None:
            raise SessionError("a measured (not known) image pose needs the pose prior of "
                               "cost.poses: estimated (cost.pose_prior_sigma)")
        k = len(self.centres)
        saved = (list(self.rotations), list(self.centres), self.ids, self.points, self.prior,
                 set(self.dropped), self.last_rms_px)
        self.cameras.append(camera)
        self.rotations.append(R)
        self.centres.append(center)
        self.measured.append(None if known else (R, center))
        self.image_ids.append(image_id)
        try:
            for pid, (u, v) in observations.items():
                track = self.tracks.setdefault(pid, [])
                if not track or track[-1][0] != k:  # seen twice in one image: counts once
                    track.append((k, float(u), float(v)))
            entered = self._enter_new()
            n_dropped = self._refine()
        except BaseException:  # nothing of a refused image stays: the map is as before
            self._undo(k, saved)
            raise
        return {"entered": entered, "dropped": n_dropped, "observed": len(observations),
                "rms_px": self.last_rms_px}

    def _undo(self, k: int, saved) -> None:
        """Forget image ``k`` (the last) and restore the map ``saved`` before it."""
        (self.rotations, self.centres, self.ids, self.points, self.prior, self.dropped,
         self.last_rms_px) = saved
        for lst in (self.cameras, self.measured, self.image_ids):
            del lst[k:]
        for pid in [p for p, t in self.tracks.items() if t and t[-1][0] == k]:
            self.tracks[pid].pop()
            if not self.tracks[pid]:
                del self.tracks[pid]

    def check_camera(self, camera) -> Intrinsics:
        """``camera`` (None: ``intrinsics``) if an image may be added with it, else
        ``SessionError`` (not an ``Intrinsics``; another camera with estimated poses)."""
        if camera is None:
            return self.intrinsics
        if not isinstance(camera, Intrinsics):
            raise SessionError(f"camera must be an Intrinsics (the image's camera), got "
                               f"{type(camera).__name__}")
        if self.pose_prior_sigma is not None and camera != self.intrinsics:
            raise SessionError("cost.poses: estimated adjusts every image with one camera "
                               "(the planning camera); this image's camera differs from it")
        return camera

    def _information(self, X, masks) -> np.ndarray:
        """(N, 6) information of the points ``X`` from the images that observed them
        (``masks``), each image with its own camera: the sum over the cameras' groups."""
        L = np.zeros((X.shape[0], 6))
        for cam in dict.fromkeys(self.cameras):
            sel = [k for k, c in enumerate(self.cameras) if c == cam]
            L += information_from_views(cam, X, [self.rotations[k] for k in sel],
                                        [self.centres[k] for k in sel], self.sigma,
                                        observed=[masks[k] for k in sel])
        return L

    def _candidates(self) -> list:
        """Ids not yet in the map, never dropped, with enough views and parallax."""
        in_map = set(self.ids.tolist())
        o = self.options
        cos_min = np.cos(np.radians(o.min_parallax_deg))
        out = []
        for pid, track in self.tracks.items():
            if len(track) < o.min_views or pid in in_map or pid in self.dropped:
                continue
            rays = self._rays(track)
            if o.min_parallax_deg <= 0 or np.min(rays @ rays.T) <= cos_min:
                out.append(pid)
        return out

    def _rays(self, track) -> np.ndarray:
        """Unit viewing rays (world frame) of a track's observations (distortion ignored,
        enough for a parallax test)."""
        idx = [t[0] for t in track]
        cams = [self.cameras[j] for j in idx]
        m = np.array([[(u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0]
                      for c, (_, u, v) in zip(cams, track, strict=True)])
        Rs = np.asarray([self.rotations[j] for j in idx])
        d = np.einsum("nji,nj->ni", Rs, m)  # R^T m
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def _dense(self, ids) -> tuple[list, list]:
        """Per image, (N, 2) pixels (NaN where unseen) and (N,) masks of the points ``ids``."""
        n_img = len(self.centres)
        obs = [np.full((len(ids), 2), np.nan) for _ in range(n_img)]
        masks = [np.zeros(len(ids), dtype=bool) for _ in range(n_img)]
        for i, pid in enumerate(ids):
            for k, u, v in self.tracks[pid]:
                obs[k][i] = (u, v)
                masks[k][i] = True
        return obs, masks

    def _enter_new(self) -> int:
        """Triangulate the candidates and append those in front of their cameras."""
        cand = self._candidates()
        if not cand:
            return 0
        obs, masks = self._dense(cand)
        used = [k for k in range(len(self.centres)) if masks[k].any()]
        X = triangulate([self.cameras[k] for k in used], [self.rotations[k] for k in used],
                        [self.centres[k] for k in used], [obs[k] for k in used],
                        [masks[k] for k in used])
        ok = np.all(np.isfinite(X), axis=1)
        for k in used:
            _, depth = project_points(self.cameras[k], self.rotations[k], self.centres[k], X)
            ok &= ~masks[k] | (depth > 0)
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
        obs, masks = self._dense(ids)
        if any(m is not None for m in self.measured):
            X, info, L = self._full_adjustment(obs, masks)
        else:
            X, info = bundle_adjust(list(self.cameras), self.rotations, self.centres, obs,
                                    masks, self.points, underdetermined="keep")
            L = self._information(X, masks)
        keep = np.ones(len(ids), dtype=bool)
        if self.options.max_reprojection_px is not None:
            worst = np.zeros(len(ids))
            for k in range(len(self.centres)):
                uv, _ = project_points(self.cameras[k], self.rotations[k], self.centres[k], X)
                e = np.where(masks[k], np.linalg.norm(uv - np.nan_to_num(obs[k]), axis=1), 0.0)
                worst = np.maximum(worst, e)
            keep &= ~(worst > self.options.max_reprojection_px)
        bad, _ = singular_points(L)
        keep[bad] = False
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

    def reprojection_rms(self, X: np.ndarray, ids) -> float:
        """RMS [px] over every observation of the points ``ids`` placed at ``X`` (N, 3);
        NaN without an observation (an empty map has no error, not a zero one)."""
        obs, masks = self._dense(list(ids))
        total, count = 0.0, 0
        for k in range(len(self.centres)):
            uv, _ = project_points(self.cameras[k], self.rotations[k], self.centres[k], X)
            r = uv[masks[k]] - obs[k][masks[k]]
            total += float(np.sum(r * r))
            count += int(masks[k].sum())
        return float(np.sqrt(total / count)) if count else float("nan")
