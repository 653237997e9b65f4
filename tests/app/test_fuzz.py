"""Property-based tests (hypothesis): random valid scenes and configs never give NaN costs;
randomly mangled configs, YAML files and COLMAP models always end in a clean error (a
``ValueError`` with a message, exit code 2 from the CLI), never in a traceback."""

from __future__ import annotations

import contextlib
import copy
import io
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from test_colmap import TINY, write_model

from nlpplan.app.cli import main
from nlpplan.app.config import Config, ConfigError, config_from_dict, load_config
from nlpplan.app.options import planner_options
from nlpplan.app.scene import build_scene
from nlpplan.planner import Planner
from nlpplan.scenes.colmap import ColmapError, read_model

FAST = settings(max_examples=12, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

vec3 = st.tuples(*[st.floats(-3, 3, allow_nan=False)] * 3).map(list)


@st.composite
def obstacle(draw):
    kind = draw(st.sampled_from(["sphere", "box", "halfspace"]))
    common = {"margin": draw(st.floats(0.01, 1)), "weight": draw(st.floats(0.1, 10)),
              "hard": False}
    if kind == "sphere":
        return {"kind": kind, "center": draw(vec3), "radius": draw(st.floats(0.05, 2)),
                **common}
    if kind == "box":
        lo = draw(vec3)
        size = draw(st.tuples(*[st.floats(0.05, 2)] * 3))
        return {"kind": kind, "lower": lo, "upper": [a + s for a, s in zip(lo, size, strict=True)],
                **common}
    normal = draw(vec3)
    assume(np.linalg.norm(normal) > 1e-3)
    return {"kind": kind, "point": draw(vec3), "normal": normal, **common}


@st.composite
def valid_config(draw):
    kind = draw(st.sampled_from(["cloud", "random", "doorway"]))
    scene = {"kind": kind, "center": [draw(st.floats(-1, 1)), draw(st.floats(3, 6)),
                                      draw(st.floats(-1, 1))],
             "regularization": draw(st.sampled_from([0.0, 1e-6]))}
    if kind == "doorway":
        scene.update(rows=draw(st.integers(2, 4)), cols=draw(st.integers(2, 4)))
    else:
        scene.update(n_points=draw(st.integers(4, 25)),
                     extent=[draw(st.floats(0.2, 4)) for _ in range(3)])
    start = [draw(st.floats(-3, 3)), draw(st.floats(-1, 0.5)), draw(st.floats(-1, 1))]
    before = [start[0] + draw(st.floats(0.3, 2)), start[1], start[2]]
    return {
        "seed": draw(st.integers(0, 1000)),
        "camera": {"distortion": [draw(st.floats(-0.2, 0.2)), draw(st.floats(-0.05, 0.05))],
                   "sigma": draw(st.floats(0.2, 3))},
        "scene": scene,
        "path": {"history": [before, start], "goal": draw(vec3),
                 "waypoints": draw(st.integers(1, 3)),
                 "segment_samples": draw(st.integers(1, 5))},
        "cost": {"alpha": 10 ** draw(st.floats(-9, -3)), "q": draw(st.floats(1, 4)),
                 "offset": draw(st.floats(0, 1)), "beta": draw(st.floats(0, 10))},
        "visibility": {"sharpness": draw(st.floats(0.01, 2))},
        "obstacles": draw(st.lists(obstacle(), max_size=2)),
        # not compiled: every example is a new shape, and gcc would dominate the run time
        "solver": {"name": "lm", "max_iter": 3, "hessian": "gauss-newton", "compiled": False},
        "output": {"figures": False},
    }


@FAST
@given(data=valid_config(), rng_seed=st.integers(0, 2**31), special=st.integers(0, 3))
def test_valid_scenes_and_configs_never_give_nan_costs(data, rng_seed, special):
    try:
        cfg = config_from_dict(data)
        scene = build_scene(cfg)
    except ValueError:  # e.g. goal at the start, no point seen twice: a clean error
        assume(False)
    assume(np.linalg.norm(np.subtract(cfg.path.goal, cfg.path.start)) > 1e-3)
    planner = Planner(planner_options(cfg), scene.n_points)
    problem, _ = planner.problem_and_solver()
    c = scene.points.mean(0)
    d = planner.data(scene.points, scene.prior, scene.history[-1], cfg.path.goal, c)
    p = problem.pack(d)
    rng = np.random.default_rng(rng_seed)
    w = problem.straight_waypoints(d.start, d.goal)
    candidates = [w, w + rng.normal(0, 1.0, w.shape)]
    K = cfg.path.waypoints
    # degenerate waypoints: on the interest point, on the start, all coincident
    candidates.append(np.tile([c, d.start, d.goal, d.start][special], K))
    for wk in candidates:
        C, U, D, Phi = (float(v) for v in problem.cost(wk, p))
        assert all(math.isfinite(v) for v in (C, U, D, Phi)), (C, U, D, Phi)
        assert U > 0 and D >= 0 and Phi >= 0
        _, g = problem.gradient(wk, p)
        assert np.all(np.isfinite(np.asarray(g)))
        r, J = problem.residual_jac(wk, p)
        assert np.all(np.isfinite(np.asarray(r))) and np.all(np.isfinite(np.asarray(J)))
        # |r|^2 = C also at zero-length segments with an offset (the guarded 4-vector form)
        assert float(np.sum(np.asarray(r) ** 2)) == pytest.approx(C, rel=1e-6)
    sol = planner.plan(d)
    assert np.all(np.isfinite(sol.w)) and math.isfinite(sol.cost)


# ------------------------------------------------------------------------------------------
# Mangled configs

BASE = {
    "name": "fuzz", "seed": 0,
    "camera": {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480,
               "distortion": [0, 0], "sigma": 1.0, "up": [0, 0, 1]},
    "scene": {"kind": "cloud", "n_points": 12, "center": [0, 4, 0], "extent": [2, 1, 1]},
    "path": {"history": [[3, 0, 0], [2, 0, 0]], "goal": [-2, 0, 0], "waypoints": 2,
             "interest": "centroid"},
    "cost": {"alpha": 1e-6, "q": 2, "offset": 0, "beta": 1},
    "visibility": {"sharpness": 0.1},
    "obstacles": [{"kind": "sphere", "center": [0, 1, 0], "radius": 0.3, "margin": 0.1}],
    "bound": "tight",
    "solver": {"name": "lm", "max_iter": 3, "hessian": "gauss-newton", "compiled": False},
    "receding": {"enabled": False},
    "output": {"figures": False},
}


def _leaves(node, prefix=()):
    """Every key path of a nested dict/list, inner nodes included."""
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _leaves(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _leaves(v, prefix + (i,))
    return out


PATHS = _leaves(BASE)
junk = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 12),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
    st.lists(st.one_of(st.floats(-5, 5), st.text(max_size=2)), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(-2, 5), max_size=2),
    st.sampled_from(["centroid", "sphere", "box", "halfspace", "ipopt", "sqp", "colmap",
                     "file", "model", "paper", "1e-7", [0, 0, 0], [[0, 0, 0]], {}, []]),
)


@st.composite
def mangled(draw):
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 2))):
        path = draw(st.sampled_from(PATHS))
        node = data
        try:
            for key in path[:-1]:
                node = node[key]
            action = draw(st.sampled_from(["set", "set", "scale", "scale", "delete", "extra"]))
            value = node[path[-1]]
            if action == "scale" and isinstance(value, (int, float)) and not isinstance(
                    value, bool):
                # plausible numbers: often still valid, sometimes just out of range
                node[path[-1]] = value * draw(st.sampled_from([-1, 0, 0.5, 1.5, 3, 1e-3]))
            elif action in ("set", "scale"):
                node[path[-1]] = draw(junk)
            elif action == "delete":
                del node[path[-1]]
            elif isinstance(node, dict):
                node[draw(st.text(min_size=1, max_size=5))] = draw(junk)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mangle changed the structure above this path
    return data


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=mangled())
def test_mangled_configs_validate_or_fail_cleanly(data):
    try:
        cfg = config_from_dict(data)
    except ConfigError as err:
        text = str(err)
        assert text and "\n" not in text and "Traceback" not in text
        return
    assert isinstance(cfg, Config)
    hash(cfg)
    assert config_from_dict(cfg.to_dict()) == cfg


@settings(FAST, max_examples=60)
@given(data=mangled())
def test_mangled_configs_never_end_in_a_traceback(data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.yaml"
        path.write_text(yaml.safe_dump(data))
        out = Path(tmp) / "out"
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", str(path), "--out", str(out)])  # raising fails the test
        event(f"exit code {code}")
        assert code in (0, 2)
        if code == 2:
            lines = err.getvalue().strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("nlpplan: error: "), lines
        assert out.exists() == (code == 0)
        assert not [p for p in Path(tmp).iterdir() if p.name.startswith(".out")]


@settings(max_examples=200, deadline=None, derandomize=True)
@given(cut=st.integers(0, 10**6), length=st.integers(0, 8),
       insert=st.sampled_from(["", ":", "- ", "[", "{", "}", "\n", "  ", "'", "&a", "*a",
                               "!!python/object:os.system", "!!set", "1e-7", "? "]))
def test_mangled_yaml_text_fails_cleanly(cut, length, insert):
    text = yaml.safe_dump(BASE, sort_keys=False)
    i = cut % (len(text) + 1)
    text = text[:i] + insert + text[i + length:]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.yaml"
        path.write_text(text)
        try:
            load_config(path)
        except ConfigError as err:
            assert str(err)


# ------------------------------------------------------------------------------------------
# Mangled COLMAP models


@settings(max_examples=200, deadline=None, derandomize=True)
@given(file=st.sampled_from(sorted(TINY)), cut=st.integers(0, 10**6),
       length=st.integers(0, 6),
       insert=st.sampled_from(["", " ", "\n", "#", "x", "-1", "0", "9", "1e400", "nan",
                               " 5 1", " 3"]))
def test_mangled_colmap_models_fail_cleanly(file, cut, length, insert):
    text = TINY[file]
    i = cut % (len(text) + 1)
    files = {**TINY, file: text[:i] + insert + text[i + length:]}
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_model(Path(tmp) / "m", files)
        try:
            rec = read_model(folder)
        except ColmapError as err:
            assert str(err)
            return
        assert rec.n_points >= 1 and np.all(np.isfinite(rec.points))
        assert np.all(np.isfinite(rec.centres))


# ------------------------------------------------------------------------------------------
# Solver failures and interrupted runs


def _small_config(tmp: Path) -> Path:
    path = tmp / "c.yaml"
    path.write_text(yaml.safe_dump(BASE))
    return path


@pytest.mark.parametrize("failure", ["raise", "nan"])
def test_solver_failure_is_reported_with_a_finite_path(tmp_path, monkeypatch, failure):
    import json

    from nlpplan.solvers.lm import LMSolver

    original = LMSolver.solve

    def broken(self, data, w0, bound=math.inf, warm=None):
        if failure == "raise":
            raise RuntimeError("Error in Function::call for 'residual_jac'\nmore text")
        sol = original(self, data, w0, bound, warm)
        sol.w = np.full_like(sol.w, np.nan)
        return sol

    monkeypatch.setattr(LMSolver, "solve", broken)
    out = tmp_path / "out"
    assert main(["run", str(_small_config(tmp_path)), "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    opt, straight = result["optimized"], result["straight"]
    assert opt["status"] == {"raise": "failed", "nan": "nonfinite"}[failure]
    # said by the run's fallback (a raise) or by the guard (a non-finite path)
    assert ("initial path is reported" in opt["message"]
            or "the start path is returned" in opt["message"]), opt["message"]
    assert opt["path"] == straight["path"]  # the last finite path known
    assert all(math.isfinite(opt[k]) for k in ("uncertainty", "cost", "path_cost"))


def test_interrupted_run_leaves_no_half_result(tmp_path, monkeypatch):
    import nlpplan.app.plotting as plotting

    cfg = _small_config(tmp_path)
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    before = sorted(p.name for p in out.iterdir())
    assert out.stat().st_mode & 0o055  # readable like any folder, not mkdtemp's 0700

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(plotting, "write_run_figures", interrupt)
    data = {**BASE, "output": {"figures": True}}
    cfg.write_text(yaml.safe_dump(data))
    assert main(["run", str(cfg), "--out", str(out)]) == 130
    assert sorted(p.name for p in out.iterdir()) == before  # the old result, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.yaml", "out"]
