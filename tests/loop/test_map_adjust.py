"""The session map's adjustment on flat observations (``loop.map_adjust``) against
``estimation.bundle_adjust`` on dense arrays, its priors against
``information.information_from_views``, and the session map built with either."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.config import load_config
from nlpplan.app.options import session_from_config
from nlpplan.app.replay import image_keypoints
from nlpplan.codegen import build
from nlpplan.errors import SceneError, SessionError
from nlpplan.estimation import bundle_adjust, simulate_image, triangulate
from nlpplan.loop.map_adjust import (
    Observations,
    adjust_points,
    depths,
    finish,
    triangulate_points,
)
from nlpplan.loop.session_map import PointMap
from nlpplan.model.camera import (
    Intrinsics,
    project_points,
    projection_function,
    rotation_numeric,
)
from nlpplan.model.information import information_from_views
from nlpplan.scenes.colmap_reader import read_model

ROOT = Path(__file__).resolve().parents[2]
OPENCV = Intrinsics.of("opencv", 520.0, 505.0, 322.0, 241.0, 640.0, 480.0,
                       (-0.12, 0.03, 1e-3, -2e-3))
FISHEYE = Intrinsics.of("opencv_fisheye", 300.0, 300.0, 320.0, 240.0, 640.0, 480.0,
                        (0.05, -0.01, 2e-3, -1e-4))


def _scene(seed=3, n=400, k=7):
    """Points seen by ``k`` cameras (two camera models, per-view noise), some of them in a
    single view (held), some pixels moved far (outliers), starts off the solution."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-2, -1.5, 4], [2, 1.5, 8], size=(n, 3))
    cams = [OPENCV if j % 3 else FISHEYE for j in range(k)]
    sigmas = [0.5 + 0.25 * j for j in range(k)]
    Rs, cs, obs, masks = [], [], [], []
    for j in range(k):
        c = np.array([-1.5 + 3.0 * j / (k - 1), 0.3 * np.sin(j), 0.2 * j])
        R = rotation_numeric(c, np.array([0.0, 0.0, 6.0]), np.array([0.0, -1.0, 0.0]))
        o, m = simulate_image(cams[j], R, c, X, 0.7, rng)
        m &= rng.random(n) < 0.75  # tracks of differing lengths
        o[~m] = np.nan
        Rs.append(R), cs.append(c), obs.append(o), masks.append(m)
    for j, i in ((0, 5), (2, 17), (4, 40)):  # outliers, in three points
        obs[j][np.flatnonzero(masks[j])[i]] += 25.0
    X0 = X + rng.normal(scale=0.05, size=X.shape)
    X0[:10] += rng.normal(scale=2.0, size=(10, 3))  # far starts: rejected steps, damping
    return cams, sigmas, Rs, cs, obs, masks, X0


def _flat(obs, masks):
    """The dense views as flat observations (view-major, points in a shuffled order)."""
    rng = np.random.default_rng(0)
    rows = [(i, j) for j, m in enumerate(masks) for i in np.flatnonzero(m)]
    rows = [rows[r] for r in rng.permutation(len(rows))]
    point = np.array([i for i, _ in rows])
    view = np.array([j for _, j in rows])
    uv = np.array([obs[j][i] for i, j in rows])
    return Observations.of(point, view, uv, obs[0].shape[0], len(obs))


def _functions(cams):
    return [projection_function(c) for c in cams]


@pytest.mark.parametrize("max_iter", [20, 2])
def test_flat_adjustment_equals_the_dense_bundle_adjustment(max_iter):
    """The same points (1e-9 of their distance to the first camera; bitwise in practice),
    iterations, held points, rms and convergence as ``bundle_adjust`` on dense arrays,
    with OPENCV and fisheye cameras, held points, outliers and far starts."""
    cams, _, Rs, cs, obs, masks, X0 = _scene()
    want, info_w = bundle_adjust(cams, Rs, cs, obs, masks, X0, max_iter=max_iter,
                                 underdetermined="keep")
    got, info_g = adjust_points(_functions(cams), Rs, cs, _flat(obs, masks), X0,
                                max_iter=max_iter)
    assert info_w["held"].size > 0
    np.testing.assert_array_equal(info_g["held"], info_w["held"])
    np.testing.assert_array_equal(got[info_w["held"]], X0[info_w["held"]])
    dist = np.linalg.norm(want - cs[0], axis=1)
    assert np.max(np.linalg.norm(got - want, axis=1) / dist) <= 1e-9
    assert info_g["iterations"] == info_w["iterations"]
    assert info_g["converged"] == info_w["converged"] == (max_iter == 20)
    for key in ("rms_px", "initial_rms_px"):
        assert info_g[key] == pytest.approx(info_w[key], rel=1e-12)
    assert info_g["rms_px"] < info_g["initial_rms_px"]


def test_priors_and_worst_errors_equal_the_per_view_references():
    """``finish``'s priors against ``information_from_views`` (each view's camera and
    noise, the observed masks) and its worst errors against a loop over the views."""
    cams, sigmas, Rs, cs, obs, masks, X0 = _scene(seed=5)
    X, _ = bundle_adjust(cams, Rs, cs, obs, masks, X0, underdetermined="keep")
    L, worst = finish(_functions(cams), Rs, cs, _flat(obs, masks), X, sigmas)
    ref = sum(information_from_views(c, X, [R], [p], s, observed=[m])
              for c, R, p, s, m in zip(cams, Rs, cs, sigmas, masks, strict=True))
    assert np.max(np.abs(L - ref)) <= 1e-12 * np.max(np.abs(ref))
    want = np.zeros(X.shape[0])
    for c, R, p, o, m in zip(cams, Rs, cs, obs, masks, strict=True):
        uv, _ = project_points(c, R, p, X)
        want[m] = np.maximum(want[m], np.hypot(*(uv[m] - o[m]).T))
    np.testing.assert_allclose(worst, want, rtol=1e-12, atol=1e-12)
    assert np.sum(worst > 10.0) >= 3  # the outliers show


def test_flat_triangulation_equals_the_dense_one():
    """``triangulate_points`` against ``estimation.triangulate`` (midpoint, refinement) and
    its depths against ``project_points``'; fewer than two views and parallel rays raise."""
    cams, _, Rs, cs, obs, masks, _ = _scene(seed=11)
    two = np.sum(masks, axis=0) >= 2
    obs, masks = [o[two] for o in obs], [m[two] for m in masks]
    want = triangulate(cams, Rs, cs, obs, masks)
    flat = _flat(obs, masks)
    got = triangulate_points(cams, _functions(cams), Rs, cs, flat)
    dist = np.linalg.norm(want - cs[0], axis=1)
    assert np.max(np.linalg.norm(got - want, axis=1) / dist) <= 1e-9
    z = depths(Rs, cs, flat, got)
    for j in range(len(Rs)):
        rows = np.flatnonzero(flat.view == j)
        _, ref = project_points(cams[j], Rs[j], cs[j], got[flat.point[rows]])
        np.testing.assert_allclose(z[rows], ref, rtol=1e-12)
    one = Observations.of([0, 0, 1], [0, 1, 0], np.full((3, 2), 300.0), 2, 2)
    with pytest.raises(SceneError, match="fewer than 2 views"):
        triangulate_points(cams[:2], _functions(cams[:2]), Rs[:2], cs[:2], one)
    same = Observations.of([0, 0], [0, 1], [[300.0, 200.0], [300.0, 200.0]], 1, 2)
    with pytest.raises(SceneError, match="parallel viewing rays"):
        triangulate_points([cams[1]] * 2, _functions([cams[1]] * 2), [Rs[0], Rs[0]],
                           [cs[0], cs[0] + 1e-9], same)


def test_bad_observations_are_refused():
    with pytest.raises(SceneError, match="out of range"):
        Observations.of([0, 3], [0, 1], np.zeros((2, 2)), 3, 2)
    with pytest.raises(SceneError, match="finite"):
        Observations.of([0, 1], [0, 1], [[1.0, np.nan], [0.0, 0.0]], 3, 2)
    with pytest.raises(SceneError, match="one row per observation"):
        Observations.of([0, 1], [0], np.zeros((2, 2)), 3, 2)


@pytest.mark.slow
@pytest.mark.parametrize("compiled", [
    False, pytest.param(True, marks=[pytest.mark.compiler, pytest.mark.skipif(
        build.find_compiler() is None, reason="no C compiler on PATH")])])
def test_session_maps_on_flat_and_dense_arrays_are_equal(compiled):
    """lund_door's first images (incremental and full updates, CasADi's or the compiled
    projections): the map on flat observations equals the one ``bundle_adjust`` builds on
    dense arrays after every image: the same ids, points to 1e-9 of their distance to the
    first camera, priors to 1e-9 relative, the same rms."""
    cfg = load_config(ROOT / "configs/lund_door.yaml")
    rec = read_model(cfg.scene.path)
    base = session_from_config(cfg).map
    maps = {s: PointMap(base.intrinsics, base.sigma, dataclasses.replace(
        base.options, sparse=s, full_every=3, compiled=compiled)) for s in (True, False)}
    for k in range(5):
        obs = image_keypoints(rec, k)
        infos = {s: m.add(rec.image_names[k], rec.rotations[k], rec.centres[k], obs)
                 for s, m in maps.items()}
        a, b = maps[False], maps[True]
        np.testing.assert_array_equal(a.ids, b.ids)
        assert infos[True]["rms_px"] == pytest.approx(infos[False]["rms_px"], rel=1e-12)
        assert infos[True]["adjusted"] == infos[False]["adjusted"]
        if a.ids.size:
            dist = np.linalg.norm(a.points - np.asarray(a.centres[0]), axis=1)
            assert np.max(np.linalg.norm(a.points - b.points, axis=1) / dist) <= 1e-9
            assert np.max(np.linalg.norm(a.prior - b.prior, axis=1)
                          / np.linalg.norm(a.prior, axis=1)) <= 1e-9
    assert a.n_points > 1000 and a.dropped == b.dropped


def test_an_image_with_a_bad_pixel_is_refused_whole():
    """``PointMap.add`` refuses observations that are not one (u, v) per point id, and
    the map keeps no trace of the image (tracks, flat log, cameras)."""
    m = PointMap(OPENCV, 1.0)
    m.add("a", np.eye(3), np.zeros(3), {1: (300.0, 200.0), 2: np.array([310.0, 210.0])})
    for bad in ({1: (301.0, 201.0, 1.0)}, {1: (301.0,), 2: (1.0, 2.0)}, {3: "uv"}):
        with pytest.raises(SessionError, match=r"one pixel \(u, v\)"):
            m.add("b", np.eye(3), np.ones(3), bad)
        assert m.tracks == {1: [(0, 300.0, 200.0)], 2: [(0, 310.0, 210.0)]}
        assert len(m._log) == len(m.cameras) == len(m.centres) == 1


@pytest.mark.parametrize("bad,match", [
    ({5: (1.0, 2.0), True: (1.0, 2.0)}, "point ids must be integers, got True"),
    ({5: (1.0, 2.0), np.bool_(True): (1.0, 2.0)}, "point ids must be integers"),
    ({1: (1.0, 2.0), 2.0: (1.0, 2.0)}, "point ids must be integers, got 2.0"),
    ({1: (1.0, 2.0), 2**63: (1.0, 2.0)}, r"point id 9223372036854775808 is outside"),
    ({1: (1.0, 2.0), 7: (1.0, 2.0, 3.0)}, r"observations\[7\] must be a finite pixel"),
    ({1: (1.0, 2.0), 7: "uv"}, r"observations\[7\] must be a finite pixel"),
    ({1: (1.0, 2.0), 7: (np.inf, 2.0)}, r"observations\[7\] must be a finite pixel"),
    ({1: [1.0, 2.0], 7: [[1.0, 2.0]]}, r"observations\[7\] must be a finite pixel"),
])
def test_session_keypoints_are_checked_all_at_once_and_named_one_by_one(bad, match):
    """``Session.add_image``'s keypoint check (arrays first, then the first bad entry
    named) refuses what the entry-by-entry check refused, with its message; good keypoints
    keep their ids as ints and their pixels as floats."""
    from nlpplan.loop.session import _checked_observations

    with pytest.raises(SessionError, match=match):
        _checked_observations(bad)
    good = _checked_observations({np.int64(4): (1, 2), -3: np.array([0.5, 7.0])})
    assert [type(k) for k in good] == [int, int] and list(good) == [4, -3]
    np.testing.assert_array_equal(good[4], [1.0, 2.0])
    assert good[-3].dtype == float and _checked_observations({}) == {}
