"""A session on the point kernels: ``warm_up`` compiles every K of the horizon, a growing map
then compiles (and loads) nothing, plans on exactly its points (no padding), and its plans
equal a session's on CasADi's generated code (capacity buckets, masked padding)."""

from __future__ import annotations

import numpy as np
import pytest

from nlpplan.codegen import build
from nlpplan.loop.session import Session, SessionOptions
from nlpplan.model.camera import Intrinsics, look_at_rotations, project_points
from nlpplan.planner import PlannerOptions
from nlpplan.solvers import SolverOptions

COMPILER = build.find_compiler()
requires_cc = pytest.mark.skipif(COMPILER is None,
                                 reason="no C compiler (cc, gcc, clang or $CC) on PATH")
INTR = Intrinsics(fx=200, fy=200, cx=320, cy=240, width=640, height=480)


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nlpplan-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("NLPPLAN_CACHE", str(folder))
        yield folder


def _images(n_images=7):
    """Images along y = 0 looking at a 40 x 20 wall at y = 20 whose visible part grows:
    ``(R, centre, observations)`` each."""
    rng = np.random.default_rng(0)
    truth = np.column_stack([rng.uniform(-20, 20, 1500), rng.uniform(19, 21, 1500),
                             rng.uniform(-10, 10, 1500)])
    counts = np.round(np.geomspace(200, 1500, n_images)).astype(int)
    out = []
    for k, n in enumerate(counts):
        c = np.array([20.0 - k, 0.0, 0.0])
        R = look_at_rotations(c[None], np.array([c[0], 20.0, 0.0]), (0, 0, 1))[0]
        uv, depth = project_points(INTR, R, c, truth[:n])
        uv = uv + rng.normal(0, 0.5, uv.shape)
        seen = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= 640) & (uv[:, 1] >= 0) & (
            uv[:, 1] <= 480)
        out.append((R, c, {int(i): uv[i] for i in np.flatnonzero(seen)}))
    return out


def _session(kernels: bool) -> Session:
    po = PlannerOptions(intrinsics=INTR, alpha=1e-6, waypoints=2,
                        solver=SolverOptions(name="lm", hessian="exact", max_iter=30,
                                             kernels=kernels))
    return Session(po, SessionOptions(goal=(-30.0, 0.0, 0.0), horizon="fixed", spacing=1.5))


def _fly(session: Session, images, after_warm_up=None):
    plans = []
    for k, (R, c, obs) in enumerate(images):
        session.add_image(k, R, c, obs)
        if session.n_points:
            plans.append(session.plan())
            if after_warm_up is not None:
                after_warm_up(plans[-1])
    return plans


@pytest.mark.compiler
@pytest.mark.slow
@requires_cc
def test_a_growing_map_compiles_nothing_after_warm_up_and_plans_as_casadis_code():
    images = _images()
    s = _session(True)
    assert not s.builds
    s.warm_up()
    warm = list(s.builds)
    # every K of the horizon (1 and 2), each once, for any point count (bucket 0)
    assert sorted(k for _, k, _ in warm) == [1, 2] and {b for b, _, _ in warm} == {0}
    requests = len(build.BUILD_LOG)

    def nothing_built(plan):
        assert len(build.BUILD_LOG) == requests  # no library compiled or even loaded
        assert not plan.compiled and plan.compile_s == 0.0
        assert plan.bucket == plan.n_points  # planned on exactly the map: no padding

    plans = _fly(s, images, nothing_built)
    sizes = [p.n_points for p in plans]
    assert len(set(sizes)) >= 5 and sizes == sorted(sizes) and sizes[-1] > 512
    assert s.builds == warm
    reference = _fly(_session(False), images)  # CasADi's code on capacity buckets
    assert [p.bucket for p in reference] != sizes  # (padded there)
    assert len(reference) == len(plans)
    for a, b in zip(reference, plans, strict=True):
        assert a.n_free == b.n_free and a.status == b.status
        scale = float(np.max(np.abs(a.path)))
        assert np.max(np.abs(a.path - b.path)) <= 1e-8 * scale
        assert abs(a.cost - b.cost) <= 1e-9 * abs(a.cost)
