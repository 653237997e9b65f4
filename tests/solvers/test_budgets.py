"""Budgets checked before anything allocates (sweep grids, session buckets) and the
messages of settings whose numbers would overflow (the pose prior)."""

from __future__ import annotations

import math
import tracemalloc
from pathlib import Path

import pytest

from nlpplan.app.cli import main
from nlpplan.app.sweep import MAX_GRID_POINTS, grid_size, sweep_grid
from nlpplan.errors import ConfigError, SessionError
from nlpplan.loop.buckets import GROWTH_RANGE, MAX_CAPACITY, bucket_size
from nlpplan.loop.session import SessionOptions

ROOT = Path(__file__).resolve().parents[2]


def test_a_billion_point_sweep_is_refused_before_anything_is_built(tmp_path, capsys):
    keys = ["cost.alpha", "cost.q", "cost.beta", "camera.sigma", "path.waypoints",
            "visibility.sharpness", "seed", "solver.max_iter", "solver.tol", "cost.offset"]
    sweep = "\n".join(f"  {k}: [{', '.join(str(v) for v in range(1, 9))}]" for k in keys)
    cfg = tmp_path / "bomb.yaml"
    cfg.write_text((ROOT / "configs/pointcloud.yaml").read_text() + "\nsweep:\n" + sweep + "\n")
    assert cfg.stat().st_size < 4000
    tracemalloc.start()
    code = main(["run", str(cfg), "--out", str(tmp_path / "r")])
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    err = capsys.readouterr().err
    assert code == 2
    sizes = " x ".join(f"8 ({k})" for k in keys)
    assert err.strip() == (f"nlpplan: error: sweep: {8**10:.3g} grid points ({sizes}) is more "
                           f"than the {MAX_GRID_POINTS} one sweep may have; split it into "
                           "several sweeps or give fewer values")
    assert peak < 200e6  # nothing of the 10^9-point grid was built
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bomb.yaml"]


def test_the_grid_limit_is_inclusive():
    sweep = {"a": tuple(range(MAX_GRID_POINTS // 10)), "b": tuple(range(10))}
    assert grid_size(sweep) == MAX_GRID_POINTS
    assert len(sweep_grid({"a": (1, 2), "b": (3, 4, 5)})) == 6
    with pytest.raises(ConfigError, match="is more than the 100000"):
        sweep_grid({**sweep, "c": (1, 2)})


def _reference_bucket(n: int, base: int, growth: float) -> int:
    """The definition: the smallest ceil(base growth^k) >= n, k = 0, 1, ..."""
    k = 0
    while math.ceil(base * growth ** k) < n:
        k += 1
    return math.ceil(base * growth ** k)


@pytest.mark.parametrize("base,growth", [(256, 2.0), (100, 1.5), (1, 1.1), (7, 16.0),
                                         (1000, 1.25)])
def test_bucket_sizes_match_the_definition(base, growth):
    for n in [1, base, base + 1, 3 * base, 10**4 + 7, 123457, MAX_CAPACITY // 3]:
        ref = _reference_bucket(n, base, growth)
        assert bucket_size(n, base, growth) == min(ref, MAX_CAPACITY), (n, base, growth)


@pytest.mark.parametrize("field,value,message", [
    ("bucket_growth", 1 + 1e-15, r"SessionOptions.bucket_growth\) must be a number in \[1.1, 16\]"),
    ("bucket_growth", float("inf"), r"bucket_growth\) must be a number in \[1.1, 16\]"),
    ("bucket_growth", 1e6, r"bucket_growth\) must be a number in \[1.1, 16\]"),
    ("bucket_base", 2**40,
     rf"SessionOptions.bucket_base\) must be an integer in \[1, {MAX_CAPACITY}\]"),
    ("bucket_base", 0, r"bucket_base\) must be an integer in \[1, "),
    ("bucket_base", 2.5, r"bucket_base\) must be an integer in \[1, "),
])
def test_session_bucket_settings_are_checked_before_allocating(field, value, message):
    with pytest.raises(SessionError, match=message):
        SessionOptions(goal=(1.0, 0.0, 0.0), **{field: value})
    assert GROWTH_RANGE == (1.1, 16.0)


def test_a_map_beyond_the_largest_bucket_is_refused():
    with pytest.raises(SessionError, match=f"the map has {MAX_CAPACITY + 1} points, more than "
                                           f"the largest bucket"):
        bucket_size(MAX_CAPACITY + 1)


def test_a_tiny_pose_prior_sigma_names_its_key(tmp_path, capsys):
    code = main(["run", str(ROOT / "configs/localization.yaml"), "--out", str(tmp_path / "r"),
                 "--set", "cost.pose_prior_sigma=[1e-100, 0.2]"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip() == ("nlpplan: error: cost.pose_prior_sigma: expected two numbers from "
                           "1e-08 to 1e+08 [rad, scene units] (the pose information scales "
                           "with sigma^-2; beyond these it overflows), got [1e-100, 0.2]")
    assert not (tmp_path / "r").exists()
