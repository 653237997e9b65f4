"""Evidence for the learned visibility model and its maximum-likelihood fit (numpy).

Input is plain arrays (points, the images' poses and intrinsics, the observation pairs), so
a COLMAP model (``evidence_from_reconstruction``) and a live map alike can (re)fit:

1. ``collect_evidence``: per point, the sums of its observing rays ``d = (c - X)/|c - X|``,
   log distances and their squares, its number of observing images ``n`` and of images that
   had it in view (hard field-of-view test) without observing it ``m`` (negative evidence);
   per (point, image) pair that was in view or observed, the features of the fit.
2. ``fit_visibility``: a logistic regression over those pairs, each pair's features computed
   from the point's evidence *without that image* (leave-one-out), so the coefficients are
   those of an image the evidence has not seen; penalized maximum likelihood by Newton.
3. ``VisibilityFit.params``: the (N, 7) per-point parameters and the two globals of
   ``model.visibility_model``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model.camera import Intrinsics
from nlpplan.model.visibility_model import N_POINT_PARAMS, hard_field_of_view

# Angular spread floor [1 - cos]: a point seen from one direction (or two very close ones)
# still gets a finite cone, 1 - cos(10 deg).
SPREAD_FLOOR = 1 - np.cos(np.radians(10.0))
# Log-distance variance floor: a point seen from one distance still tolerates +-25 %.
LOGVAR_FLOOR = np.log(1.25) ** 2
# Pseudo-counts of the detection-rate feature log((n + a) / (m + a)).
RATE_PRIOR = 0.5
# Observing images (besides the pair's own) a training pair's point needs: the map's.
MIN_TRACK = 2
# Ridge on the standardized coefficients (not the intercept) [per pair of the fit].
RIDGE = 1e-4
FEATURES = ("intercept", "rate_logit", "log_fraction", "angle", "angle_x_concentration",
            "log_dist", "log_dist_sq", "log_dist_sq_x_precision", "off_axis")


@dataclass
class PointEvidence:
    """Sums of each point's evidence (N rows): ``ray_sum`` (N, 3), ``log_sum``, ``log_sq_sum``,
    ``n_observed`` and ``n_missed`` (N,)."""

    ray_sum: np.ndarray
    log_sum: np.ndarray
    log_sq_sum: np.ndarray
    n_observed: np.ndarray
    n_missed: np.ndarray


@dataclass
class VisibilityFit:
    """A fitted model: ``params`` (N, 7) (``visibility_model.POINT_PARAMS``), the globals
    ``far_coef``, ``axis_coef``, the fit's ``weights`` (``FEATURES``), its number of pairs
    and of positives, and the mean log-likelihood per pair [nats]."""

    params: np.ndarray
    far_coef: float
    axis_coef: float
    weights: np.ndarray
    n_pairs: int
    n_positive: int
    log_likelihood: float


def _ray_terms(points, centres, image, point):
    """Unit rays (T, 3) point -> camera and log distances (T,) of the pairs."""
    v = centres[image] - points[point]
    dist = np.linalg.norm(v, axis=1)
    if np.any(dist <= 0):
        k = int(np.flatnonzero(dist <= 0)[0])
        raise SceneError(f"visibility evidence: point {int(point[k])} sits at the centre of "
                         f"image {int(image[k])}; drop it (scene filters) before fitting")
    return v / dist[:, None], np.log(dist)


def in_view_pairs(points, centres, rotations, intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(image, point) index pairs where the hard field-of-view test holds, sorted by image."""
    img, pts = [], []
    for k, intr in enumerate(intrinsics):
        idx = np.flatnonzero(hard_field_of_view(intr, rotations[k], centres[k], points))
        img.append(np.full(idx.size, k, dtype=np.int64))
        pts.append(idx)
    return np.concatenate(img), np.concatenate(pts)


def collect_evidence(points, centres, rotations, intrinsics: list[Intrinsics], obs_image,
                     obs_point, in_view=None):
    """Per-point evidence and the fit's pairs.

    Parameters
    ----------
    points : (N, 3) [scene units]; centres : (I, 3); rotations : (I, 3, 3) world-to-camera.
    intrinsics : I ``Intrinsics``, one per image.
    obs_image, obs_point : (T,) distinct observation pairs (image index, point index).
    in_view : optional ``(image, point)`` pairs of the hard field-of-view test
        (``in_view_pairs``), when the caller has them (a leave-one-out over many images).

    Returns
    -------
    PointEvidence, and the pairs ``(image, point, observed)`` (P,) over every pair that was
    in view or observed.
    """
    points, centres = np.asarray(points, float), np.asarray(centres, float)
    n_pts, n_img = points.shape[0], centres.shape[0]
    key_obs = np.unique(np.asarray(obs_image, np.int64) * n_pts + np.asarray(obs_point))
    vi, vp = (in_view_pairs(points, centres, rotations, intrinsics) if in_view is None
              else (np.asarray(in_view[0], np.int64), np.asarray(in_view[1], np.int64)))
    key_all = np.union1d(key_obs, vi * n_pts + vp)
    observed = np.isin(key_all, key_obs)
    image, point = key_all // n_pts, key_all % n_pts
    if image.size and image.max() >= n_img:
        raise SceneError(f"visibility evidence: image index {int(image.max())} for "
                         f"{n_img} images")
    d, logd = _ray_terms(points, centres, image[observed], point[observed])
    po = point[observed]
    ray_sum = np.zeros((n_pts, 3))
    np.add.at(ray_sum, po, d)
    ev = PointEvidence(
        ray_sum=ray_sum, log_sum=np.bincount(po, logd, n_pts),
        log_sq_sum=np.bincount(po, logd * logd, n_pts),
        n_observed=np.bincount(po, minlength=n_pts).astype(float),
        n_missed=np.bincount(point[~observed], minlength=n_pts).astype(float))
    return ev, (image, point, observed)


def _point_stats(ray_sum, log_sum, log_sq_sum, n, m):
    """Mean direction, concentration ``1 / (spread + floor)``, mean log distance, its
    precision ``1 / (var + floor)`` and the rate and count features (vectorized)."""
    length = np.linalg.norm(ray_sum, axis=-1)
    normal = ray_sum / np.maximum(length, 1e-300)[..., None]
    spread = np.clip(1 - length / n, 0, None)
    mean_log = log_sum / n
    var = np.clip(log_sq_sum / n - mean_log**2, 0, None)
    return (normal, 1 / (spread + SPREAD_FLOOR), mean_log, 1 / (var + LOGVAR_FLOOR),
            np.log((n + RATE_PRIOR) / (m + RATE_PRIOR)), np.log(n))


def pair_features(ev: PointEvidence, points, centres, rotations, image, point, observed,
                  min_track: int = 1):
    """(P, 9) features (``FEATURES``) of the pairs, each from its point's evidence without
    the pair's own image (leave-one-out). Pairs whose point has fewer than ``min_track``
    (>= 1) other observing images are dropped: returns the features and the kept mask."""
    obs = observed.astype(float)
    n = ev.n_observed[point] - obs
    keep = n >= max(min_track, 1)
    image, point, obs, n = image[keep], point[keep], obs[keep], n[keep]
    d, logd = _ray_terms(points, centres, image, point)
    normal, conc, mean_log, prec, rate, logn = _point_stats(
        ev.ray_sum[point] - obs[:, None] * d, ev.log_sum[point] - obs * logd,
        ev.log_sq_sum[point] - obs * logd * logd, n, ev.n_missed[point] - (1 - obs))
    angle = 1 - np.einsum("ij,ij->i", d, normal)
    off_axis = 1 + np.einsum("ij,ij->i", np.asarray(rotations)[image, 2], d)
    dl = logd - mean_log
    # the fraction of the other images that observed the point: the pair's image is not
    # one of them, so there are n_images - 1 (a new image: all n_images of the map)
    logn = logn - np.log(max(len(centres) - 1, 1))
    F = np.column_stack([np.ones_like(n), rate, logn, angle, angle * conc, dl, dl * dl,
                         dl * dl * prec, off_axis])
    return F, keep


def logistic_fit(F: np.ndarray, y: np.ndarray, ridge: float = RIDGE,
                 max_iter: int = 50, start: np.ndarray | None = None
                 ) -> tuple[np.ndarray, float]:
    """Penalized maximum-likelihood logistic regression by Newton's method.

    The columns after the first (the intercept) are standardized, penalized by
    ``ridge * P * |w|^2 / 2`` and the weights mapped back. Returns the weights and the mean
    log-likelihood per row [nats].

    ``start``: weights (in ``F``'s units, as returned) to start Newton from, e.g. the last
    fit of a growing map; the objective is strictly convex (the ridge), so the optimum is
    the same and only the iterations it takes change. None starts from zero.
    """
    mu, sd = F[:, 1:].mean(axis=0), F[:, 1:].std(axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    Z = np.column_stack([F[:, 0], (F[:, 1:] - mu) / sd])
    P = Z.shape[0]
    pen = np.full(Z.shape[1], ridge * P)
    pen[0] = 0.0
    w = np.zeros(Z.shape[1])
    if start is not None:  # the standardized weights of the same linear predictor
        start = np.asarray(start, dtype=float)
        w[1:] = start[1:] * sd
        w[0] = start[0] + mu @ start[1:]
        if not np.all(np.isfinite(w)):
            w[:] = 0.0
    def objective(v, z):
        return float(np.sum(np.logaddexp(0, z) - y * z) + 0.5 * pen @ (v * v))

    z = Z @ w
    f = objective(w, z)
    for _ in range(max_iter):
        p = 0.5 * (1 + np.tanh(0.5 * z))
        g = Z.T @ (p - y) + pen * w
        H = (Z * (p * (1 - p))[:, None]).T @ Z + np.diag(pen + 1e-9 * P)
        step = np.linalg.solve(H, g)
        # halve a step that does not decrease the objective (a start far from the optimum:
        # Newton's full steps are taken near it, where they always decrease it)
        for _ in range(40):
            z_new = Z @ (w - step)
            f_new = objective(w - step, z_new)
            if f_new <= f or np.max(np.abs(step)) < 1e-8:
                break
            step = 0.5 * step
        w, z, f = w - step, z_new, f_new
        if np.max(np.abs(step)) < 1e-8:
            break
    loglik = float(np.mean(y * z - np.logaddexp(0, z)))
    wb = w[1:] / sd
    return np.concatenate([[w[0] - mu @ wb], wb]), loglik


def point_params(ev: PointEvidence, weights: np.ndarray,
                 n_images: int) -> tuple[np.ndarray, float, float]:
    """(N, 7) per-point parameters and the globals ``(far_coef, axis_coef)`` from the fit's
    weights and the full evidence; points without an observation get the mean direction
    (1, 0, 0) and the intercept of ``n = 1, m`` (they are dropped before planning anyway)."""
    n = np.maximum(ev.n_observed, 1)
    normal, conc, mean_log, prec, rate, logn = _point_stats(
        ev.ray_sum, ev.log_sum, ev.log_sq_sum, n, ev.n_missed)
    none = ev.n_observed < 1
    normal[none] = (1.0, 0.0, 0.0)
    w = weights
    out = np.empty((n.size, N_POINT_PARAMS))
    out[:, :3] = normal
    out[:, 3] = w[0] + w[1] * rate + w[2] * (logn - np.log(max(n_images, 1)))
    out[:, 4] = -(w[3] + w[4] * conc)
    out[:, 5] = mean_log
    out[:, 6] = -(w[6] + w[7] * prec)
    return out, float(w[5]), float(-w[8])


def fit_visibility(points, centres, rotations, intrinsics, obs_image, obs_point,
                   ridge: float = RIDGE, min_track: int = MIN_TRACK,
                   in_view=None, drop: tuple[str, ...] = (), *, start=None,
                   collected=None) -> VisibilityFit:
    """Fit the model to a map's evidence (the module docstring; inputs as
    ``collect_evidence``). A pair enters the fit when its point has ``min_track`` observing
    images besides the pair's own, the condition a map point meets for a new image (the
    maps keep points seen at least twice). ``SceneError`` when there is nothing to fit (no
    such pair, or only observed or only missed pairs). ``drop``: names of ``FEATURES`` left
    out of the fit (their weights 0), for ablations. ``start``: ``logistic_fit``'s start
    weights (the same fit, fewer iterations); ``collected``: ``collect_evidence``'s result
    of these inputs when the caller has it (it is not recomputed)."""
    points = np.asarray(points, dtype=float)
    if collected is None:
        collected = collect_evidence(points, centres, rotations, intrinsics, obs_image,
                                     obs_point, in_view)
    ev, (image, point, observed) = collected
    F, keep = pair_features(ev, points, np.asarray(centres, float), rotations, image, point,
                            observed, min_track)
    unknown = set(drop) - set(FEATURES[1:])
    if unknown:
        raise SceneError(f"visibility fit: unknown feature(s) {sorted(unknown)}; the features "
                         f"are {', '.join(FEATURES[1:])}")
    F[:, [FEATURES.index(f) for f in drop]] = 0.0
    y = observed[keep].astype(float)
    if y.size == 0 or y.min() == y.max():
        raise SceneError(f"visibility fit: {y.size} usable (point, image) pairs, "
                         f"{int(y.sum())} observed; the fit needs points seen in >= 2 images "
                         "and both observed and missed pairs")
    weights, loglik = logistic_fit(F, y, ridge, start=start)
    params, far, axis = point_params(ev, weights, len(centres))
    return VisibilityFit(params=params, far_coef=far, axis_coef=axis, weights=weights,
                         n_pairs=int(y.size), n_positive=int(y.sum()), log_likelihood=loglik)


def reconstruction_arrays(rec, images=None):
    """``(points, centres, rotations, intrinsics, obs_image, obs_point)`` of a
    ``Reconstruction`` restricted to the image indices ``images`` (default: all; the
    observation image indices refer to the restricted list)."""
    images = np.arange(rec.n_images) if images is None else np.asarray(images, dtype=np.int64)
    img, pt = rec.views()
    pos = np.full(rec.n_images, -1)
    pos[images] = np.arange(images.size)
    sel = pos[img] >= 0
    return (rec.points, rec.centres[images], rec.rotations[images],
            [rec.image_camera(int(k)).intrinsics() for k in images], pos[img[sel]], pt[sel])


def fit_reconstruction(rec, images=None, ridge: float = RIDGE) -> VisibilityFit:
    """``fit_visibility`` of a ``Reconstruction``'s points from the images ``images``."""
    return fit_visibility(*reconstruction_arrays(rec, images), ridge=ridge)
