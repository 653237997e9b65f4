# Two point clusters (100 points each) 8 m either side of a 22 m path along the x axis
# (data/two_sides/two_sides.npz, written by `python experiments/orientation.py
# --make-scene`): their centroid lies on the path, so a camera aimed at it looks along the
# path and sees little of either. Orientation matters: compare camera.orientation look-at,
# yaw, yaw-pitch and free (experiments/orientation.md). Every point's prior is isotropic,
# 1 / (0.2 m)^2, as from earlier distant images; no receding flight (the prior is given).
name: two_sides
seed: 0
camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, distortion: [0, 0],
         sigma: 1.0, up: [0, 0, 1], orientation: yaw, pitch: 0.0}
scene: {kind: file, points: ../data/two_sides/two_sides.npz}
path:
  history: [[9, 0, 0], [7, 0, 0]]
  goal: [-15, 0, 0]
  waypoints: 4
  interest: centroid
  goal_orientation: free
cost: {alpha: 1.0e-7, q: 3, offset: 0}
visibility: {sharpness: 0.1}
bound: tight
solver: {name: ipopt, max_iter: 200, tol: 1.0e-8, hessian: exact}
receding: {enabled: false}
output: {figures: true}
