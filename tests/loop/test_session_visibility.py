"""The Session's learned visibility: its map's evidence against a brute-force numpy count,
its fit against ``fit_visibility`` from scratch, the mean directions between refits against
numpy, a plan's U against the numpy expected information, the field-of-view fallback, the
``fov`` plan against a direct ``Planner.plan``, and a real sequence (slow)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from nlpplan.loop.buckets import bucket_size, pad_data
from nlpplan.loop.session import Session, SessionOptions
from nlpplan.loop.session_map import MapOptions
from nlpplan.loop.session_visibility import plan_model
from nlpplan.model.camera import Intrinsics, look_at_rotations
from nlpplan.model.information import matrix_from_sym3
from nlpplan.model.visibility_model import expected_information
from nlpplan.planner import Planner, PlannerOptions, VisibilityOptions
from nlpplan.scenes.visibility_evidence import fit_visibility
from nlpplan.solvers import SolverOptions

ROOT = Path(__file__).resolve().parents[2]
INTR = Intrinsics(fx=300.0, fy=300.0, cx=320.0, cy=240.0, width=640, height=480)
N_TRUTH, N_IMAGES = 400, 9


def _scene(seed=0):
    """Points in a slab in front of a row of cameras looking along +y; each in-view point is
    detected with a probability that falls with the camera's offset along x (so the fit has
    something to learn), drawn once per (image, point)."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-8, 8, N_TRUTH), rng.uniform(8, 14, N_TRUTH),
                         rng.uniform(-3, 3, N_TRUTH)])
    poses = []
    for k in range(N_IMAGES):
        c = np.array([-4.0 + k, 0.0, 0.2 * np.sin(k)])
        R = look_at_rotations(c[None], c + [0.3 * np.cos(k), 10.0, 0.0], (0, 0, 1))[0]
        poses.append((R, c))
    draws = rng.uniform(size=(N_IMAGES, N_TRUTH))
    return X, poses, draws


def _in_view(X, R, c):
    """Brute-force pinhole field-of-view test (numpy, independent of the package)."""
    Y = (X - c) @ np.asarray(R).T
    with np.errstate(divide="ignore", invalid="ignore"):
        u = INTR.fx * Y[:, 0] / Y[:, 2] + INTR.cx
        v = INTR.fy * Y[:, 1] / Y[:, 2] + INTR.cy
    return (Y[:, 2] > 0) & (u >= 0) & (u <= INTR.width) & (v >= 0) & (v <= INTR.height)


def _feed(session, X, poses, draws, images, detect=None):
    """Add the images ``images``: keypoints (exact pixels) of the in-view points detected
    (``detect`` (N,) probabilities per image, default ``0.9 - 0.08 |x - c_x|`` clipped);
    returns the (I, N) in-view and observed masks fed."""
    views, observed = [], []
    for k in images:
        R, c = poses[k]
        inside = _in_view(X, R, c)
        p = np.clip(0.9 - 0.08 * np.abs(X[:, 0] - c[0]), 0.05, 1) if detect is None else detect
        seen = inside & (draws[k] < p)
        Y = (X - c) @ R.T
        uv = np.column_stack([INTR.fx * Y[:, 0] / Y[:, 2] + INTR.cx,
                              INTR.fy * Y[:, 1] / Y[:, 2] + INTR.cy])
        session.add_image(k, R, c, {int(i): uv[i] for i in np.flatnonzero(seen)})
        views.append(inside)
        observed.append(seen)
    return np.array(views), np.array(observed)


def _options(model="learned", **kw):
    return PlannerOptions(intrinsics=INTR, alpha=1e-5, waypoints=1,
                          visibility=VisibilityOptions(model=model),
                          solver=SolverOptions(name="lm", max_iter=15, compiled=False), **kw)


def _session(model="learned", every=1, min_pairs=100, **kw):
    return Session(_options(model), SessionOptions(
        goal=(6.0, 0.0, 0.0), map=MapOptions(visibility_every=every,
                                             visibility_min_pairs=min_pairs), **kw))


def _u_reference(prior6, X, path, rotations, state):
    """U of the plan's future cameras by the numpy expected information."""
    L = prior6 + expected_information(INTR, X, rotations[1:], path[1:], 1.0, state.params,
                                      *state.globals)
    return float(np.mean([np.trace(np.linalg.inv(matrix_from_sym3(a))) for a in L]))


def test_evidence_counts_and_the_fit_equal_numpy_and_a_fit_from_scratch():
    X, poses, draws = _scene()
    s = _session()
    views, observed = _feed(s, X, poses, draws, range(N_IMAGES))
    state = s.map.visibility()
    ids = s.map.ids  # point ids are the truth's indices
    assert state.model == "learned" and state.refit and s.n_points > 200
    np.testing.assert_array_equal(state.n_observed, observed[:, ids].sum(0))
    np.testing.assert_array_equal(state.n_missed, (views & ~observed)[:, ids].sum(0))
    assert state.n_missed.sum() > 0.1 * state.n_observed.sum()  # there is negative evidence
    # the fit from scratch: the map's arrays, the pairs fed, its own field-of-view test
    img, pt = np.nonzero(observed[:, ids])
    ref = fit_visibility(s.map.points, np.array(s.map.centres), np.array(s.map.rotations),
                         [INTR] * N_IMAGES, img, pt)
    np.testing.assert_allclose(state.params, ref.params, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(state.globals, (ref.far_coef, ref.axis_coef), rtol=1e-9)
    assert (state.n_pairs, state.n_positive) == (ref.n_pairs, ref.n_positive)


def test_points_follow_every_image_and_the_weights_every_k():
    X, poses, draws = _scene(1)
    s = _session(every=3)
    refits, states, observed = [], [], []
    for k in range(N_IMAGES):
        observed.append(_feed(s, X, poses, draws, [k])[1][0])
        state = s.map.visibility()
        refits.append(state.refit)
        states.append((state, s.map.ids.copy(), s.map.points.copy()))
    first = refits.index(True)
    expected = [False] * first + [(k - first) % 3 == 0 for k in range(first, N_IMAGES)]
    assert refits == expected and first < N_IMAGES - 3
    # an image between two refits: older weights, but each point's own parameters of now,
    # the mean observing direction and log distance of the images that observed it (numpy)
    j = max(k for k in range(first, N_IMAGES) if not refits[k])
    state, ids, P = states[j]
    assert state.fitted_at < j + 1
    C = np.array([c for _, c in poses[: j + 1]])
    ray = C[:, None, :] - P[None, :, :]  # (I, N, 3) point -> camera
    dist = np.linalg.norm(ray, axis=2)
    m = np.array(observed[: j + 1])[:, ids]
    n_dir = np.einsum("in,inj->nj", m, ray / dist[..., None])
    n_dir /= np.linalg.norm(n_dir, axis=1, keepdims=True)
    np.testing.assert_allclose(state.params[:, :3], n_dir, atol=1e-12)
    np.testing.assert_allclose(state.params[:, 5], (m * np.log(dist)).sum(0) / m.sum(0),
                               rtol=1e-12)
    assert np.any(m[-1]) and np.any(m[-1] != m[:-1].any(0))  # the last image changed some


def test_learned_plan_is_the_expected_information_and_never_worse():
    X, poses, draws = _scene(2)
    s = _session()
    _feed(s, X, poses, draws, range(6))
    plan = s.plan()
    state = s.visibility
    assert plan.visibility == "learned" and "fitted at image 6" in plan.visibility_note
    assert plan.n_free == 1 and plan.cost <= plan.start_cost
    U = _u_reference(s.map.prior, s.map.points, plan.path, plan.rotations, state)
    assert plan.uncertainty == pytest.approx(U, rel=1e-9)
    # under the field-of-view test the same path sees more: a smaller U
    fov = s.planner(plan.bucket, "fov").report(plan.path[1:-1].ravel(),
                                               s.planner(plan.bucket, "fov").data(
                                                   s.map.points, s.map.prior, plan.path[0],
                                                   plan.target, plan.interest,
                                                   start_rotation=plan.rotations[0]), 1)
    assert fov.uncertainty < plan.uncertainty
    # one more image: no free waypoint left, the segment to the goal, reported learned
    _feed(s, X, poses, draws, [6])
    seg = s.plan()
    assert seg.status == "goal" and seg.visibility == "learned"
    U = _u_reference(s.map.prior, s.map.points, seg.path, seg.rotations, s.visibility)
    assert seg.uncertainty == pytest.approx(U, rel=1e-12)


def test_too_little_evidence_plans_with_the_field_of_view_test():
    X, poses, draws = _scene(3)
    s = _session()
    _feed(s, X, poses, draws, range(2))  # map points seen twice: no pair with 2 others
    plan = s.plan()
    assert plan.visibility == "fov" and "0 usable" in plan.visibility_note
    assert "field-of-view" in plan.visibility_note
    # every in-view point observed: only positive pairs, the fit cannot run
    o = _options()
    s = _session()
    _feed(s, X, poses, draws, range(5), detect=np.ones(N_TRUTH))
    model, note, state = plan_model(o, s.map)
    assert (model, state.params) == ("fov", None) and "both observed and missed" in note
    # enough pairs asked for: fov until the map has them
    s = _session(min_pairs=10**6)
    _feed(s, X, poses, draws, range(5))
    model, note, _ = plan_model(o, s.map)
    assert model == "fov" and "fewer than the 1000000" in note
    # estimated poses and subsets take the learned model as known poses do
    est = dataclasses.replace(o, poses=dataclasses.replace(o.poses, mode="estimated"))
    sub = dataclasses.replace(o, cost=dataclasses.replace(o.cost, subset=50))
    for other in (est, sub):
        assert plan_model(other, s.map)[:2] == plan_model(o, s.map)[:2]


def test_fov_plan_equals_a_direct_planner_plan():
    X, poses, draws = _scene(4)
    s = _session("fov")
    _feed(s, X, poses, draws, range(6))
    R, c = poses[5]
    goal = np.array([6.0, 0.0, 0.0])
    w0 = s.warm_start(c, goal, 1)  # the straight path's waypoint (no plan before)
    plan = s.plan()
    assert plan.visibility == "fov" and plan.visibility_note == "" and s.visibility is None
    po = _options("fov")
    B = bucket_size(s.n_points)
    planner = Planner(po, B)
    data = planner.data(s.map.points, s.map.prior, c, goal, plan.interest, start_rotation=R)
    sol = planner.plan(pad_data(data, B), w0.copy(), n_free=1)
    report = planner.report(sol.w, data, 1)
    np.testing.assert_array_equal(plan.path, report.path)
    assert (plan.uncertainty, plan.cost, plan.path_cost) == (
        report.uncertainty, report.cost, report.path_cost)


@pytest.mark.slow
def test_real_sequence_learned_plans_never_worse_than_the_straight_path():
    """The crane mast's 8 images fed to a Session (as ``nlpplan replay`` does); after each
    image from the 4th on a plan with the learned model; its hard C (U by the numpy
    expected information, D by the path formula) is never above the straight path's."""
    from nlpplan.loop.sessions import model_frames
    from nlpplan.scenes.colmap_pycolmap import planning_camera_any, read_any_model
    from nlpplan.scenes.colmap_reader import estimate_up

    path = ROOT / "data/crane_mast"
    rec = read_any_model(path)
    intr = planning_camera_any(path).intrinsics()
    po = PlannerOptions(intrinsics=intr, up=tuple(estimate_up(rec)), alpha=2.5e-7,
                        waypoints=2, visibility=VisibilityOptions(model="learned"),
                        solver=SolverOptions(name="lm", max_iter=30))
    s = Session(po, SessionOptions(goal=(-10.0, 0.0, 1.1), horizon="fixed", spacing=1.0))
    checked = 0
    for k, (name, R, c, kps, cam) in enumerate(model_frames(rec)):
        s.add_image(name, R, c, kps, camera=cam)
        if k < 3:
            continue
        plan = s.plan()
        assert plan.visibility == "learned"
        state, X, L0 = s.visibility, s.map.points, s.map.prior

        def hard_cost(path, rotations, state=state, X=X, L0=L0):
            L = L0 + expected_information(intr, X, rotations[1:], path[1:], 1.0,
                                          state.params, *state.globals)
            U = np.mean([np.trace(np.linalg.inv(matrix_from_sym3(a))) for a in L])
            seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
            return U + po.cost.alpha * len(seg) * np.sum(seg**2)

        straight = np.linspace(plan.path[0], plan.target, plan.n_free + 2)
        Rs = np.concatenate([[plan.rotations[0]], look_at_rotations(
            straight[1:], plan.interest, po.up)])
        C = hard_cost(plan.path, plan.rotations)
        assert plan.cost == pytest.approx(C, rel=1e-8)
        assert C <= hard_cost(straight, Rs) * (1 + 1e-9), (name, plan.status)
        checked += 1
    assert checked == len(rec.image_names) - 3


@pytest.mark.slow
def test_rig_session_plans_with_every_cameras_expected_information():
    """A two-camera rig (the second 0.5 to the right, noise 2 px): each body pose's two
    images added with ``camera=k``; the plan's U is the sum over both cameras of the numpy
    expected information at the composed camera poses."""
    from nlpplan.model.rig import RigCamera

    rig = (RigCamera(INTR), RigCamera(INTR, sigma=2.0, position=(0.5, 0.0, 0.0)))
    X, poses, draws = _scene(5)
    o = dataclasses.replace(_options(), rig=rig)
    s = Session(o, SessionOptions(goal=(6.0, 0.0, 0.0)))
    for k in range(6):
        R, c = poses[k]
        for i, offset in enumerate((0.0, 0.5)):
            ci = c + R.T @ np.array([offset, 0.0, 0.0])
            inside = _in_view(X, R, ci)
            seen = inside & (draws[(k + 3 * i) % N_IMAGES] < 0.7)
            Y = (X - ci) @ R.T
            uv = np.column_stack([INTR.fx * Y[:, 0] / Y[:, 2] + INTR.cx,
                                  INTR.fy * Y[:, 1] / Y[:, 2] + INTR.cy])
            s.add_image((k, i), R, ci, {int(j): uv[j] for j in np.flatnonzero(seen)},
                        camera=i)
    plan = s.plan()
    st = s.visibility
    assert plan.visibility == "learned" and len(plan.rig_views) == len(plan.path)
    L = s.map.prior.copy()
    for views in plan.rig_views[1:]:
        for (Rc, cc), sigma in zip(views, (1.0, 2.0), strict=True):
            L += expected_information(INTR, s.map.points, [Rc], [cc], sigma, st.params,
                                      *st.globals)
    U = np.mean([np.trace(np.linalg.inv(matrix_from_sym3(a))) for a in L])
    assert plan.uncertainty == pytest.approx(U, rel=1e-9)


def test_config_keys_of_the_sessions_visibility():
    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options, session_from_config
    from nlpplan.errors import ConfigError

    cfg = load_config(ROOT / "configs/lund_door.yaml")
    assert cfg.visibility.model is None
    assert planner_options(cfg).visibility.model == "learned"  # a COLMAP scene's default
    s = session_from_config(cfg)
    assert s.planner_options.visibility.model == "learned"
    assert (s.options.map.visibility_every, s.options.map.visibility_min_pairs) == (1, 100)
    cfg = load_config(ROOT / "configs/lund_door.yaml",
                      ["visibility.model=fov", "session.visibility_every=4",
                       "session.visibility_min_pairs=7"])
    s = session_from_config(cfg)
    assert s.planner_options.visibility.model == "fov"
    assert (s.map.evidence.refit_every, s.map.evidence.min_pairs) == (4, 7)
    with pytest.raises(ConfigError, match="visibility.model"):
        load_config(ROOT / "configs/lund_door.yaml", ["visibility.model=seen"])
    with pytest.raises(ConfigError, match="visibility_every"):
        load_config(ROOT / "configs/lund_door.yaml", ["session.visibility_every=0"])
    with pytest.raises(Exception, match="visibility_every must be an integer >= 1"):
        MapOptions(visibility_every=0)
