# Table 1 of the paper: the Figure 2 scene (configs/pointcloud.yaml; same camera, cloud and
# path) flown with the receding horizon for three path weights, optimized against straight.
# Each alpha runs the same 50 noise trials (seeds derived from `seed` and the trial), and the
# straight path of a trial sees exactly the noise of its optimized path. Writes
# result.json["table"] and table1.md: means over the trials with 95% intervals of the
# relative error U_final / U_0 and the reconstruction error (1/N) sum |X - X_true| [m].
#   nlpplan run configs/table1.yaml --workers 2 --out experiments/table1
name: table1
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
receding: {enabled: true, update_interest: true, trials: 50}
sweep:
  cost.alpha: [1.0e-7, 0.5e-7, 0.2e-7]
output: {figures: true}
