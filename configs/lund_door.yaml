# A real reconstruction: the Lund door (data/lund_door, COLMAP text model, 11,384 points, 12
# images taken walking along a facade; gtsfm test data, BSD-3-Clause). Every point is kept;
# its prior is the information of the images in its own track, with their real poses,
# intrinsics and distortion, at one pixel of noise. The history is the 12 cameras in
# image-name order; the last (DSC_0012) is the start. The planning camera is the model's
# (scene.intrinsics: model, the default; `scene.intrinsics: config` plans with `camera:` as
# written instead). The model's world has -y up (nlpplan.colmap.estimate_up); units are the
# reconstruction's (the cameras are about 1.3 apart, the facade about 19 in front of them).
# The goal walks 9 units towards the door.
name: lund_door
seed: 0
camera: {sigma: 1.0, up: [0, -1, 0]}
scene:
  kind: colmap
  path: ../data/lund_door
  # optional outlier filters: min_track (images), max_error (px), box_percentile (q)
path:
  goal: [1.0, 0.0, 8.0]
  waypoints: 4
cost: {alpha: 1.0e-5, q: 2}
bound: tight
# lm with the exact Hessian: the real-map default chosen in experiments/real_maps.md (within
# 0.03 % of the best of four solvers on all 24 cases there, converged on all, the fastest);
# 1.4 s per plan at full size, the continuation's re-solves included (docs/performance.md).
solver: {name: lm, hessian: exact, max_iter: 200}
output: {figures: true}
