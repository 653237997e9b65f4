"""Camera models of the one projection (pinhole, radial, OpenCV, OpenCV fisheye) against
pycolmap's own implementation, their derivatives against central differences, and the
fold-radius guard."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from nlpplan.model import camera
from nlpplan.model.camera import Intrinsics, project_points, projection_jacobians

pycolmap = pytest.importorskip("pycolmap")

W, H = 640.0, 480.0
# (nlpplan model, distortion, COLMAP model, COLMAP params from fx, fy, cx, cy)
CASES = {
    "pinhole": ("pinhole", (), "PINHOLE", lambda f: f),
    "radial": ("radial", (-0.08, 0.012), "RADIAL", lambda f: (f[0], *f[2:], -0.08, 0.012)),
    "radial-as-opencv": ("radial", (-0.08, 0.012), "OPENCV",
                         lambda f: (*f, -0.08, 0.012, 0.0, 0.0)),
    "opencv": ("opencv", (-0.21, 0.05, 1.2e-3, -8e-4), "OPENCV",
               lambda f: (*f, -0.21, 0.05, 1.2e-3, -8e-4)),
    "opencv_fisheye": ("opencv_fisheye", (0.05, -0.012, 3e-3, -4e-4), "OPENCV_FISHEYE",
                       lambda f: (*f, 0.05, -0.012, 3e-3, -4e-4)),
}


def intrinsics(case):
    model, dist, _, _ = CASES[case]
    fy = 500.0 if case == "radial" else 520.0  # COLMAP's RADIAL has one focal length
    return Intrinsics.of(model, 500.0, fy, 318.0, 243.0, W, H, dist)


def points_in_view(rng, n=200, spread=0.6):
    """Camera-frame points within ``spread`` of the axis (normalized), depths 1 to 6."""
    z = rng.uniform(1.0, 6.0, n)
    m = rng.uniform(-spread, spread, (n, 2))
    return np.column_stack([m * z[:, None], z])


@pytest.mark.parametrize("case", list(CASES))
def test_pixels_match_pycolmap(case):
    intr = intrinsics(case)
    _, _, colmap_model, params = CASES[case]
    cam = pycolmap.Camera(model=colmap_model, width=int(W), height=int(H),
                          params=list(params((intr.fx, intr.fy, intr.cx, intr.cy))))
    rng = np.random.default_rng(3)
    Y = points_in_view(rng)
    # a random pose: world points X with Y = R (X - p)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    p = rng.normal(size=3)
    X = Y @ R + p
    uv, depth = project_points(intr, R, p, X)
    np.testing.assert_allclose(uv, cam.img_from_cam(Y), rtol=0, atol=1e-8)
    np.testing.assert_allclose(depth, Y[:, 2], rtol=1e-12)


@pytest.mark.parametrize("case", list(CASES))
def test_jacobians_match_central_differences(case):
    intr = intrinsics(case)
    rng = np.random.default_rng(4)
    Y = points_in_view(rng, n=30)
    Y[0] = [0.0, 0.0, 2.0]  # on the axis: the fisheye's atan(r)/r at r = 0
    R, p = np.eye(3), np.zeros(3)
    J = projection_jacobians(intr, R, p, Y)
    h = 1e-6
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        fd = (project_points(intr, R, p, Y + e)[0] - project_points(intr, R, p, Y - e)[0]) / (
            2 * h)
        np.testing.assert_allclose(J[:, :, a], fd, rtol=1e-6, atol=1e-5)


def radius_along_ray(intr, direction, radii):
    """Pixel distance from the principal point of points at normalized radii on a ray."""
    Y = np.column_stack([np.outer(radii, direction), np.ones(len(radii))])
    uv, _ = project_points(intr, np.eye(3), np.zeros(3), Y)
    return np.hypot((uv[:, 0] - intr.cx) / intr.fx, (uv[:, 1] - intr.cy) / intr.fy)


@pytest.mark.parametrize("model, dist", [
    ("radial", (-0.3, 0.0)),  # fold at r^2 = 1 / (3 * 0.3) (closed form of 1 + 3 k1 r^2)
    ("opencv", (-0.3, 0.0, 0.0, 0.0)),
    ("opencv_fisheye", (-0.2, 0.0, 0.0, 0.0)),  # fold at theta^2 = 1 / 0.6
])
def test_beyond_the_fold_points_are_outside_the_image(model, dist):
    # a long focal length puts the fold circle inside the image: without the guard the
    # model would fold far-off-axis points back into the image
    intr = Intrinsics.of(model, 150.0, 150.0, 320.0, 240.0, W, H, dist)
    fold = (1 / 0.9 if model != "opencv_fisheye" else math.tan(math.sqrt(1 / 0.6)) ** 2)
    assert camera.model_fold_radius2(intr) == pytest.approx(fold, rel=1e-12)
    r_fold = math.sqrt(fold)
    direction = np.array([0.6, 0.8])
    inside = np.linspace(0.0, r_fold * 0.999, 50)
    rho = radius_along_ray(intr, direction, inside)
    assert np.all(np.diff(rho) > 0)  # monotone up to the fold
    beyond = np.linspace(r_fold * 1.001, 3 * r_fold, 50)
    rho_b = radius_along_ray(intr, direction, beyond)
    assert np.all(np.diff(rho_b) > 0) and np.all(rho_b >= camera.image_radius(intr))
    Y = np.column_stack([np.outer(beyond, direction), np.ones(50)])
    uv, _ = project_points(intr, np.eye(3), np.zeros(3), Y)
    outside = (uv[:, 0] < 0) | (uv[:, 0] > W) | (uv[:, 1] < 0) | (uv[:, 1] > H)
    assert np.all(outside)


def test_models_are_validated():
    with pytest.raises(ValueError, match=r"one of \('pinhole', 'radial', 'opencv'"):
        Intrinsics.of("fisheye", 1, 1, 0, 0, 2, 2)
    with pytest.raises(ValueError, match=r"takes 4 distortion coefficients \(k1, k2, p1, p2\)"):
        Intrinsics.of("opencv", 1, 1, 0, 0, 2, 2, (0.1, 0.2))
    with pytest.raises(ValueError, match="got nonzero p1"):
        Intrinsics(1, 1, 0, 0, 2, 2, p1=0.1)
    assert Intrinsics.of("pinhole", 1, 1, 0, 0, 2, 2).distortion == ()


OPENCV_SETS = ["scene.n_points=40", "path.waypoints=3", "solver.name=sqp",
               "solver.hessian=gauss-newton", "camera.model=opencv",
               "camera.distortion=[-0.12, 0.03, 0.0015, -0.001]"]
CONFIG = Path(__file__).resolve().parents[2] / "configs/pointcloud.yaml"


@pytest.fixture(scope="module")
def opencv_export(tmp_path_factory):
    """``nlpplan codegen`` of the point cloud with an OPENCV camera, built."""
    from nlpplan.app.cli import main
    from nlpplan.codegen import build

    compiler = build.find_compiler()
    if compiler is None or shutil.which("make") is None:
        pytest.skip("needs a C compiler and make")
    out = tmp_path_factory.mktemp("export") / "planner"
    assert main(["codegen", str(CONFIG), "--out", str(out),
                 *[a for s in OPENCV_SETS for a in ("--set", s)]]) == 0
    make = subprocess.run(["make", f"CC={compiler}", "PROGRAM=plan_demo"], cwd=out,
                          capture_output=True, text=True)
    assert make.returncode == 0, make.stderr
    return out


def python_plan(*sets):
    from nlpplan.app.config import load_config
    from nlpplan.app.options import planner_options
    from nlpplan.app.scene import build_scene
    from nlpplan.planner import Planner
    from nlpplan.scenes.scene import interest_point

    cfg = load_config(CONFIG, [*OPENCV_SETS, "solver.compiled=false", *sets])
    assert cfg.camera.intrinsics().model == "opencv" and cfg.camera.intrinsics().p1 == 0.0015
    scene = build_scene(cfg)
    planner = Planner(planner_options(cfg), scene.n_points)
    data = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    return planner.plan(data)


def run_export(folder, sharpness=None):
    """The exported program's path, on its scene file (with another sharpness if given:
    the scalars line is ``alpha beta q offset sharpness sigma``)."""
    scene = folder / "nlpplan_scene.txt"
    if sharpness is not None:
        lines = scene.read_text().splitlines()
        data = [k for k, line in enumerate(lines) if line and not line.startswith("#")]
        n = int(lines[data[1]].split()[0])
        # tag, sizes, points, priors, point weights, start, goal, interest
        k = data[2 + 3 * n + 3]
        vals = lines[k].split()
        assert len(vals) == 6
        vals[4] = repr(float(sharpness))
        lines[k] = " ".join(vals)
        scene = folder / "scene_sharpness.txt"
        scene.write_text("\n".join(lines) + "\n")
    run = subprocess.run(["./plan_demo", scene.name], cwd=folder, capture_output=True,
                         text=True)
    assert run.returncode in (0, 2), run.stderr
    P = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    return P, run.stderr


@pytest.mark.compiler
@pytest.mark.slow
def test_export_with_an_opencv_camera_builds_and_matches_the_python_plan(opencv_export):
    P, err = run_export(opencv_export)
    assert err.startswith("converged") and "did not improve" not in err
    sol = python_plan()
    assert sol.improved
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)


@pytest.mark.compiler
@pytest.mark.slow
def test_export_never_returns_a_plan_worse_than_its_start(opencv_export):
    # at sharpness 0.003/px one solve's smooth optimum is worse under the hard test (as in
    # test_never_worse.py): the guard returns the start; the export runs the sharpness
    # continuation as the Python planner does, and both end at the same plan
    assert not python_plan("visibility.sharpness=0.003",
                           "visibility.continuation=false").improved
    P, err = run_export(opencv_export, sharpness=0.003)
    sol = python_plan("visibility.sharpness=0.003")
    assert sol.improved or "did not improve" in err
    np.testing.assert_allclose(P, sol.path, rtol=0, atol=1e-8)


def test_scene_npz_recomputes_u_for_an_opencv_camera(tmp_path):
    """U of the plan from scene.npz alone: pycolmap's projection of the stored camera model
    and coefficients, its Jacobian by central differences, the hard visibility test."""
    import json

    import nlpplan

    cfg = nlpplan.load_config(CONFIG, [*OPENCV_SETS, "solver.compiled=false",
                                       "receding.enabled=false", "output.figures=false",
                                       "camera.orientation=yaw"])
    nlpplan.run(cfg, tmp_path / "run")
    result = json.loads((tmp_path / "run" / "result.json").read_text())
    z = np.load(tmp_path / "run" / "scene.npz")
    assert str(z["camera_model"]) == "opencv"
    np.testing.assert_array_equal(z["distortion"], [-0.12, 0.03, 0.0015, -0.001])
    fx, fy, cx, cy, width, height = z["intrinsics"][:6]
    cam = pycolmap.Camera(model=str(z["camera_model"]).upper(), width=int(width),
                          height=int(height), params=[fx, fy, cx, cy, *z["distortion"]])
    X, sigma = z["points"], float(z["sigma"])
    for plan in ("optimized", "straight"):
        R, P = z[f"rotations_{plan}"], z[f"path_{plan}"]
        L = z["prior"].copy()
        for j in range(1, len(P)):
            Y = (X - P[j]) @ R[j].T
            uv = cam.img_from_cam(Y)
            seen = ((Y[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= width) & (uv[:, 1] >= 0)
                    & (uv[:, 1] <= height))
            J = np.empty((len(X), 2, 3))
            for a in range(3):
                e = np.zeros(3)
                e[a] = 1e-6
                J[:, :, a] = (cam.img_from_cam((X + e - P[j]) @ R[j].T)
                              - cam.img_from_cam((X - e - P[j]) @ R[j].T)) / 2e-6
            L += seen[:, None, None] * np.einsum("nai,naj->nij", J, J) / sigma ** 2
        U = float(np.mean(np.trace(np.linalg.inv(L), axis1=1, axis2=2)))
        np.testing.assert_allclose(result[plan]["uncertainty"], U, rtol=1e-6)
