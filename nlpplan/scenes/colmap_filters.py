"""COLMAP's own kind of point filters, applied by default to every COLMAP scene.

A raw model from the wild can hold a point behind (or at the centre of) one of its
observing cameras, a point triangulated from nearly parallel rays, or an observation far
from its point's projection; each breaks the track prior (an infinite or singular
information). COLMAP's mapper filters the same three things (``filter_max_reproj_error``
4 px, ``filter_min_tri_angle`` 1.5 deg, positive depth); here:

- ``positive_depth``: points with a depth at most ``MIN_DEPTH_REL`` times the median
  observation distance in any observing image are dropped (behind or at that camera);
  first, so that such a point is dropped for what it is, in every observing image;
- ``max_reprojection_error`` [px]: observations whose distance to the point's projection
  (pose, intrinsics, distortion of their image) exceeds it are removed (as COLMAP does),
  then points left with fewer than 2 observing images are dropped;
- ``min_triangulation_angle`` [deg]: points whose largest angle between two observing rays
  is smaller are dropped.

Each filter is optional (``None`` / ``False`` switches it off) and says what it dropped
(how many, and the POINT3D_IDs of up to ``NOTE_IDS`` of them).
"""

from __future__ import annotations

import numpy as np

from nlpplan.errors import ColmapError

# Depth floor relative to the median camera-point distance of the observations [-].
MIN_DEPTH_REL = 1e-9
# Points per chunk times (longest track)^2 in the pairwise-angle computation.
ANGLE_CHUNK = 4_000_000
# POINT3D_IDs a note lists of the points a filter dropped (then "and k more").
NOTE_IDS = 20
# Defaults (the scene.* config keys): COLMAP's mapper values.
DEFAULT_MAX_REPROJECTION_ERROR = 4.0
DEFAULT_MIN_TRIANGULATION_ANGLE = 1.5


def observation_depths(rec) -> np.ndarray:
    """(T,) depth of each stored observation's point in its image [model units]."""
    Y = np.einsum("tij,tj->ti", rec.rotations[rec.track_image],
                  rec.points[rec.track_point] - rec.centres[rec.track_image])
    return Y[:, 2]


def max_triangulation_angles(rec) -> np.ndarray:
    """(N,) largest angle [deg] between two observing rays of each point (0 for a point
    seen from one camera position)."""
    v = rec.centres[rec.track_image] - rec.points[rec.track_point]
    dist = np.linalg.norm(v, axis=1)
    v = v / np.maximum(dist, 1e-300)[:, None]
    order = np.argsort(rec.track_point, kind="stable")
    counts = np.bincount(rec.track_point, minlength=rec.n_points)
    if counts.size == 0:
        return np.zeros(0)
    L = int(counts.max())
    slot = np.arange(order.size) - np.repeat(np.cumsum(counts) - counts, counts)
    V = np.full((rec.n_points, L, 3), np.nan)
    V[rec.track_point[order], slot] = v[order]
    out = np.zeros(rec.n_points)
    step = max(1, ANGLE_CHUNK // max(L * L, 1))
    for a in range(0, rec.n_points, step):
        G = np.einsum("nik,njk->nij", V[a:a + step], V[a:a + step])
        out[a:a + step] = np.nanmin(np.where(np.isnan(G), 1.0, G), axis=(1, 2))
    return np.degrees(np.arccos(np.clip(out, -1.0, 1.0)))


def dropped_ids(rec, bad: np.ndarray) -> str:
    """`` (POINT3D_ID a, b, ...)``: the model's ids of the points where ``bad`` (N,), at most
    ``NOTE_IDS`` of them, for a note."""
    ids = [int(i) for i in np.asarray(rec.point_ids)[np.asarray(bad, dtype=bool)]]
    more = f" and {len(ids) - NOTE_IDS} more" if len(ids) > NOTE_IDS else ""
    return f" (POINT3D_ID {', '.join(map(str, ids[:NOTE_IDS]))}{more})" if ids else ""


def without_observations(rec, keep_obs: np.ndarray):
    """The model with only the observations where ``keep_obs`` (T,) is true."""
    import dataclasses

    keep_obs = np.asarray(keep_obs, dtype=bool)
    return dataclasses.replace(rec, track_point=rec.track_point[keep_obs],
                               track_image=rec.track_image[keep_obs],
                               track_xy=rec.track_xy[keep_obs])


def colmap_filters(rec, max_reprojection_error: float | None = DEFAULT_MAX_REPROJECTION_ERROR,
                   positive_depth: bool = True,
                   min_triangulation_angle: float | None = DEFAULT_MIN_TRIANGULATION_ANGLE):
    """Apply the filters (module docstring) in that order.

    Returns
    -------
    The filtered ``Reconstruction`` and one note per filter that removed something (and a
    note of the filters that ran). ``ColmapError`` when no point is left.
    """
    n = rec.n_points
    notes, ran = [], []
    if positive_depth:
        ran.append("positive depth")
        depth = observation_depths(rec)
        dist = np.linalg.norm(rec.points[rec.track_point] - rec.centres[rec.track_image],
                              axis=1)
        floor = MIN_DEPTH_REL * (float(np.median(dist)) if dist.size else 1.0)
        bad = np.zeros(rec.n_points, dtype=bool)
        bad[rec.track_point[~(depth > floor)]] = True
        if bad.any():
            notes.append(f"scene.positive_depth: dropped {int(bad.sum())} of {n} points "
                         "behind or at the centre of an observing image"
                         + dropped_ids(rec, bad))
            rec = rec.subset(~bad)
    if max_reprojection_error is not None:
        ran.append(f"reprojection error <= {max_reprojection_error:g} px")
        err = rec.reprojection_errors()
        bad = ~(err <= max_reprojection_error)  # NaN: bad
        if bad.any():
            before = rec.track_lengths() >= 2
            rec = without_observations(rec, ~bad)
            lost = before & (rec.track_lengths() < 2)
            notes.append(f"scene.max_reprojection_error {max_reprojection_error:g} px: removed "
                         f"{int(bad.sum())} of {bad.size} observations farther from their "
                         f"point's projection; dropped {int(lost.sum())} points left with "
                         "fewer than 2 observing images" + dropped_ids(rec, lost))
            rec = rec.subset(~lost)
    if min_triangulation_angle is not None:
        ran.append(f"triangulation angle >= {min_triangulation_angle:g} deg")
        bad = max_triangulation_angles(rec) < min_triangulation_angle
        if bad.any():
            notes.append(f"scene.min_triangulation_angle {min_triangulation_angle:g} deg: "
                         f"dropped {int(bad.sum())} of {n} points whose observing rays are "
                         f"more nearly parallel{dropped_ids(rec, bad)}")
            rec = rec.subset(~bad)
    if rec.n_points == 0:
        raise ColmapError(f"scene: COLMAP's point filters dropped all {n} points of the model "
                          f"({'; '.join(notes)}); relax scene.max_reprojection_error, "
                          "scene.positive_depth or scene.min_triangulation_angle")
    if ran:
        notes.insert(0, f"COLMAP point filters ({', '.join(ran)}): kept {rec.n_points} of {n}"
                        " points")
    return rec, notes
