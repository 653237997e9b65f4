# A stereo pair planned as one body: the doorway of Figure 1 (doorway.yaml) with two
# cameras 0.12 m apart on a horizontal baseline, the first at the body's origin, both
# looking along the body's z axis (the look-at direction), each with the `camera` intrinsics
# and one pixel of noise. Every waypoint takes one image per camera; the planner decides the
# body's path. `rotation` is body-to-camera (its rows the camera's axes in body
# coordinates: x right, y down, z forward), `position` the camera centre in body
# coordinates (metres). Compare with doorway.yaml (one camera): experiments/rigs.md.
name: stereo
seed: 0
camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, sigma: 1.0}
rig:
  - {rotation: identity, position: [0.0, 0.0, 0.0]}
  - {rotation: identity, position: [0.12, 0.0, 0.0]}
scene: {kind: doorway, rows: 5, cols: 5, door_width: 1.0, door_height: 2.0, center: [0, 8, 1]}
path:
  history: [[-3.0, 0.0, 1.0], [-2.0, 0.5, 1.0]]
  goal: [0.0, 5.0, 1.0]
  waypoints: 4
cost: {alpha: 4.5e-7, q: 3}
bound: tight
solver: {name: ipopt}
output: {figures: true}
