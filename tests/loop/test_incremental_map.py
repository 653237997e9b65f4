"""The session map's incremental update (``MapOptions.full_every``) against the full
adjustment, and its compiled projections (``codegen.kernels.pointwise``) against CasADi's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.config import load_config
from nlpplan.app.options import session_from_config
from nlpplan.app.replay import image_keypoints
from nlpplan.codegen import build
from nlpplan.errors import SessionError
from nlpplan.loop.session_map import MapOptions, PointMap
from nlpplan.model.camera import Intrinsics, projection_function, rotation_numeric
from nlpplan.model.information import view_information_function
from nlpplan.scenes.colmap_reader import read_model

ROOT = Path(__file__).resolve().parents[2]
COMPILER = build.find_compiler()
requires_cc = pytest.mark.skipif(COMPILER is None, reason="no C compiler on PATH")
IMAGES = 6


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nlpplan-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder))
        yield folder


@pytest.fixture(scope="module")
def lund():
    cfg = load_config(ROOT / "configs/lund_door.yaml")
    return cfg, read_model(cfg.scene.path)


def _maps(cfg, **variants):
    base = session_from_config(cfg).map
    return {tag: PointMap(base.intrinsics, base.sigma, dataclasses.replace(base.options, **kw))
            for tag, kw in variants.items()}


def _assert_equivalent(a: PointMap, b: PointMap):
    """Same points in the map; positions to 1e-8 of their distance to the first camera,
    priors to 1e-6 relative (a converged point the full update adjusts again moves by
    rounding-level steps, amplified along the ray of an ill-conditioned point)."""
    np.testing.assert_array_equal(a.ids, b.ids)
    if not a.ids.size:
        return
    dist = np.linalg.norm(a.points - np.asarray(a.centres[0]), axis=1)
    assert np.max(np.linalg.norm(a.points - b.points, axis=1) / dist) < 1e-8
    assert np.max(np.linalg.norm(a.prior - b.prior, axis=1)
                  / np.linalg.norm(a.prior, axis=1)) < 1e-6


@pytest.mark.slow
def test_incremental_updates_equal_the_full_adjustment(lund):
    """lund_door's first images: the incremental map (full every 4) equals the map adjusted
    in full after every image, after every image; the points an image did not observe keep
    their estimate and prior exactly."""
    cfg, rec = lund
    maps = _maps(cfg, full={"full_every": 1}, inc={"full_every": 4})
    for k in range(IMAGES):
        obs = image_keypoints(rec, k)
        before = {int(i): (x.copy(), p.copy()) for i, x, p in
                  zip(maps["inc"].ids, maps["inc"].points, maps["inc"].prior, strict=False)}
        infos = {tag: m.add(rec.image_names[k], rec.rotations[k], rec.centres[k], obs)
                 for tag, m in maps.items()}
        _assert_equivalent(maps["full"], maps["inc"])
        if (k + 1) % 4 and k > 1:  # an incremental step: fewer points adjusted
            assert infos["inc"]["adjusted"] < infos["full"]["adjusted"]
            m = maps["inc"]
            for i, x, p in zip(m.ids, m.points, m.prior, strict=True):
                if int(i) not in obs and int(i) in before:
                    assert np.array_equal(x, before[int(i)][0])
                    assert np.array_equal(p, before[int(i)][1])
    assert maps["inc"].n_points > 1000


@pytest.mark.slow
@pytest.mark.compiler
@requires_cc
def test_compiled_map_updates_equal_the_virtual_machines(lund):
    """The map with compiled projections (incremental, full every 4) equals CasADi's
    full one over lund_door's first images."""
    cfg, rec = lund
    maps = _maps(cfg, vm={"full_every": 1}, compiled={"full_every": 4, "compiled": True})
    for k in range(IMAGES - 2):
        for m in maps.values():
            m.add(rec.image_names[k], rec.rotations[k], rec.centres[k], image_keypoints(rec, k))
        _assert_equivalent(maps["vm"], maps["compiled"])


@pytest.mark.compiler
@requires_cc
@pytest.mark.parametrize("model,dist", [("pinhole", ()), ("radial", (-0.2, 0.05)),
                                        ("opencv", (-0.1, 0.02, 1e-3, -2e-3)),
                                        ("opencv_fisheye", (0.05, -0.01, 2e-3, -1e-4))])
def test_pointwise_kernels_equal_casadi(model, dist):
    """Projection (pixels, depth, Jacobian) and view information of every camera model,
    compiled over points, against CasADi's Functions (points in front, behind, off-axis)."""
    from nlpplan.codegen.kernels.pointwise import information_kernel, projection_kernel

    intr = Intrinsics.of(model, 520.0, 500.0, 320.0, 240.0, 640.0, 480.0, dist)
    rng = np.random.default_rng(7)
    X = rng.normal(size=(203, 3)) * [3.0, 3.0, 4.0] + [0.0, 0.0, 3.0]
    R = rotation_numeric(np.array([0.2, -0.1, 0.0]), np.array([0.0, 0.0, 5.0]),
                         np.array([0.0, -1.0, 0.0]))
    p = np.array([0.2, -0.1, 0.0])
    got = projection_kernel(intr, COMPILER)(X, R, p)
    want = projection_function(intr)(X.T, R, p)
    for a, b in zip(got, want, strict=True):
        b = np.asarray(b).T
        assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b))
    L = information_kernel(intr, COMPILER)(X, R, p, 0.7, 0.0)[0]
    ref = np.asarray(view_information_function(intr, "all")(X.T, R, p, 0.7, 0.0)).T
    assert np.max(np.abs(L - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_full_every_is_checked():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(SessionError, match="full_every must be an integer >= 1"):
            MapOptions(full_every=bad)


def test_candidates_and_dense_tracks_equal_a_per_track_reference(lund):
    """The map's vectorized track arrays and parallax test against a loop over the tracks:
    the observations of each track, and the candidates (enough views, not in the map, the
    largest angle between two rays at least ``min_parallax_deg``) in the tracks' order."""
    cfg, rec = lund
    (m,) = _maps(cfg, full=dict(min_views=4)).values()  # tracks, no point enters
    for k in range(3):
        m.add(rec.image_names[k], rec.rotations[k], rec.centres[k], image_keypoints(rec, k))
    assert not m.n_points
    ids = list(m.tracks)[::7]
    obs, masks = m._dense(ids)
    for i, pid in enumerate(ids):
        seen = {j: (u, v) for j, u, v in m.tracks[pid]}
        assert [j for j in range(len(m.centres)) if masks[j][i]] == sorted(seen)
        for j, uv in seen.items():
            np.testing.assert_array_equal(obs[j][i], uv)
    angles = {}
    for pid, track in m.tracks.items():
        if len(track) < 2 or pid in m.dropped:
            continue
        rays = []
        for j, u, v in track:
            c, R = m.cameras[j], np.asarray(m.rotations[j])
            d = R.T @ np.array([(u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0])
            rays.append(d / np.linalg.norm(d))
        rays = np.array(rays)
        angles[pid] = np.degrees(np.arccos(np.clip(np.min(rays @ rays.T), -1, 1)))
    # a threshold between two tracks' parallaxes near the median: about half pass
    a = np.sort(list(angles.values()))
    threshold = 0.5 * (a[a.size // 2] + a[a.size // 2 + 1])
    assert a[a.size // 2 + 1] - a[a.size // 2] > 1e-9
    m.options = dataclasses.replace(m.options, min_views=2, min_parallax_deg=threshold)
    want = [pid for pid, angle in angles.items() if angle >= threshold]
    assert 0 < len(want) < len(angles)
    assert m._candidates() == want
    fresh = {pid: None for pid in reversed(list(m.tracks)[::3])}
    assert m._candidates(fresh) == [p for p in want if p in fresh]
