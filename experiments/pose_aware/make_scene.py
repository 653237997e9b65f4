"""Writes data/localization_points.npz, the scene of configs/localization.yaml: a few points
near the path (a sparse strip 4-6 m beside it, where views of them localize the camera) and
many far (a dense cloud 14-18 m away, well triangulated already, whose pixels barely move
with the camera's position). Run from the repository root:
``python experiments/pose_aware/make_scene.py``."""

import numpy as np

rng = np.random.default_rng(14)
near = rng.uniform([-7.0, 4.0, -1.0], [0.0, 6.0, 1.0], (12, 3))
far = rng.uniform([-8.0, 14.0, -2.0], [0.0, 18.0, 2.0], (150, 3))
truth = np.vstack([near, far])
np.savez("data/localization_points.npz", points=truth, points_true=truth)
print(f"data/localization_points.npz: {len(near)} near, {len(far)} far points")
