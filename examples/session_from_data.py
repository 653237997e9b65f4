"""Drive an online Session from your own data: images with their poses and your own
keypoints (a point id and a pixel per keypoint), the session mapping and planning after
each image.

    python examples/session_from_data.py

Your data here is a list of ``(image_id, R, centre, keypoints)``: ``R`` the world-to-camera
rotation (3 x 3, ``Y = R (X - centre)``; image x right, y down, z forward), ``centre`` the
camera centre [your map units], ``keypoints`` a dict point id -> (u, v) [px], the same id
for the same 3D point in every image. This script makes such a list from the shipped
COLMAP model (its first images and 400 of its tracks) so that it runs as it is; put your
tracker's output in ``my_images()`` instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import nlpplan

ROOT = Path(__file__).resolve().parents[1]


def my_images(n_images: int = 5, n_tracks: int = 400):
    rec = nlpplan.read_model(ROOT / "data" / "lund_door")
    keep = set(np.random.default_rng(0).choice(rec.point_ids, n_tracks, replace=False))
    for k in range(n_images):
        sel = np.flatnonzero(rec.track_image == k)
        kps = {int(p): xy for p, xy in zip(rec.point_ids[rec.track_point[sel]],
                                          rec.track_xy[sel], strict=True) if p in keep}
        yield rec.image_names[k], rec.rotations[k], rec.centres[k], kps


def main() -> list:
    camera = nlpplan.Intrinsics(fx=2435.38, fy=2435.38, cx=648.0, cy=968.0, width=1296,
                                height=1936, k1=-0.0336422)  # your camera [px]
    options = nlpplan.PlannerOptions(intrinsics=camera, up=(0.0, -1.0, 0.0), alpha=1e-5,
                                     waypoints=3, solver=nlpplan.SolverOptions(max_iter=50))
    session = nlpplan.Session(options, nlpplan.SessionOptions(goal=(2.0, 0.0, 9.0)))
    plans = []
    for image_id, R, centre, keypoints in my_images():
        info = session.add_image(image_id, R, centre, keypoints)
        if session.n_points:
            plan = session.plan()
            plans.append(plan)
            print(f"{image_id}: {session.n_points} map points (+{info['entered']}), "
                  f"plan {plan.status}, U {plan.uncertainty:.3g}, next camera "
                  f"{np.round(plan.path[1], 2).tolist()}")
    return plans


if __name__ == "__main__":
    main()
