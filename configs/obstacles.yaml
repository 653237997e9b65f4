# Obstacles: the point-cloud pass-by of Figure 2 with alpha large enough that the plan stays
# nearly straight, and a ball (a tree, say) right on the straight line. The plan must leave
# the straight line to clear the ball by its safety margin; the pillar (a box) between the
# path and the cloud and the floor (a half-space) bound the detour. Obstacles are soft
# potentials (beta * weight at their surface, zero beyond the margin) evaluated at every
# camera and 4 points inside every segment; `hard: true` makes one a constraint instead
# (solver ipopt or sqp). Scene units are metres.
name: obstacles
seed: 0
camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, sigma: 1.0,
         up: [0, 0, 1]}
scene: {kind: cloud, n_points: 200, center: [0, 8, 0], extent: [4, 2, 2]}
path:
  history: [[12, 0, 0], [10, 0, 0]]
  goal: [-10, 0, 0]
  waypoints: 6
cost: {alpha: 1.0e-6, q: 3, beta: 1.0}
obstacles:
  - {kind: sphere, center: [0, -0.3, 0], radius: 1.0, margin: 0.3}
  - {kind: box, lower: [-6, 2.5, -2], upper: [-5, 3.5, 2], margin: 0.3}
  - {kind: halfspace, point: [0, 0, -1.5], normal: [0, 0, 1], margin: 0.3}
bound: tight
solver: {name: ipopt, hessian: gauss-newton, max_iter: 300}
output: {figures: true}
