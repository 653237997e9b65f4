"""COLMAP binary models through pycolmap, and the plan's export formats (COLMAP, TUM).

- ``nlpplan.scenes.colmap_pycolmap`` against the numpy text reader on both shipped models,
  converted to binary by pycolmap: identical arrays.
- ``nlpplan.app.plan_export``: a random plan written as a COLMAP text model (read back by
  pycolmap) and as a TUM file (read back by an independent parser here, numpy + scipy).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from nlpplan.errors import ColmapError, ConfigError, MissingExtraError
from nlpplan.scenes.colmap import ColmapCamera, quaternion_rotation, read_model
from nlpplan.scenes.colmap_pycolmap import (
    BINARY_FILES,
    model_format,
    read_any_model,
    read_model_pycolmap,
    sorted_by_point_id,
)

DATA = Path(__file__).resolve().parents[2] / "data"
MODELS = ["lund_door", "crane_mast"]
INT_FIELDS = ("image_ids", "image_camera_ids", "point_ids", "colors", "track_point",
              "track_image")
# floats copied as parsed: bitwise when both sides hold the same double; 1 ulp allowed
# where COLMAP (std::stold) and Python (float) parse the same decimal text
RAW_FLOATS = ("translations", "points", "errors", "track_xy")
DERIVED_FLOATS = ("rotations", "centres")  # computed from the raw values


@pytest.fixture(scope="module")
def pycolmap():
    return pytest.importorskip("pycolmap")


@pytest.fixture(scope="module")
def binary_models(pycolmap, tmp_path_factory):
    """Each shipped text model written as a binary model by pycolmap."""
    out = {}
    for name in MODELS:
        d = tmp_path_factory.mktemp(f"{name}_bin")
        pycolmap.Reconstruction(str(DATA / name)).write_binary(str(d))
        out[name] = d
    return out


def assert_same_model(a, b, exact: bool):
    """Every field of two ``Reconstruction``s equal: ids, names, cameras, dtypes and shapes
    exactly; floats bitwise (``exact``) or to one ulp (raw) and 1e-12 (derived)."""
    assert a.cameras == b.cameras
    assert a.image_names == b.image_names
    assert a.notes == b.notes
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if not isinstance(x, np.ndarray):
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        if exact or f.name in INT_FIELDS:
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        elif f.name in RAW_FLOATS:
            np.testing.assert_array_max_ulp(x, y, maxulp=1)
        else:
            assert f.name in DERIVED_FLOATS
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=f.name)


# ------------------------------------------------------------------------------------------
# Reading


@pytest.mark.parametrize("name", MODELS)
def test_binary_model_equals_text_reader(name, binary_models):
    text = read_model(DATA / name)
    binary = read_model_pycolmap(binary_models[name])
    assert binary.n_points == text.n_points > 1000 and binary.n_images == text.n_images
    assert np.all(np.diff(binary.point_ids) > 0)  # pycolmap order: ascending point id
    assert_same_model(sorted_by_point_id(text), binary, exact=False)
    # the planning inputs derived from the arrays agree too
    np.testing.assert_array_equal(sorted(text.track_lengths()), sorted(binary.track_lengths()))
    assert model_format(binary_models[name]) == "binary"
    assert_same_model(read_any_model(binary_models[name]), binary, exact=True)


@pytest.mark.parametrize("name", MODELS)
def test_pycolmap_on_text_folder_equals_text_reader(name, binary_models):
    via_pycolmap = read_model_pycolmap(DATA / name)
    assert_same_model(sorted_by_point_id(read_model(DATA / name)), via_pycolmap, exact=False)
    # binary written from pycolmap's parse: every double copied
    assert_same_model(via_pycolmap, read_model_pycolmap(binary_models[name]), exact=True)
    assert model_format(DATA / name) == "text"
    assert_same_model(read_any_model(DATA / name), read_model(DATA / name), exact=True)


def test_colmap_written_text_is_in_point_id_order(pycolmap, binary_models, tmp_path):
    """A text model written by COLMAP lists points by ascending id, so the text reader gives
    the pycolmap reader's arrays without reordering."""
    pycolmap.Reconstruction(str(binary_models["crane_mast"])).write_text(str(tmp_path))
    assert_same_model(read_model(tmp_path), read_model_pycolmap(binary_models["crane_mast"]),
                      exact=True)


def test_sorted_by_point_id_keeps_observations():
    rec = read_model(DATA / "crane_mast")
    s = sorted_by_point_id(rec)
    assert np.all(np.diff(s.point_ids) > 0)

    def key(r):
        return sorted(zip(r.point_ids[r.track_point].tolist(), r.track_image.tolist(),
                          map(tuple, r.track_xy.tolist()), strict=True))

    assert key(s) == key(rec)
    np.testing.assert_array_equal(s.points[np.searchsorted(s.point_ids, rec.point_ids)],
                                  rec.points)


def _tiny_text_model(folder: Path, camera_line: str):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.txt").write_text(camera_line + "\n")
    (folder / "images.txt").write_text(
        "1 1 0 0 0 0 0 0 1 a.png\n10 20 7\n"
        "2 1 0 0 0 -1 0 0 1 b.png\n30 20 -1 12 13 7\n")
    (folder / "points3D.txt").write_text("7 0.5 0 4 10 20 30 0.25 1 0 2 1\n")


def test_unsupported_camera_model_names_the_supported(pycolmap, tmp_path):
    _tiny_text_model(tmp_path, "1 FULL_OPENCV 640 480 500 500 320 240 0.1 0 0 0 0 0 0 0")
    with pytest.raises(ColmapError, match="FULL_OPENCV.*not supported.*SIMPLE_PINHOLE, "
                                          "PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, "
                                          "OPENCV_FISHEYE"):
        read_model_pycolmap(tmp_path)


def test_tiny_model_both_readers(pycolmap, tmp_path):
    _tiny_text_model(tmp_path / "t", "1 PINHOLE 640 480 500 510 320 240")
    pycolmap.Reconstruction(str(tmp_path / "t")).write_binary(str(tmp_path))
    a, b = read_model(tmp_path / "t"), read_any_model(tmp_path)
    assert_same_model(a, b, exact=True)
    assert b.cameras == {1: ColmapCamera(1, "PINHOLE", 640.0, 480.0, (500.0, 510.0, 320.0,
                                                                      240.0))}
    np.testing.assert_array_equal(b.track_xy, [[10.0, 20.0], [12.0, 13.0]])
    np.testing.assert_array_equal(b.centres, [[0, 0, 0], [1, 0, 0]])
    # an inconsistent POINT3D_ID column: the text reader notes it; pycolmap takes the
    # tracks when it reads text, so both readers have the same tracks
    (tmp_path / "t" / "images.txt").write_text(
        (tmp_path / "t" / "images.txt").read_text().replace("10 20 7", "10 20 -1"))
    a, c = read_model(tmp_path / "t"), read_model_pycolmap(tmp_path / "t")
    assert len(a.notes) == 1 and "disagree" in a.notes[0] and c.notes == []
    np.testing.assert_array_equal(a.track_xy, c.track_xy)


def test_missing_pycolmap_names_the_extra(monkeypatch, tmp_path):
    for f in BINARY_FILES:
        (tmp_path / f).write_bytes(b"")
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # "import pycolmap" now fails
    with pytest.raises(MissingExtraError, match=r"binary models.*'pycolmap'.*nlpplan\[colmap\]"):
        read_any_model(tmp_path)
    with pytest.raises(ImportError):  # MissingExtraError is an ImportError
        read_model_pycolmap(tmp_path)
    assert read_any_model(DATA / "crane_mast").n_images == 8  # text needs no pycolmap


def test_folder_without_a_model(tmp_path):
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 640 480 500 500 320 240\n")
    (tmp_path / "images.bin").write_bytes(b"")
    with pytest.raises(ColmapError) as err:
        read_any_model(tmp_path)
    msg = str(err.value)
    assert str(tmp_path) in msg
    for f in ("cameras.txt", "images.txt", "points3D.txt", "cameras.bin", "images.bin",
              "points3D.bin"):
        assert f in msg
    assert "found cameras.txt, images.bin" in msg
    with pytest.raises(ColmapError, match="not a folder"):
        read_any_model(tmp_path / "missing")


def test_corrupt_binary_is_a_colmap_error(pycolmap, binary_models, tmp_path):
    for f in BINARY_FILES:
        (tmp_path / f).write_bytes((binary_models["crane_mast"] / f).read_bytes())
    (tmp_path / "cameras.bin").write_bytes(b"\x01\x00")
    with pytest.raises(ColmapError, match=str(tmp_path)):
        read_model_pycolmap(tmp_path)


# ------------------------------------------------------------------------------------------
# Writing


def _random_plan(m=12, n=40, seed=3):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    R = Rotation.random(m, random_state=seed).as_matrix()
    R[0] = np.diag([1.0, -1.0, -1.0])  # half turns: w = 0
    R[1] = np.diag([-1.0, -1.0, 1.0])
    R[2] = np.eye(3)
    c = rng.normal(scale=3.0, size=(m, 3))
    X = rng.normal(scale=5.0, size=(n, 3))
    return R, c, X


def test_rotation_quaternion_inverts_quaternion_rotation():
    from scipy.spatial.transform import Rotation

    from nlpplan.app.plan_export import rotation_quaternion

    R = np.concatenate([Rotation.random(500, random_state=0).as_matrix(), _random_plan()[0],
                        Rotation.from_rotvec([[np.pi, 0, 0], [0, 0, -np.pi],
                                              [np.pi / 2**0.5, -np.pi / 2**0.5, 0]]).as_matrix()])
    q = rotation_quaternion(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, rtol=0, atol=1e-15)
    np.testing.assert_allclose(quaternion_rotation(q), R, rtol=0, atol=1e-14)
    assert np.all(q[:, 0] >= 0)
    half = q[:, 0] == 0
    assert half.sum() >= 2
    lead = np.array([r[np.flatnonzero(r)[0]] for r in q[half, 1:]])
    assert np.all(lead > 0)
    ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]  # scipy: x, y, z, w
    np.testing.assert_allclose(np.abs(np.sum(ref * q, axis=1)), 1, rtol=0, atol=1e-12)
    assert rotation_quaternion(R[0]).shape == (4,)


def test_colmap_plan_reads_back_with_pycolmap(pycolmap, tmp_path):
    from nlpplan.app.plan_export import write_colmap_plan

    R, c, X = _random_plan()
    cam = read_model(DATA / "lund_door").cameras[1]
    ids = np.arange(100, 100 + X.shape[0]) * 3
    out = write_colmap_plan(tmp_path / "plan", cam, R, c, X, point_ids=ids)
    rec = pycolmap.Reconstruction(str(out))
    (pcam,) = rec.cameras.values()
    assert (pcam.camera_id, pcam.model_name, pcam.width, pcam.height) == (1, "SIMPLE_RADIAL",
                                                                          1296, 1936)
    np.testing.assert_array_equal(pcam.params, cam.params)
    assert sorted(rec.images) == list(range(1, len(R) + 1))
    for k in range(len(R)):
        im = rec.images[k + 1]
        assert im.name == f"plan_{k:03d}.png" and im.num_points2D() == 0
        T = im.cam_from_world()
        np.testing.assert_allclose(T.rotation.matrix(), R[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(im.projection_center(), c[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(T.translation, -R[k] @ c[k], rtol=0, atol=1e-12)
    assert sorted(rec.points3D) == ids.tolist()
    for i, x in zip(ids.tolist(), X, strict=True):
        p = rec.points3D[i]
        np.testing.assert_array_equal(p.xyz, x)  # repr: exact round trip
        assert p.color.tolist() == [128, 128, 128] and p.error == 0 and p.track.length() == 0
    # the numpy text reader parses the same cameras and poses (it needs tracks for points)
    hdr = [ln.split() for ln in (out / "images.txt").read_text().splitlines()
           if ln and not ln.startswith("#")]
    q = np.array([[float(v) for v in h[1:5]] for h in hdr])
    np.testing.assert_allclose(quaternion_rotation(q), R, rtol=0, atol=1e-12)


def test_colmap_plan_from_intrinsics(pycolmap, tmp_path):
    from nlpplan.app.plan_export import colmap_camera_model, write_colmap_plan
    from nlpplan.model.camera import Intrinsics

    assert colmap_camera_model(Intrinsics(500, 500, 320, 240, 640, 480))[:2] == (
        "SIMPLE_PINHOLE", (500.0, 320.0, 240.0))
    assert colmap_camera_model(Intrinsics(500, 500, 320, 240, 640, 480, 0.1, 0.0))[0] == \
        "SIMPLE_RADIAL"
    assert colmap_camera_model(Intrinsics(500, 500, 320, 240, 640, 480, 0.1, 0.2))[0] == \
        "RADIAL"
    assert colmap_camera_model(Intrinsics(500, 501, 320, 240, 640, 480))[0] == "PINHOLE"
    intr = Intrinsics(500, 501, 320, 240, 640, 480, -0.1, 0.02)
    R, c, _ = _random_plan(m=3)
    out = write_colmap_plan(tmp_path, intr, R, c, names=["a.png", "b.png", "c.png"])
    rec = pycolmap.Reconstruction(str(out))
    assert rec.cameras[1].model_name == "OPENCV"
    np.testing.assert_array_equal(rec.cameras[1].params, [500, 501, 320, 240, -0.1, 0.02, 0, 0])
    assert [rec.images[k].name for k in (1, 2, 3)] == ["a.png", "b.png", "c.png"]
    assert rec.num_points3D() == 0
    with pytest.raises(ConfigError, match="camera.width"):
        write_colmap_plan(tmp_path, Intrinsics(500, 500, 320, 240, 640.5, 480), R, c)
    with pytest.raises(ValueError, match="rotations"):
        write_colmap_plan(tmp_path, intr, 2 * R, c)


def _read_tum(path):
    """Independent TUM parser: (timestamps, positions, camera-to-world rotations, quats)."""
    from scipy.spatial.transform import Rotation

    rows = np.loadtxt(path, comments="#", ndmin=2)
    assert rows.shape[1] == 8
    return rows[:, 0], rows[:, 1:4], Rotation.from_quat(rows[:, 4:8]).as_matrix(), rows[:, 4:]


def test_tum_reads_back(tmp_path):
    from nlpplan.app.plan_export import write_tum

    R, c, _ = _random_plan()
    t, pos, Rcw, q = _read_tum(write_tum(tmp_path / "tum.txt", R, c))
    np.testing.assert_array_equal(t, np.arange(len(R)))
    np.testing.assert_array_equal(pos, c)  # repr: exact round trip
    np.testing.assert_allclose(Rcw, np.swapaxes(R, 1, 2), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, rtol=0, atol=1e-15)
    assert np.all(q[:, 3] >= 0)  # qw >= 0
    # camera-to-world: the camera's optical axis (+z) in world coordinates is R^T e_z
    np.testing.assert_allclose(Rcw[:, :, 2], R[:, 2, :], rtol=0, atol=1e-12)
    stamps = 1.7e9 + 0.1 * np.arange(len(R)) + 1e-7
    t, *_ = _read_tum(write_tum(tmp_path / "tum2.txt", R, c, timestamps=stamps))
    np.testing.assert_array_equal(t, stamps)
    with pytest.raises(ValueError, match="timestamps"):
        write_tum(tmp_path / "x.txt", R, c, timestamps=[0.0])


def test_export_plan_writes_both(pycolmap, tmp_path):
    from nlpplan.app.plan_export import export_plan
    from nlpplan.model.camera import Intrinsics, rotation_numeric

    path = np.array([[5.0, 0, 1], [4, 2, 1], [2, 4, 1.5], [0, 5, 1]])
    files = export_plan(tmp_path, Intrinsics(500, 500, 320, 240, 640, 480), path,
                        interest=[0, 0, 1], up=[0, 0, 1], points=np.zeros((3, 3)))
    assert files == {"colmap_plan": "colmap_plan", "trajectory_tum": "trajectory_tum.txt"}
    rec = pycolmap.Reconstruction(str(tmp_path / "colmap_plan"))
    _, pos, Rcw, _ = _read_tum(tmp_path / "trajectory_tum.txt")
    np.testing.assert_array_equal(pos, path)
    for k, p in enumerate(path):
        R = rotation_numeric(p, [0, 0, 1], [0, 0, 1])
        np.testing.assert_allclose(rec.images[k + 1].cam_from_world().rotation.matrix(), R,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(Rcw[k], R.T, rtol=0, atol=1e-12)
