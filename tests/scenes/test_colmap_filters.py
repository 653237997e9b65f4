"""COLMAP's kind of point filters: a generated model with one defect of each kind, the
dropped points and notes against the construction, brute-force triangulation angles, and a
raw model with a point at a camera centre that plans with the defaults."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nlpplan.app.config import ConfigError, config_from_dict
from nlpplan.app.scene import build_scene
from nlpplan.errors import NlpplanError
from nlpplan.scenes.colmap import read_model
from nlpplan.scenes.colmap_filters import colmap_filters, max_triangulation_angles

F, W, H = 400.0, 640, 480


def project(c, X):
    """Pixel of X in a camera at c with identity rotation (looking along +z)."""
    Y = X - c
    return F * Y[0] / Y[2] + W / 2, F * Y[1] / Y[2] + H / 2


def write_line_model(folder: Path, defects: bool = True, far=()) -> dict:
    """Six cameras on the x axis looking along +z, 30 points 8 in front; with ``defects``:
    point 100 at the centre of camera 2 (seen by cameras 0, 2 and 4), point 101 behind camera
    0 (seen by 0, 1, 2: its stored pixel is the projection), point 102 very far (rays
    within 0.1 deg), point 103 with one observation 10 px off (in a track of 3: the
    observation goes, the point stays) and point 104 with 2 observations, one 10 px off
    (dropped); ``far``: ids of more points seen by every camera from 400 to 600 units away
    (rays within 0.4 deg)."""
    rng = np.random.default_rng(0)
    cams = [np.array([0.5 * k, 0.0, 0.0]) for k in range(6)]
    pts = {i: np.array([rng.uniform(-2, 2), rng.uniform(-1, 1), 8.0]) for i in range(30)}
    tracks = {i: list(range(6)) for i in pts}
    offsets = {}
    if defects:
        pts[100], tracks[100] = cams[2].copy(), [0, 2, 4]
        pts[101], tracks[101] = np.array([0.2, 0.1, -3.0]), [0, 1, 2]
        pts[102], tracks[102] = np.array([0.0, 0.0, 3000.0]), [0, 5]
        pts[103], tracks[103] = np.array([0.3, 0.2, 6.0]), [1, 2, 3]
        offsets[(103, 2)] = 10.0
        pts[104], tracks[104] = np.array([-0.3, 0.2, 6.0]), [3, 4]
        offsets[(104, 4)] = 10.0
    for j, pid in enumerate(far):
        pts[pid], tracks[pid] = np.array([0.5 * j - 1.0, 0.3, 400.0 + 100.0 * j]), list(range(6))
    kp = {k: [] for k in range(6)}
    pt_lines = []
    for pid, X in pts.items():
        refs = []
        for k in tracks[pid]:
            u, v = project(cams[k], X) if X[2] != cams[k][2] else (W / 2, H / 2)
            kp[k].append((u + offsets.get((pid, k), 0.0), v, pid))
            refs += [k + 1, len(kp[k]) - 1]
        pt_lines.append(f"{pid} {float(X[0])!r} {float(X[1])!r} {float(X[2])!r} 0 0 0 0.5 "
                        + " ".join(map(str, refs)))
    img_lines = []
    for k, c in enumerate(cams):
        img_lines.append(f"{k + 1} 1 0 0 0 {-float(c[0])!r} 0 0 1 im{k}.png")
        img_lines.append(" ".join(f"{float(u)!r} {float(v)!r} {p}" for u, v, p in kp[k]))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.txt").write_text(f"1 PINHOLE {W} {H} {F} {F} {W / 2} {H / 2}\n")
    (folder / "images.txt").write_text("\n".join(img_lines) + "\n")
    (folder / "points3D.txt").write_text("\n".join(pt_lines) + "\n")
    return {"cams": cams, "pts": pts}


def test_each_filter_drops_its_defect(tmp_path):
    write_line_model(tmp_path / "m")
    rec = read_model(tmp_path / "m")
    ids = rec.point_ids.tolist()

    def dropped(kept):
        return set(ids) - set(kept.point_ids.tolist())

    # each filter alone
    kept, notes = colmap_filters(rec, None, True, None)
    assert dropped(kept) == {100, 101}  # depth 0 (all cameras at z = 0) and behind
    assert any("positive_depth: dropped 2 of 35" in n for n in notes)
    kept, notes = colmap_filters(rec, None, False, 1.5)
    assert dropped(kept) == {102}
    assert any("min_triangulation_angle 1.5 deg: dropped 1 of 35" in n for n in notes)
    kept, notes = colmap_filters(rec, 4.0, False, None)
    assert {104} <= dropped(kept) and 103 not in dropped(kept) and 102 not in dropped(kept)
    assert kept.track_lengths()[kept.point_ids.tolist().index(103)] == 2
    # all three (the defaults)
    kept, notes = colmap_filters(rec)
    assert dropped(kept) == {100, 101, 102, 104}
    assert "kept 31 of 35 points" in notes[0]
    # switched off: nothing happens
    same, notes = colmap_filters(rec, None, False, None)
    assert same.n_points == rec.n_points and notes == []


def test_triangulation_angles_brute_force(tmp_path):
    write_line_model(tmp_path / "m")
    rec = read_model(tmp_path / "m")
    got = max_triangulation_angles(rec)
    for i, X in enumerate(rec.points):
        C = rec.centres[rec.track_image[rec.track_point == i]]
        best = 0.0
        for a in C:
            for b in C:
                u, v = a - X, b - X
                if not (np.linalg.norm(u) and np.linalg.norm(v)):
                    continue  # point 100 at a camera centre: no ray
                cos = u @ v / np.linalg.norm(u) / np.linalg.norm(v)
                best = max(best, np.degrees(np.arccos(np.clip(cos, -1, 1))))
        assert got[i] == pytest.approx(best, abs=1e-6)


def config(path, **scene):
    return config_from_dict({"name": "f", "camera": {"sigma": 1.0, "up": [0, -1, 0]},
                             "scene": {"kind": "colmap", "path": str(path), **scene},
                             "path": {"goal": [3.0, 0.0, 1.0], "waypoints": 2}})


def test_raw_model_with_a_point_at_a_camera_centre_plans_by_default(tmp_path):
    write_line_model(tmp_path / "m")
    scene = build_scene(config(tmp_path / "m"))
    assert scene.points.shape[0] == 31
    assert np.all(np.isfinite(scene.prior))
    assert any("kept 31 of 35 points" in n for n in scene.notes)
    with pytest.raises(NlpplanError):
        build_scene(config(tmp_path / "m", max_reprojection_error=None, positive_depth=False,
                           min_triangulation_angle=None))


def test_filter_keys_are_checked(tmp_path):
    write_line_model(tmp_path / "m", defects=False)
    with pytest.raises(ConfigError, match="scene.min_triangulation_angle"):
        config(tmp_path / "m", min_triangulation_angle=-1)
    with pytest.raises(ConfigError, match="scene.positive_depth"):
        config(tmp_path / "m", positive_depth=1)
    with pytest.raises(ConfigError, match="only used when scene.kind is 'colmap'"):
        config_from_dict({"name": "f", "scene": {"kind": "cloud", "positive_depth": False}})
    clean = build_scene(config(tmp_path / "m"))
    assert clean.points.shape[0] == 30


@pytest.mark.slow
def test_nlpplan_run_plans_a_raw_model_and_names_what_it_dropped(tmp_path, capsys):
    """``nlpplan run`` on a raw model (a point at a camera centre, one behind a camera,
    three with tiny triangulation angles, one left with one good observation) with the
    default filters: it plans, and result.json's scene.notes give each filter's count and
    POINT3D_IDs, which are the construction's; with a filter that leaves nothing a
    SceneError says so and nothing is written."""
    import json

    import yaml

    from nlpplan.app.cli import main
    from nlpplan.errors import SceneError

    truth = write_line_model(tmp_path / "m", far=(105, 106))
    angles = {pid: np.degrees(max(
        np.arccos(np.clip((a - X) @ (b - X) / np.linalg.norm(a - X) / np.linalg.norm(b - X),
                          -1, 1)) for a in truth["cams"] for b in truth["cams"]))
        for pid, X in truth["pts"].items() if pid in (102, 105, 106)}
    assert max(angles.values()) < 1.5  # the tiny angles the filter must catch
    cfg = {"name": "raw", "camera": {"sigma": 1.0, "up": [0, -1, 0]},
           "scene": {"kind": "colmap", "path": str(tmp_path / "m")},
           "path": {"goal": [3.0, 0.0, 1.0], "waypoints": 2},
           "output": {"figures": False}}
    (tmp_path / "raw.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["run", str(tmp_path / "raw.yaml"), "--out", str(tmp_path / "out")]) == 0
    res = json.loads((tmp_path / "out" / "result.json").read_text())
    notes = res["scene"]["notes"]
    assert res["scene"]["n_points"] == 37 - 6  # 100, 101, 102, 104, 105, 106
    assert np.all(np.isfinite(np.asarray(res["optimized"]["path"], float)))
    assert "kept 31 of 37 points" in notes[0]
    text = "\n".join(notes)
    assert "scene.positive_depth: dropped 2 of 37 points behind or at the centre of an " \
           "observing image (POINT3D_ID 100, 101)" in text
    assert "scene.min_triangulation_angle 1.5 deg: dropped 3 of 37 points whose observing " \
           "rays are more nearly parallel (POINT3D_ID 102, 105, 106)" in text
    assert "scene.max_reprojection_error 4 px: removed 2 of" in text  # 103, 104
    assert "dropped 1 points left with fewer than 2 observing images (POINT3D_ID 104)" in text
    # every point filtered: a SceneError naming the filters, and no result folder
    cfg["scene"]["min_triangulation_angle"] = 60.0
    with pytest.raises(SceneError, match="filters dropped all 37 points.*"
                                         "min_triangulation_angle 60 deg: dropped"):
        build_scene(config_from_dict(cfg))
    (tmp_path / "all.yaml").write_text(yaml.safe_dump(cfg))
    capsys.readouterr()
    assert main(["run", str(tmp_path / "all.yaml"), "--out", str(tmp_path / "none")]) != 0
    assert "dropped all 37 points" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()
