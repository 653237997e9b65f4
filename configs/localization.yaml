# Pose-aware planning: a scene where localizing the future cameras matters. A few
# points near the path (12, 4-6 m beside it) and many far (150, 14-18 m away); the points
# file is written by experiments/pose_aware/make_scene.py (estimate = truth; the prior comes
# from the two history images). The future poses are estimated with the points
# (cost.poses: estimated, pose priors 0.02 rad / 0.2 m) and the receding horizon flies with
# the full bundle adjustment (loop/gtsam_ba.py; extra nlpplan[slam], checked before any
# solve). Solver: lm with the exact Hessian, which converges here (34 iterations); the
# experiment's SQP (experiments/pose_aware/) ends at max_iter under the current visibility
# defaults, IPOPT-GN needs 200+ iterations. It runs about 11 min on a 2-core machine the
# first time (4 min of it compiling the pose-aware shapes, K = 4 to 1), less from the
# compile cache; with --progress each receding solve prints its trial, the time so far and
# an estimate of the time left.
name: localization
seed: 0
camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, sigma: 1.0}
scene: {kind: file, points: ../data/localization_points.npz, regularization: 1.0e-2}
path:
  history: [[3.0, 0.0, 0.0], [1.5, 0.0, 0.0]]
  goal: [-10.0, 0.0, 0.0]
  waypoints: 4
  interest: centroid
cost: {alpha: 1.0e-7, q: 3, poses: estimated, pose_prior_sigma: [0.02, 0.2]}
bound: tight
solver: {name: lm, hessian: exact, max_iter: 200}
receding: {enabled: true, update_interest: true, trials: 20}
