"""Tests of nlpplan.app.config: defaults, YAML round trip, paths, validation messages, overrides."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nlpplan.app.config import (
    CameraConfig,
    Config,
    ConfigError,
    CostConfig,
    PathConfig,
    SceneConfig,
    SolverConfig,
    config_from_dict,
    load_config,
    parse_override,
)
from nlpplan.model.camera import Intrinsics


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def error_of(data: dict, base_dir: str | Path = ".") -> str:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, base_dir=str(base_dir))
    return str(info.value)


FULL_YAML = """\
    name: full
    seed: 7
    camera:
      fx: 400
      fy: 410.5
      cx: 300
      cy: 200
      width: 600
      height: 400
      distortion: [0.01, -0.002]
      sigma: 0.5
      up: [0, 1, 0]
    scene:
      kind: file
      points: data/points.npz
      regularization: 1e-6
    path:
      history: [[6, 0, 0], [5.5, 0, 0], [5, 0, 0]]
      goal: [-5, 0, 0]
      waypoints: 6
      interest: [0, 4, 0]
    cost:
      alpha: 2e-7
      q: 3
      offset: 0.1
      beta: 2.0
      residual: scalar
      subset: 50
    visibility:
      sharpness: 0.5
    obstacles:
      - {kind: sphere, center: [0, 2, 0], radius: 0.5}
      - {kind: box, lower: [1, 1, -1], upper: [2, 2, 1], margin: 0.2}
    bound: paper
    solver:
      name: sqp
      max_iter: 50
      tol: 1e-6
      time_limit: 2.5
      multistart: 3
      compiled: true
      hessian: exact
      options: {print_level: 0, mu_init: 1e-6, nested: {list: [1, 2]}}
    receding:
      enabled: true
      update_interest: true
      trials: 4
    output:
      dir: out/full
      figures: false
    sweep:
      cost.alpha: [1e-7, 2e-7]
      solver.options.mu_init: [1e-4]
"""


@pytest.fixture
def full_config(tmp_path: Path) -> Path:
    """FULL_YAML in tmp_path/exp, with the dummy scene file it names."""
    (tmp_path / "exp" / "data").mkdir(parents=True)
    np.savez(tmp_path / "exp" / "data" / "points.npz", points=np.zeros((4, 3)))
    return write(tmp_path / "exp" / "config.yaml", FULL_YAML)


# ------------------------------------------------------------------------------------------
# Defaults and round trip


def test_defaults_from_empty_sources(tmp_path: Path) -> None:
    empty = write(tmp_path / "empty.yaml", "")
    sections = write(tmp_path / "sections.yaml", "cost:\nsolver:\nobstacles:\nsweep:\n")
    assert load_config(empty) == Config() == config_from_dict({})
    assert load_config(sections) == Config()
    cfg = Config()
    assert cfg.cost.alpha == 1e-7 and cfg.path.waypoints == 4 and cfg.bound == "tight"
    assert cfg.path.start == (5.0, 0.0, 0.0)
    assert cfg.solver.options == {} and cfg.obstacles == () and cfg.sweep == {}
    assert isinstance(cfg.camera.fx, float) and isinstance(cfg.path.history[0][0], float)


def test_full_round_trip(full_config: Path) -> None:
    cfg = load_config(full_config)
    assert cfg.cost.alpha == 2e-7 and cfg.solver.tol == 1e-6  # YAML-1.1 "1e-7" strings fixed
    assert cfg.solver.options["mu_init"] == 1e-6
    assert cfg.camera.fx == 400.0 and isinstance(cfg.camera.fx, float)
    assert cfg.path.interest == (0.0, 4.0, 0.0)
    assert cfg.obstacles[0]["center"] == (0, 2, 0)
    assert cfg.sweep["cost.alpha"] == (1e-7, 2e-7)

    data = cfg.to_dict()
    assert "base_dir" not in data
    assert data["sweep"]["cost.alpha"] == [1e-7, 2e-7]
    assert data["solver"]["options"] == {"print_level": 0, "mu_init": 1e-6,
                                         "nested": {"list": [1, 2]}}
    again = config_from_dict(json.loads(json.dumps(data)))
    assert again == cfg
    assert again.to_dict() == data
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    hash(cfg)


def test_frozen(full_config: Path) -> None:
    cfg = load_config(full_config)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.cost.alpha = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        cfg.solver.options["print_level"] = 5  # type: ignore[index]
    plain = cfg.solver.options.to_dict()  # type: ignore[attr-defined]
    plain["print_level"] = 5
    assert cfg.solver.options["print_level"] == 0


def test_sections_from_mappings_and_direct_validation() -> None:
    cfg = Config(cost={"alpha": 1}, solver=SolverConfig(name="lm"))  # type: ignore[arg-type]
    assert cfg.cost == CostConfig(alpha=1.0) and cfg.solver.name == "lm"
    with pytest.raises(ConfigError, match=r"^cost\.alpha: expected a number > 0, got -1$"):
        CostConfig(alpha=-1)
    with pytest.raises(ConfigError, match=r"^camera\.sigma:"):
        CameraConfig(sigma=0.0)
    with pytest.raises(ConfigError, match=r"^cost: expected a mapping, got 3$"):
        Config(cost=3)  # type: ignore[arg-type]
    assert PathConfig(waypoints=4.0).waypoints == 4  # type: ignore[arg-type]
    assert isinstance(PathConfig(waypoints=np.int64(3)).waypoints, int)  # type: ignore[arg-type]


def test_intrinsics() -> None:
    cam = CameraConfig(fx=400, cy=100, distortion=(0.1, -0.2))
    assert cam.intrinsics() == Intrinsics(400.0, 500.0, 320.0, 100.0, 640.0, 480.0, 0.1, -0.2)


# ------------------------------------------------------------------------------------------
# Files


def test_relative_scene_file_resolved_against_config_folder(
        full_config: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    cfg = load_config(full_config)
    expected = tmp_path / "exp" / "data" / "points.npz"
    assert Path(cfg.scene.points) == expected and Path(cfg.scene.points).is_absolute()
    assert cfg.base_dir == str(tmp_path / "exp")
    # an absolute path survives to_dict/config_from_dict from any folder
    assert config_from_dict(cfg.to_dict()).scene.points == str(expected)


def test_colmap_folder(tmp_path: Path) -> None:
    (tmp_path / "model").mkdir()
    cfg = config_from_dict({"scene": {"kind": "colmap", "path": "model"}}, tmp_path)
    assert cfg.scene.path == str(tmp_path / "model")
    message = error_of({"scene": {"kind": "colmap", "path": "missing"}}, tmp_path)
    assert message.startswith("scene.path: folder 'missing' not found")


def test_missing_scene_file(tmp_path: Path) -> None:
    message = error_of({"scene": {"kind": "file", "points": "x.npz"}}, tmp_path)
    assert message == (f"scene.points: file 'x.npz' not found "
                       f"(resolved to {tmp_path / 'x.npz'})")


@pytest.mark.parametrize(("scene", "fragment"), [
    ({"kind": "file"}, "scene.points: required when scene.kind is 'file'"),
    ({"kind": "colmap"}, "scene.path: required when scene.kind is 'colmap'"),
    ({"kind": "file", "points": "pts.txt"}, "scene.points: expected a .npy, .csv or .npz"),
    ({"points": "pts.npz"}, "scene.points: only used when scene.kind is 'file'"),
    ({"kind": "file", "points": "dir.npy"}, "scene.points: expected a file, got 'dir.npy'"),
])
def test_scene_file_rules(tmp_path: Path, scene: dict, fragment: str) -> None:
    (tmp_path / "dir.npy").mkdir()
    (tmp_path / "pts.npz").touch()
    (tmp_path / "pts.txt").touch()
    assert error_of({"scene": scene}, tmp_path).startswith(fragment)


def test_config_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^config file '.*nope\.yaml' not found$"):
        load_config(tmp_path / "nope.yaml")
    bad = write(tmp_path / "bad.yaml", "cost:\n  alpha: 1\n q: 2\n")
    with pytest.raises(ConfigError, match=r"invalid YAML at line 3"):
        load_config(bad)
    dup = write(tmp_path / "dup.yaml", "cost:\n  alpha: 1\n  alpha: 2\n")
    with pytest.raises(ConfigError, match=r"line 3.*duplicate key 'alpha'"):
        load_config(dup)
    top = write(tmp_path / "list.yaml", "- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"expected a mapping of sections.*got \[1, 2\]"):
        load_config(top)


# ------------------------------------------------------------------------------------------
# Validation messages


def test_unknown_top_level_key_with_suggestion() -> None:
    message = error_of({"sovler": {}})
    assert message.startswith("unknown key 'sovler'; valid keys at the top level: bound, ")
    assert message.endswith("(did you mean 'solver'?)")


def test_misspelt_nested_key() -> None:
    assert error_of({"cost": {"alpa": 1}}) == (
        "unknown key 'cost.alpa'; valid keys in 'cost': alpha, beta, criterion, criterion_p, "
        "gamma, offset, pose_prior_sigma, poses, q, residual, subset (did you mean 'alpha'?)")
    assert "(did you mean" not in error_of({"camera": {"zzz": 1}})
    assert error_of({"scene": {"base_dir": "x"}}).startswith("unknown key 'scene.base_dir'")
    assert error_of({"path": {"goal_rotaton": 1}}) == (
        "unknown key 'path.goal_rotaton'; valid keys in 'path': goal, goal_orientation, "
        "goal_rotation, history, interest, segment_samples, waypoints (did you mean "
        "'goal_rotation'?)")


NAN = float("nan")


@pytest.mark.parametrize(("data", "message"), [
    ({"cost": {"alpha": 0}}, "cost.alpha: expected a number > 0, got 0"),
    ({"cost": {"alpha": -1e-7}}, "cost.alpha: expected a number > 0, got -1e-07"),
    ({"cost": {"q": 0.5}}, "cost.q: expected a number >= 1, got 0.5"),
    ({"camera": {"sigma": -1.0}}, "camera.sigma: expected a number > 0, got -1.0"),
    ({"camera": {"sigma": 0}}, "camera.sigma: expected a number > 0, got 0"),
    ({"camera": {"cx": math.inf}}, "camera.cx: expected a finite number, got inf"),
    ({"path": {"goal": [NAN, 0, 0]}}, "path.goal: expected 3 finite numbers, got [nan, 0, 0]"),
    ({"path": {"history": [[1, 2, 3], [0, NAN, 0]]}},
     "path.history[1]: expected 3 finite numbers, got [0, nan, 0]"),
    ({"path": {"goal": [1, 2]}}, "path.goal: expected 3 finite numbers, got [1, 2]"),
    ({"path": {"goal": "home"}}, "path.goal: expected 3 finite numbers, got 'home'"),
    ({"path": {"history": []}},
     "path.history: expected a list of at least one [x, y, z] position, got []"),
    ({"path": {"goal": [5, 0, 0]}}, "path.goal: expected a position different from the start"),
    ({"path": {"interest": "middle"}},
     "path.interest: expected 'centroid' or 3 finite numbers, got 'middle'"),
    ({"solver": {"name": "ipot"}},
     "solver.name: expected one of 'ipopt', 'lm', 'sqp', 'paper-lm', 'trust-region', got 'ipot' "
     "(did you mean 'ipopt'?)"),
    ({"bound": "loose"}, "bound: expected one of 'paper', 'tight', 'none', got 'loose'"),
    ({"cost": {"alpha": True}}, "cost.alpha: expected a number > 0, got true"),
    ({"path": {"waypoints": True}},
     "path.waypoints: expected an integer >= 1 and <= 100, got true"),
    ({"path": {"waypoints": 2.5}}, "path.waypoints: expected an integer >= 1 and <= 100, got 2.5"),
    ({"scene": {"rows": 1}}, "scene.rows: expected an integer >= 2 and <= 1000, got 1"),
    ({"path": {"waypoints": 1548658}},
     "path.waypoints: expected an integer >= 1 and <= 100, got 1548658"),
    ({"seed": -1}, "seed: expected an integer >= 0, got -1"),
    ({"solver": {"compiled": 1}}, "solver.compiled: expected true or false, got 1"),
    ({"solver": {"time_limit": 0}}, "solver.time_limit: expected a number > 0 or null, got 0"),
    ({"cost": {"subset": 0}}, "cost.subset: expected an integer >= 1 or null, got 0"),
    ({"scene": {"extent": [1, 0, 1]}}, "scene.extent: expected 3 finite numbers > 0"),
    ({"camera": {"up": [0, 0, 0]}}, "camera.up: expected 3 finite numbers, not all zero"),
    ({"camera": {"distortion": [0.1]}},
     "camera.distortion: camera.model 'radial' takes 2 coefficients (k1, k2), got [0.1]"),
    ({"camera": {"model": "opencv", "distortion": [0.1, 0.0]}},
     "camera.distortion: camera.model 'opencv' takes 4 coefficients (k1, k2, p1, p2)"),
    ({"camera": {"model": "fisheye"}},
     "camera.model: expected one of 'pinhole', 'radial', 'opencv', 'opencv_fisheye'"),
    ({"camera": {"distortion": [0, 0, 0, 0, 0]}},
     "camera.distortion: expected a list of at most 4 finite numbers"),
    ({"solver": {"options": [1]}}, "solver.options: expected a mapping of backend options"),
    ({"obstacles": [{"kind": "sphere"}, 3]}, "obstacles[1]: expected a mapping, got 3"),
    ({"cost": 3}, "cost: expected a mapping, got 3"),
    ({"name": ""}, "name: expected a non-empty plain name"),
])
def test_bad_values(data: dict, message: str) -> None:
    assert error_of(data).startswith(message)


def test_error_is_value_error() -> None:
    assert issubclass(ConfigError, ValueError)


# ------------------------------------------------------------------------------------------
# Overrides


@pytest.mark.parametrize(("text", "expected"), [
    ("cost.alpha=2e-7", ("cost.alpha", 2e-7)),
    ("cost.alpha=-1E+3", ("cost.alpha", -1000.0)),
    ("path.goal=[1,2,3]", ("path.goal", [1, 2, 3])),
    ("solver.compiled=true", ("solver.compiled", True)),
    ("solver.name=lm", ("solver.name", "lm")),
    ("solver.time_limit=", ("solver.time_limit", None)),
    (" name = a=b ", ("name", "a=b")),
    ("name=[unclosed", ("name", "[unclosed")),
])
def test_parse_override(text: str, expected: tuple) -> None:
    assert parse_override(text) == expected


@pytest.mark.parametrize("text", ["cost.alpha", "=3", ""])
def test_parse_override_rejects(text: str) -> None:
    with pytest.raises(ConfigError, match="expected 'dotted.key=value'"):
        parse_override(text)


def test_load_with_overrides(tmp_path: Path) -> None:
    path = write(tmp_path / "c.yaml", "cost: {alpha: 1e-7}\n")
    cfg = load_config(path, ["cost.alpha=2e-7", "path.goal=[1,2,3]", "solver.compiled=true",
                             "solver.options.max_cpu_time=5", "sweep.cost.q=[1, 2]"])
    assert cfg.cost.alpha == 2e-7
    assert cfg.path.goal == (1.0, 2.0, 3.0)
    assert cfg.solver.compiled is True
    assert cfg.solver.options == {"max_cpu_time": 5}
    assert cfg.sweep == {"cost.q": (1, 2)}
    with pytest.raises(ConfigError, match=r"^cost\.alpha: expected a number > 0, got -1$"):
        load_config(path, ["cost.alpha=-1"])


@pytest.mark.parametrize(("override", "fragment"), [
    ("cost.alpa=1", "unknown key 'cost.alpa'; valid keys in 'cost': alpha, beta, criterion, "
                    "criterion_p, gamma, offset, pose_prior_sigma, poses, q, residual, "
                    "subset (did you mean 'alpha'?)"),
    ("colour=1", "unknown key 'colour'; valid keys at the top level:"),
    ("cost.alpha.x=1", "invalid key 'cost.alpha.x': 'cost.alpha' is a value, not a section"),
    ("sweep.cost.alpa=[1]", "sweep: unknown key 'cost.alpa'"),
    ("cost..alpha=1", "invalid key 'cost..alpha': expected a dotted name"),
])
def test_override_of_unknown_key_fails(tmp_path: Path, override: str, fragment: str) -> None:
    path = write(tmp_path / "c.yaml", "")
    with pytest.raises(ConfigError) as info:
        load_config(path, [override])
    assert str(info.value).startswith(fragment)


def test_override_into_non_mapping_section(tmp_path: Path) -> None:
    path = write(tmp_path / "c.yaml", "cost: 3\n")
    with pytest.raises(ConfigError, match=r"^cost: expected a mapping, got 3$"):
        load_config(path, ["cost.alpha=1"])


def test_with_overrides(full_config: Path, tmp_path: Path) -> None:
    cfg = load_config(full_config)
    (tmp_path / "exp" / "other.npy").touch()
    new = cfg.with_overrides({"cost.alpha": 5e-7, "path.goal": (0, 0, 9),
                              "scene.points": "other.npy", "solver.options.print_level": 5})
    assert new.cost.alpha == 5e-7 and new.path.goal == (0.0, 0.0, 9.0)
    assert new.scene.points == str(tmp_path / "exp" / "other.npy")  # against base_dir
    assert new.solver.options["print_level"] == 5 and new.solver.options["mu_init"] == 1e-6
    assert new.base_dir == cfg.base_dir
    assert cfg.cost.alpha == 2e-7  # unchanged
    assert new.with_overrides({"cost.alpha": 2e-7, "path.goal": [-5, 0, 0],
                               "scene.points": "data/points.npz",
                               "solver.options.print_level": 0}) == cfg
    with pytest.raises(ConfigError, match=r"^cost\.q: expected a number >= 1, got 0$"):
        cfg.with_overrides({"cost.q": 0})
    with pytest.raises(ConfigError, match=r"^unknown key 'cost\.qq'"):
        cfg.with_overrides({"cost.qq": 2})


# ------------------------------------------------------------------------------------------
# Sweeps


def test_sweep_keys() -> None:
    cfg = config_from_dict({"sweep": {"cost.alpha": [1e-7, 2e-7], "seed": [0, 1],
                                      "solver.options.mu_init": [1e-2],
                                      "path.goal": [[1, 2, 3], [3, 2, 1]]}})
    assert cfg.sweep["path.goal"] == ((1, 2, 3), (3, 2, 1))
    assert cfg.to_dict()["sweep"]["path.goal"] == [[1, 2, 3], [3, 2, 1]]
    runs = [cfg.with_overrides({"path.goal": g, "sweep": {}}) for g in cfg.sweep["path.goal"]]
    assert [r.path.goal for r in runs] == [(1.0, 2.0, 3.0), (3.0, 2.0, 1.0)]


@pytest.mark.parametrize(("sweep", "fragment"), [
    ({"cost.alpa": [1]}, "sweep: unknown key 'cost.alpa'; valid keys in 'cost':"),
    ({"sovler.name": ["lm"]}, "sweep: unknown key 'sovler'"),
    ({"cost": [1]}, None),  # a whole section is a valid key
    ({"cost.alpha": []}, "sweep.cost.alpha: expected a non-empty list of values, got []"),
    ({"cost.alpha": 1e-7}, "sweep.cost.alpha: expected a non-empty list of values, got 1e-07"),
    ({"sweep": [{}]}, "sweep: cannot sweep 'sweep'"),
    ({"cost.alpha.x": [1]}, "sweep: invalid key 'cost.alpha.x'"),
    ([1], "sweep: expected a mapping"),
])
def test_sweep_validation(sweep: object, fragment: str | None) -> None:
    if fragment is None:
        config_from_dict({"sweep": sweep})
    else:
        assert error_of({"sweep": sweep}).startswith(fragment)


# ------------------------------------------------------------------------------------------
# Property: any valid cost section survives the round trip unchanged


@given(alpha=st.floats(1e-12, 1e6), q=st.floats(1, 5), offset=st.floats(0, 10),
       subset=st.none() | st.integers(1, 10_000),
       residual=st.sampled_from(["vector", "scalar"]))
def test_cost_round_trip(alpha: float, q: float, offset: float, subset: int | None,
                         residual: str) -> None:
    cfg = Config(cost=CostConfig(alpha=alpha, q=q, offset=offset, subset=subset,
                                 residual=residual))
    assert config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_scene_direct_construction_resolves_against_cwd(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    np.save(tmp_path / "p.npy", np.zeros((3, 3)))
    assert SceneConfig(kind="file", points="p.npy").points == str(tmp_path / "p.npy")
