"""Core errors name their own arguments (message and ``key``); the app's one table
(``nlpplan.app.config.keys``) says which config key that is, and the CLI, the run and the
config's checks speak in config keys."""

from __future__ import annotations

import dataclasses
import pickle
import re
from pathlib import Path

import pytest

from nlpplan.app.config.keys import YAML_KEYS, yaml_error, yaml_message
from nlpplan.app.config.schema import _check_dotted
from nlpplan.errors import ConfigError, SessionError, SolverError
from nlpplan.loop.buckets import bucket_size
from nlpplan.loop.session import SessionOptions
from nlpplan.loop.session_map import PointMap
from nlpplan.model import criteria
from nlpplan.model.camera import Intrinsics
from nlpplan.planner import (
    CostOptions,
    OrientationOptions,
    PlannerOptions,
    PoseOptions,
    VisibilityOptions,
)
from nlpplan.problem import ProblemShape
from nlpplan.problem.base import ProblemData
from nlpplan.problem.terms.estimated_poses import POSE_SCALARS
from nlpplan.solvers import SolverOptions, make_solver

ROOT = Path(__file__).resolve().parents[2]
INTR = Intrinsics(520.0, 480.0, 310.0, 250.0, 640.0, 480.0)
CLASSES = {c.__name__: c for c in (ProblemShape, ProblemData, CostOptions, VisibilityOptions,
                                    PoseOptions, OrientationOptions, PlannerOptions,
                                    SolverOptions, SessionOptions)}
# core names that are function arguments, not dataclass fields (and where they are)
ARGUMENTS = {"criterion": criteria.check_criterion, "criterion_p": criteria.criterion_name,
             "sigma": None, "regularization": None}


@pytest.mark.parametrize("core, yaml", sorted(YAML_KEYS.items()))
def test_every_entry_maps_a_real_argument_to_a_real_config_key(core, yaml):
    _check_dotted(re.sub(r"\[\d\]$", "", yaml))  # raises for a key the config does not have
    cls, _, name = core.rpartition(".")
    if cls == "PointMap":
        assert name in PointMap.__init__.__code__.co_varnames
    elif cls:
        assert name in {f.name for f in dataclasses.fields(CLASSES[cls])}, core
    elif core in POSE_SCALARS:
        pass  # MarginalProblemData's fields (estimated_poses.POSE_SCALARS)
    else:
        assert core in ARGUMENTS, core


@pytest.mark.parametrize("make, key, core_text, yaml_text", [
    (lambda: ProblemShape(5, 0, INTR), "ProblemShape.n_free",
     "ProblemShape.n_free must be >= 1, got 0", "path.waypoints must be >= 1, got 0"),
    (lambda: ProblemShape(5, 2, INTR, residual_form="cubic"), "ProblemShape.residual_form",
     "ProblemShape.residual_form must be one of", "cost.residual must be one of"),
    (lambda: ProblemShape(5, 2, INTR, edge_inset=-1.0), "ProblemShape.edge_inset",
     "ProblemShape.edge_inset must be >= 0", "visibility.inset must be >= 0"),
    (lambda: VisibilityOptions(sharpness=-1.0), "VisibilityOptions.sharpness",
     "VisibilityOptions.sharpness must be > 0", "visibility.sharpness must be > 0"),
    (lambda: PoseOptions(mode="guessed"), "PoseOptions.mode",
     "PoseOptions.mode must be one of", "cost.poses must be one of"),
    (lambda: PoseOptions(prior_sigma=(0.0, 1.0)), "PoseOptions.prior_sigma",
     "PoseOptions.prior_sigma must be two", "cost.pose_prior_sigma must be two"),
    (lambda: CostOptions(criterion="e-opt"), "criterion",
     "criterion must be one of", "cost.criterion must be one of"),
    (lambda: criteria.criterion_name("phi-p", 0), "criterion_p",
     "(criterion_p) must be an integer", "(cost.criterion_p) must be an integer"),
    (lambda: SolverOptions(max_iter=0), "SolverOptions.max_iter",
     "SolverOptions.max_iter: expected an integer", "solver.max_iter: expected an integer"),
    (lambda: bucket_size(1, 0), "SessionOptions.bucket_base",
     "(SessionOptions.bucket_base) must be", "(session.bucket_base) must be"),
])
def test_a_core_error_names_its_argument_and_the_app_the_config_key(make, key, core_text,
                                                                    yaml_text):
    with pytest.raises((ConfigError, SolverError, SessionError)) as info:
        make()
    err = info.value
    assert key in err.keys and core_text in str(err)
    assert not re.search(r"\b(cost|path|camera|visibility|solver|session)\.[a-z]", str(err))
    out = yaml_error(err)
    assert type(out) is type(err) and yaml_text in str(out)
    assert YAML_KEYS[key] in out.keys


def test_the_bound_check_names_both_options_and_translates_both():
    with pytest.raises(ConfigError) as info:
        PlannerOptions(INTR, criterion="d-opt")
    assert set(info.value.keys) == {"PlannerOptions.bound", "CostOptions.criterion"}
    text = str(yaml_error(info.value))
    assert "bound tight needs" in text and "cost.criterion 'd-opt' has none" in text
    assert "Options" not in text


def test_backend_options_carry_the_options_key():
    from nlpplan.problem import ViewPathProblem

    problem = ViewPathProblem(ProblemShape(6, 1, INTR, edge_inset=0.0))
    with pytest.raises(SolverError) as info:
        make_solver("ipopt", problem, SolverOptions(options={"foo": 1}))
    assert info.value.key == "SolverOptions.options"
    assert str(info.value).startswith("SolverOptions.options.foo: unknown CasADi ipopt")
    assert str(yaml_error(info.value)).startswith("solver.options.foo: unknown CasADi ipopt")


def test_only_the_named_keys_are_replaced_and_words_stay():
    text = "criterion must be one of (...); the criterion's p (criterion_p) is 0"
    assert yaml_message(text, ("criterion",)) == (
        "cost.criterion must be one of (...); the criterion's p (criterion_p) is 0")
    assert yaml_message("SolverOptions.options.ipopt.tol: bad", ("SolverOptions.options",)) \
        == "solver.options.ipopt.tol: bad"
    err = ConfigError("no key here")
    assert yaml_error(err) is err


def test_the_key_survives_pickling():  # the sweep's workers send errors back
    err = pickle.loads(pickle.dumps(ConfigError("ProblemShape.n_free must be >= 1",
                                                key="ProblemShape.n_free")))
    assert type(err) is ConfigError and err.key == "ProblemShape.n_free"
    assert str(yaml_error(err)) == "path.waypoints must be >= 1"


def test_the_cli_and_the_run_report_config_keys(tmp_path, capsys):
    from nlpplan.app.cli import main
    from nlpplan.app.config import load_config
    from nlpplan.app.runs import run_one

    sets = ["receding.enabled=false", "scene.n_points=20", "solver.compiled=false",
            "solver.name=lm", "solver.options={damping: strong}"]
    argv = ["run", str(ROOT / "configs/pointcloud.yaml"), "--out", str(tmp_path / "o"),
            "--quiet"]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "solver.options.damping must be one of" in err[0], err
    assert "SolverOptions" not in err[0]
    result = run_one(load_config(ROOT / "configs/pointcloud.yaml", sets))
    assert result["error"].startswith("SolverError: solver.options.damping must be one of")
