# Figure 2 of the paper: the robot passes (right to left) by a point cloud and may make a
# detour to see it better. Scene units are metres; the camera is a 640x480 pinhole with
# f = 500 px and one pixel of noise. The paper gives no dimensions: the cloud (4 m x 2 m x
# 2 m, 200 points) is 8 m beside a 20 m path, so that alpha = 1e-6 keeps the path almost
# straight and the Table 1 values 1e-7 .. 0.2e-7 make ever larger detours (see
# experiments/README.md). The initial estimate is triangulated from the two history images
# (2 m apart), as in the paper; the receding horizon then flies the plan, one image per
# waypoint, re-planning after each (and the straight path with the same noise).
name: pointcloud
seed: 0
camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, distortion: [0, 0],
         sigma: 1.0, up: [0, 0, 1]}
scene: {kind: cloud, n_points: 200, center: [-5, 8, 0], extent: [4, 2, 2]}
path:
  history: [[7, 0, 0], [5, 0, 0]]
  goal: [-15, 0, 0]
  waypoints: 4
  interest: centroid
cost: {alpha: 0.5e-7, q: 3, offset: 0}
visibility: {sharpness: 0.1}
bound: tight
solver: {name: ipopt, max_iter: 200, tol: 1.0e-8, hessian: exact}
receding: {enabled: true, update_interest: true, trials: 1}
output: {figures: true}
