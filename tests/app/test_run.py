"""`nlpplan run` end to end: outputs recomputed independently, and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from nlpplan.app.cli import main

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["scene.n_points=60", "path.waypoints=3"]


def run_cli(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def pointcloud_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "pc"
    args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out)]
    for s in SMALL:
        args += ["--set", s]
    assert main(args) == 0
    return out


def recompute(result, scene):
    """U (hard visibility), D and C of a reported path, from scene.npz with numpy only."""
    cfg = result["config"]
    cam = cfg["camera"]
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    k1, k2 = cam["distortion"]
    up = np.array(cam["up"], float)
    c = scene["interest"]
    out = {}
    for which in ("optimized", "straight"):
        P = np.array(result[which]["path"])
        Ls = [ref.information(K, k1, k2, cam["width"], cam["height"], ref.look_at(p, c, up), p,
                              scene["points"], cam["sigma"], None) for p in P[1:]]
        U = ref.uncertainty(scene["prior"], Ls)
        D = ref.path_cost(P, cfg["cost"]["q"], cfg["cost"]["offset"])
        out[which] = (U, D, U + cfg["cost"]["alpha"] * D)
    return out


def test_run_writes_outputs_that_recompute(pointcloud_run):
    result = json.loads((pointcloud_run / "result.json").read_text())
    scene = dict(np.load(pointcloud_run / "scene.npz"))
    assert {"points", "prior", "history", "interest", "points_true"} <= set(scene)
    assert scene["prior"].shape == (scene["points"].shape[0], 3, 3)
    assert (pointcloud_run / "plan.png").stat().st_size > 1000
    u0 = np.mean(np.trace(np.linalg.inv(scene["prior"]), axis1=1, axis2=2))
    assert result["u_prior"] == pytest.approx(u0, rel=1e-9)
    for which, (U, D, C) in recompute(result, scene).items():
        r = result[which]
        assert r["uncertainty"] == pytest.approx(U, rel=1e-6)
        assert r["relative_uncertainty"] == pytest.approx(U / u0, rel=1e-6)
        assert r["path_cost"] == pytest.approx(D, rel=1e-9)
        assert r["cost"] == pytest.approx(C, rel=1e-6)
        for key in ("path", "obstacle_cost", "status", "iterations", "solve_time_s"):
            assert key in r
    opt, straight = result["optimized"], result["straight"]
    assert opt["status"] in ("success", "acceptable")
    assert opt["cost"] < straight["cost"]
    P = np.array(opt["path"])
    L = result["bound"]["tight"]
    assert np.all(np.linalg.norm(P - P[0], axis=1) + np.linalg.norm(P - P[-1], axis=1) <= L)
    assert result["bound"]["tight"] <= result["bound"]["paper"]
    np.testing.assert_allclose(P[0], scene["history"][-1])
    assert result["config"]["scene"]["n_points"] == 60


def test_same_config_and_seed_give_same_numbers(pointcloud_run, tmp_path):
    args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(tmp_path / "again"),
            "--set", "output.figures=false"]
    for s in SMALL:
        args += ["--set", s]
    assert main(args) == 0
    a = json.loads((pointcloud_run / "result.json").read_text())
    b = json.loads((tmp_path / "again" / "result.json").read_text())
    assert a["optimized"]["path"] == b["optimized"]["path"]
    assert a["optimized"]["cost"] == b["optimized"]["cost"]


def _write_config(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


BAD = [
    (["path.goal=[nan, 0, 0]"], "path.goal"),
    (["path.goal=[1, 2]"], "path.goal"),
    (["cost.alpha=0"], "cost.alpha"),
    (["cost.alpha=-1e-7"], "cost.alpha"),
    (["cost.q=0.5"], "cost.q"),
    (["camera.sigma=0"], "camera.sigma"),
    (["cost.alpa=1e-7"], "alpa"),
    (["path.goal=[5, 0, 0]"], "path.goal"),  # equal to the start
    (["scene.kind=file", "scene.points=missing.npz"], "missing.npz"),
    (["solver.name=newton"], "solver.name"),
]


@pytest.mark.parametrize("overrides,needle", BAD)
def test_bad_input_is_one_clean_line_and_writes_nothing(overrides, needle, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(out)]
    for s in overrides:
        args += ["--set", s]
    code, stdout, err = run_cli(args, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("nlpplan: error:")
    assert not out.exists()
    assert not any(p.name.startswith(".out") for p in tmp_path.iterdir())


def _file_scene(tmp_path, **arrays):
    np.savez(tmp_path / "s.npz", **arrays)
    return _write_config(tmp_path, """
name: f
scene: {kind: file, points: s.npz}
path: {history: [[6, 0, 0], [5, 0, 0]], goal: [-5, 0, 0], waypoints: 2}
output: {figures: false}
""")


def test_file_scene_errors(tmp_path, capsys):
    rng = np.random.default_rng(0)
    X = rng.uniform([-1, 3, -1], [1, 5, 1], (10, 3))
    cases = [
        ({"points": X[:, :2]}, "shape (N, 3)"),
        ({"points": np.vstack([X, [[np.nan, 0, 0]]])}, "not finite"),
        ({"points": X, "prior": np.zeros((10, 3, 3))}, "singular"),
        ({"points": X, "prior": np.ones((9, 6))}, "prior has shape"),
    ]
    for arrays, needle in cases:
        cfg = _file_scene(tmp_path, **arrays)
        out = tmp_path / "o"
        code, _, err = run_cli(["run", str(cfg), "--out", str(out)], capsys)
        assert code == 2, arrays
        assert needle in err and len(err.strip().splitlines()) == 1
        assert not out.exists()


def test_file_scene_with_prior_used_as_given(tmp_path, capsys):
    rng = np.random.default_rng(1)
    X = rng.uniform([-1, 3, -1], [1, 5, 1], (10, 3))
    A = rng.standard_normal((10, 3, 3))
    prior = A @ A.transpose(0, 2, 1) + 50 * np.eye(3)
    cfg = _file_scene(tmp_path, points=X, prior=prior)
    assert main(["run", str(cfg), "--out", str(tmp_path / "o")]) == 0
    scene = np.load(tmp_path / "o" / "scene.npz")
    np.testing.assert_array_equal(scene["prior"], prior)


def test_singular_history_prior_is_an_error_unless_regularized(tmp_path, capsys):
    X = np.array([[0.0, 4.0, 0.0], [0.5, 4.0, 0.2]])
    np.save(tmp_path / "p.npy", X)
    text = """
scene: {kind: file, points: p.npy}
path: {history: [[5, 0, 0]], goal: [-5, 0, 0], waypoints: 2}
output: {figures: false}
"""
    cfg = _write_config(tmp_path, text)
    code, _, err = run_cli(["run", str(cfg), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "singular" in err and "regularization" in err
    cfg = _write_config(tmp_path, text.replace("p.npy}", "p.npy, regularization: 1.0}"))
    assert main(["run", str(cfg), "--out", str(tmp_path / "o")]) == 0


def test_cli_subprocess_has_no_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "nlpplan", "run", str(ROOT / "configs/pointcloud.yaml"),
         "--out", str(tmp_path / "o"), "--set", "camera.sigma=-1"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "camera.sigma" in proc.stderr
    assert not (tmp_path / "o").exists()
