"""Figures that do not flatter: the per-point uncertainty ratio against numpy, the title's
numbers and its not-improved note, and equal 3D axis scale."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from nlpplan.app import plotting  # noqa: E402
from nlpplan.model.information import sym3_from_matrix  # noqa: E402


def spd(rng, n):
    A = rng.normal(size=(n, 3, 3))
    return A @ np.transpose(A, (0, 2, 1)) + 0.1 * np.eye(3)


def test_uncertainty_ratio_is_the_trace_of_the_covariances():
    rng = np.random.default_rng(0)
    prior = spd(rng, 8)
    post = prior + spd(rng, 8)
    expect = (np.trace(np.linalg.inv(post), axis1=1, axis2=2)
              / np.trace(np.linalg.inv(prior), axis1=1, axis2=2))
    got = plotting.uncertainty_ratio(sym3_from_matrix(prior), sym3_from_matrix(post))
    np.testing.assert_allclose(got, expect, rtol=1e-12)
    assert np.all(got < 1)  # information only adds


def test_title_gives_both_costs_and_says_when_the_plan_did_not_improve():
    result = {"optimized": {"cost": 5.290e-4, "relative_uncertainty": 0.5, "improved": True},
              "straight": {"cost": 5.271e-4, "relative_uncertainty": 0.6}}
    title = plotting.plan_title("m", result)
    assert "5.2900e-04" in title and "5.2710e-04" in title and "did not" not in title
    result["optimized"]["improved"] = False
    assert "did not improve" in plotting.plan_title("m", result)


def test_equal_scale_3d_axes():
    import matplotlib.pyplot as plt

    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    plotting.set_equal_3d(ax, [np.array([[0, 0, 0], [10, 1, 2.0]])])
    spans = [np.diff(lim)[0] for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    assert spans == pytest.approx([10, 10, 10])
    assert np.allclose(ax.get_box_aspect(), ax.get_box_aspect()[0])
    plt.close(fig)


def test_view_frame_puts_the_scene_up_vector_up():
    X = np.array([[0.0, -3.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    V = plotting.ViewFrame((0, -1, 0))  # COLMAP models: -y up
    Q = V.T(X)
    np.testing.assert_allclose(Q[0], [0, 0, 3])  # 3 units along -y: 3 up
    np.testing.assert_allclose(np.linalg.norm(Q, axis=1), np.linalg.norm(X, axis=1))
    assert np.linalg.det(V.B) > 0 and V.labels[2].startswith("-y (up)")
    frame = {"origin": (1.0, 0, 0), "up": (0, 0, 1.0), "north": (0, 1.0, 0), "scale": 2.0}
    E = plotting.ViewFrame((0, 0, 1), frame)
    np.testing.assert_allclose(E.T([[1.0, 1.0, 0.5]]), [[0.0, 2.0, 1.0]])  # east, north, up
    assert E.labels == ("east [m]", "north [m]", "up [m]")


def test_far_outliers_are_left_out_of_the_view_and_counted():
    rng = np.random.default_rng(1)
    P = np.vstack([rng.normal(size=(500, 3)), [[0, 0, 150.0], [90.0, 0, 0]]])
    keep = plotting.in_view(P)
    assert not keep[-2:].any() and keep[:-2].mean() > 0.97
