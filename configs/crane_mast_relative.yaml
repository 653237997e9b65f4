# A real reconstruction with far, ill-conditioned points: the crane mast (data/crane_mast,
# COLMAP text model, 2,122 points, 8 drone images flown along x; gtsfm test data,
# BSD-3-Clause). Every point is kept; its prior is the information of the images in its
# own track. A handful of far points dominate the mean trace (the largest prior trace is 1.0
# against a median of 1.2e-5): under `criterion: a-opt` no path moves it, and the plan is
# the straight line (U/U0 0.939 for both, gain 1.0000). `relative-a` weighs every point by
# its own relative improvement trace(Sigma_i) / trace(Sigma0_i), and the plan leaves the
# line (tests/test_criteria.py checks both). alpha: alpha D(straight) = U0 / 10 (U0 = 1
# under relative-a; for a-opt, U0 = 9.5e-4, the same rule gives alpha = 1e-5).
# The goal is 3 units further along the flight direction; up is -y (the model's world).
name: crane_mast_relative
seed: 0
camera: {sigma: 1.0, up: [0, -1, 0]}
scene:
  kind: colmap
  path: ../data/crane_mast
path:
  goal: [-8.0, 0.0, 0.9]
  waypoints: 4
cost: {alpha: 1.0e-2, q: 2, criterion: relative-a}
bound: tight
solver: {name: lm, hessian: exact, max_iter: 200}
output: {figures: true}
