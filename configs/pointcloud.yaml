# Figure 2 of the paper: the robot passes (right to left) by a point cloud and may make a
# detour to see it better. Scene units are metres; the camera is a 640x480 pinhole with
# f = 500 px and one pixel of noise. The initial estimate is triangulated from the two
# history images (1 m apart, about 4 m from the cloud), as in the paper.
name: pointcloud
seed: 0
camera: {fx: 500, fy: 500, cx: 320, cy: 240, width: 640, height: 480, distortion: [0, 0],
         sigma: 1.0, up: [0, 0, 1]}
scene: {kind: cloud, n_points: 200, center: [0, 4, 0], extent: [4, 1, 2]}
path:
  history: [[6, 0, 0], [5, 0, 0]]
  goal: [-5, 0, 0]
  waypoints: 4
  interest: centroid
cost: {alpha: 0.5e-7, q: 3, offset: 0}
visibility: {sharpness: 0.1}
bound: tight
solver: {name: ipopt, max_iter: 200, tol: 1.0e-8, hessian: exact}
output: {figures: true}
