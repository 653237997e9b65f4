# A real reconstruction: the crane mast (data/crane_mast, COLMAP text model, 2,122 points, 8
# drone images flown sideways past a crane mast; gtsfm test data, BSD-3-Clause). Each point's
# prior is the information of the images in its own track, with their real poses,
# intrinsics and distortion, at one pixel of noise. box_percentile drops the far outlier
# points (outside the 1st-99th percentile box on any axis; counted in result.json): kept, a
# few far, ill-conditioned points carry most of the mean trace U_0 and no path changes it.
# The history is the 8 cameras in image-name order; the last is the start. The planning
# camera is the model's (4056 x 3040 px, f = 2333 px). The model's world has -y up; units
# are the reconstruction's (the cameras are about 1.6 apart, the mast about 3.5 in front of
# them). The goal continues the flight about three camera spacings further along -x;
# alpha puts alpha D(straight) near U_0 / 10 (see experiments/real_maps.md).
name: crane_mast
seed: 0
camera: {sigma: 1.0, up: [0, -1, 0]}
scene:
  kind: colmap
  path: ../data/crane_mast
  box_percentile: 1
path:
  goal: [-10.0, 0.0, 1.1]
  waypoints: 4
cost: {alpha: 2.5e-7, q: 2}
bound: tight
# lm with the exact Hessian: the real-map default chosen in experiments/real_maps.md.
solver: {name: lm, hessian: exact, max_iter: 200}
output: {figures: true}
