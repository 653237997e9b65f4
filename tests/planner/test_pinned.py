"""Values pinned by hand: the two ellipsoid bounds and the hard visibility test at depths
just behind the camera (mutants of either passed the rest of the suite)."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.estimation import simulate_image
from nlpplan.model import constraints as cons
from nlpplan.model.camera import Intrinsics
from nlpplan.model.information import information_from_views, visibility_weight

INTR = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640.0, height=480.0)


def test_paper_bound_by_hand():
    # M = 6 cameras, n = M - 1 = 5 segments, q = 3:
    # L = 5^(1-3) ((U0 + beta Phi)/alpha + D0) + 5 + 5 d
    #   = (2.5e-3/1e-6 + 100) / 25 + 5 + 0.5 = 2600/25 + 5.5 = 109.5
    L = cons.paper_bound(n_cameras=6, q=3.0, alpha=1e-6, offset=0.1, u_prior=2e-3,
                         d_initial=100.0, beta_phi_initial=0.5e-3)
    assert L == pytest.approx(109.5, rel=1e-12)
    # q = 1: (M-1)^0 = 1, L = U0/alpha + D0 + M - 1 = 3 + 7 + 4
    assert cons.paper_bound(5, 1.0, 1.0, 0.0, 3.0, 7.0) == pytest.approx(14.0, rel=1e-12)


def test_tight_bound_by_hand():
    # L = ((U(P0) + beta Phi)/alpha + D0)^(1/q) + (M-1) d = (2000 + 197)^(1/3) + 0.5 = 13.5
    L = cons.tight_bound(n_cameras=6, q=3.0, alpha=1e-6, offset=0.1, u_initial=1.5e-3,
                         d_initial=197.0, beta_phi_initial=0.5e-3)
    assert L == pytest.approx(13.5, rel=1e-12)
    assert cons.tight_bound(6, 2.0, 1.0, 0.0, 9.0, 16.0) == pytest.approx(5.0, rel=1e-12)


# A camera at the origin looking along +y (up z): points on or near the optical axis at
# these depths; behind the camera (depth <= 0) they project near the image centre (the
# pinhole flips both coordinates), so only the depth test can reject them.
DEPTHS = np.array([-5.0, -1.0, -0.5, -1e-3, 0.0, 1e-3, 0.5, 1.0, 5.0])
R_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # rows x_c, y_c, z_c


def _axis_points():
    off = 0.01 * np.abs(DEPTHS) + 1e-4  # slightly off the axis, well inside the image
    return np.stack([off, DEPTHS, -off], axis=1)


def test_hard_test_rejects_points_just_behind_the_camera():
    X = _axis_points()
    Y = (R_Y @ X.T).T
    np.testing.assert_allclose(Y[:, 2], DEPTHS)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([INTR.fx * Y[:, 0] / Y[:, 2] + INTR.cx,
                       INTR.fy * Y[:, 1] / Y[:, 2] + INTR.cy])
    w = np.asarray(visibility_weight(INTR, uv, Y[:, 2], None, None), dtype=bool)
    expected = DEPTHS > 0
    np.testing.assert_array_equal(w, expected)


def test_hard_information_and_images_are_zero_behind_the_camera():
    X = _axis_points()
    L = information_from_views(INTR, X, [R_Y], [np.zeros(3)], 1.0, "hard")
    behind = DEPTHS < 0
    assert np.all(L[behind] == 0.0)
    assert np.all(L[DEPTHS > 0][:, [0, 3, 5]].sum(axis=1) > 0)
    _, mask = simulate_image(INTR, R_Y, np.zeros(3), X, 1.0, np.random.default_rng(0))
    np.testing.assert_array_equal(mask[DEPTHS != 0], DEPTHS[DEPTHS != 0] > 0)
