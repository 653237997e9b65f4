# Figure 1 of the paper: a robot approaches a doorway (a 5 x 5 grid of points on a 1 m x 2 m
# door frame, metres) while determining its geometry. The two history cameras (1.1 m apart,
# about 8 m from the door) triangulate the initial estimate; the goal is 3 m in front of the
# doorway, close enough for a good look and far enough for the whole frame to stay in view;
# four free waypoints; q = 3, alpha = 4.5e-7, one pixel of noise. The receding horizon flies
# the plan, re-planning after every image (see experiments/README.md).
name: doorway
seed: 0
camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, sigma: 1.0}
scene: {kind: doorway, rows: 5, cols: 5, door_width: 1.0, door_height: 2.0, center: [0, 8, 1]}
path:
  history: [[-3.0, 0.0, 1.0], [-2.0, 0.5, 1.0]]
  goal: [0.0, 5.0, 1.0]
  waypoints: 4
cost: {alpha: 4.5e-7, q: 3}
bound: tight
solver: {name: ipopt}
receding: {enabled: true, update_interest: true, trials: 20}
