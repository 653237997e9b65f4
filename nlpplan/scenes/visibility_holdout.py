"""Checking the visibility model on held-out images of a reconstruction (numpy).

``holdout_predictions`` fits the model without the held-out images (their observations
removed, points left with fewer than 2 observing images dropped) and predicts, for each
held-out image at its real pose, the probability that it observes each remaining point;
``summarize`` turns predictions into precision, recall (at p >= 0.5), Brier score and
predicted over observed. ``nlpplan visibility`` and ``experiments/visibility_model.py`` use
both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model.visibility_model import hard_field_of_view, point_probabilities
from nlpplan.scenes.visibility_evidence import fit_visibility, reconstruction_arrays

# Probability at and above which a point counts as predicted observed.
THRESHOLD = 0.5
# Fewest observing images a point needs in the fitting images to stay in the map.
MIN_TRACK = 2


@dataclass
class HeldOutImage:
    """Predictions for one held-out image: ``name``, the map's ``point_ids`` (COLMAP
    POINT3D_IDs of the points kept), ``probability`` (learned, times the hard field of
    view), ``fov`` (the hard field-of-view test, 0/1) and ``observed`` (0/1, the image's
    real observations)."""

    name: str
    point_ids: np.ndarray
    probability: np.ndarray
    fov: np.ndarray
    observed: np.ndarray


def map_without(rec, held) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the fitting images (all but ``held``) and the mask (N,) of the points they
    observe in at least ``MIN_TRACK`` images."""
    held = np.atleast_1d(np.asarray(held, dtype=np.int64))
    fit_images = np.setdiff1d(np.arange(rec.n_images), held)
    img, pt = rec.views()
    sel = np.isin(img, fit_images)
    keep = np.bincount(pt[sel], minlength=rec.n_points) >= MIN_TRACK
    return fit_images, keep


def all_in_view(rec) -> np.ndarray:
    """(I, N) 0/1: the hard field-of-view test of every image for every point."""
    return np.array([hard_field_of_view(rec.image_camera(k).intrinsics(), rec.rotations[k],
                                        rec.centres[k], rec.points)
                     for k in range(rec.n_images)])


def predict_held_out(rec, held, in_view=None, drop=()) -> tuple[list[HeldOutImage], object]:
    """Fit without the images ``held`` (indices) and predict each of them; returns the
    predictions and the fit. ``in_view``: ``all_in_view(rec)`` when the caller has it;
    ``drop``: features left out of the fit (``fit_visibility``).
    ``SceneError`` when no point keeps 2 observing images."""
    fit_images, keep = map_without(rec, held)
    if not keep.any():
        raise SceneError(f"visibility: no point is observed in {MIN_TRACK} or more of the "
                         f"{fit_images.size} images left after holding out {len(held)}")
    sub = rec.subset(keep)
    V = (all_in_view(rec) if in_view is None else np.asarray(in_view))[:, keep]
    vi, vp = np.nonzero(V[fit_images])
    fit = fit_visibility(*reconstruction_arrays(sub, fit_images), in_view=(vi, vp),
                         drop=drop)
    img, pt = sub.views()
    out = []
    for k in np.atleast_1d(held):
        R, c = sub.rotations[k], sub.centres[k]
        fov = V[k].astype(float)
        prob = fov * point_probabilities(sub.points, c, R, fit.params, fit.far_coef,
                                         fit.axis_coef)
        observed = np.zeros(sub.n_points)
        observed[pt[img == k]] = 1.0
        out.append(HeldOutImage(sub.image_names[k], sub.point_ids, prob, fov, observed))
    return out, fit


def holdout_predictions(rec, names) -> list[HeldOutImage]:
    """Predictions for the images named ``names`` held out together, or for every image
    held out alone when ``names`` is ``"all"``. ``SceneError`` names an unknown image."""
    if names == "all":
        V = all_in_view(rec)
        return [predict_held_out(rec, [k], V)[0][0] for k in range(rec.n_images)]
    index = {n: k for k, n in enumerate(rec.image_names)}
    unknown = [n for n in names if n not in index]
    if unknown:
        raise SceneError(f"visibility --holdout: no image named {unknown[0]!r} in the model "
                         f"(images: {', '.join(rec.image_names[:5])}"
                         f"{' ...' if rec.n_images > 5 else ''})")
    if len(set(names)) == rec.n_images:
        raise SceneError("visibility --holdout: holding out every image leaves nothing to fit "
                         "on; use --holdout all for leave-one-image-out")
    return predict_held_out(rec, [index[n] for n in names])[0]


def summarize(probability, observed) -> dict:
    """Pooled summary of predictions: ``precision``, ``recall`` (at p >= 0.5; None when
    undefined), ``brier`` (mean squared error), ``predicted_over_observed`` (sum of p over
    the number observed; None when nothing was observed), and the counts."""
    p = np.asarray(probability, dtype=float)
    y = np.asarray(observed, dtype=float)
    pos = p >= THRESHOLD
    tp = float(np.sum(pos & (y > 0)))
    return {
        "precision": tp / pos.sum() if pos.any() else None,
        "recall": tp / y.sum() if y.sum() else None,
        "brier": float(np.mean((p - y) ** 2)) if p.size else None,
        "predicted_over_observed": float(p.sum() / y.sum()) if y.sum() else None,
        "observed": int(y.sum()), "predicted": float(p.sum()), "points": int(p.size)}


def summaries(images: list[HeldOutImage]) -> dict:
    """``{"fov": ..., "learned": ...}`` pooled over the held-out images."""
    obs = np.concatenate([h.observed for h in images])
    return {"fov": summarize(np.concatenate([h.fov for h in images]), obs),
            "learned": summarize(np.concatenate([h.probability for h in images]), obs)}
