"""Smoke test of the benchmark harness (``nlpplan bench``) on a tiny grid: the row schema,
the files, and that every method reaches the same cost. No timing is asserted."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

from nlpplan.app.bench import ROW_KEYS, run_bench

GRID = {"n_sweep": (30, 60), "m_sweep": (4, 5), "n_at": 30, "m_at": 5, "reps": 2,
        "rep_budget_s": 0.0, "time_limit_s": 20.0, "scipy_cap_s": 20.0, "compiled": False}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    return out, run_bench(quick=True, out_dir=out, grid=GRID, log=lambda msg: None)


def test_rows_have_the_schema_and_files_are_written(bench):
    out, result = bench
    saved = json.loads((out / "bench.json").read_text())
    assert set(saved) >= {"rows", "machine", "setup", "summary"}
    assert saved["rows"] == json.loads(json.dumps(saved["rows"]))
    assert (out / "bench.md").read_text().startswith("# nlpplan bench")
    assert (out / "scaling.png").stat().st_size > 0
    rows = saved["rows"]
    grid = {(30, 5), (60, 5), (30, 4)}
    assert {(r["N"], r["M"]) for r in rows} == grid
    names = {r["method"] for r in rows}
    must = ["paper-lm", "lm-exact/vm", "ipopt-lbfgs/vm", "sqp-gn/vm", "eval-cost/vm",
            "eval-cost+jac/paper-lm"]
    if importlib.util.find_spec("scipy") is not None:  # the extra nlpplan[bench]
        must.append("scipy-lsq")
    assert set(must) <= names, set(must) - names
    for r in rows:
        assert set(ROW_KEYS) <= set(r), r
        assert isinstance(r["method"], str) and r["N"] > 0 and r["M"] >= 3
        assert r["cold_s"] > 0 and r["build_s"] >= 0 and r["peak_rss_mb"] > 0
        assert math.isfinite(r["cost"]) and r["cost"] > 0
        if r["group"] == "solver":
            assert r["warm_s"] > 0 and r["iterations"] >= 0 and r["warm_iterations"] >= 0
            assert 1 <= r["reps"] <= GRID["reps"]
            assert 0 < r["cold_min_s"] <= r["cold_s"] and 0 < r["warm_min_s"] <= r["warm_s"]
        else:
            assert r["warm_s"] is None
    acc = saved["summary"]["acceptance"]
    assert acc["N"] == 30 and acc["M"] == 5 and acc["best"] in names
    assert {"speedup_vs_paper", "warm_speedup", "n_exponent", "exponents"} <= set(acc)


def test_every_method_reaches_the_same_cost(bench):
    _, result = bench
    for N, M in {(r["N"], r["M"]) for r in result["rows"]}:
        solved = [r for r in result["rows"]
                  if r["group"] == "solver" and (r["N"], r["M"]) == (N, M)]
        assert all(r["status"] in ("success", "acceptable") and not r["capped"] for r in solved)
        best = min(r["cost"] for r in solved)
        best_warm = min(r["warm_cost"] for r in solved)
        for r in solved:  # scipy stops at its own default tolerances
            assert r["cost"] == pytest.approx(best, rel=1e-6), r["method"]
            assert r["warm_cost"] == pytest.approx(best_warm, rel=1e-6), r["method"]
        evals = [r for r in result["rows"] if r["group"] == "eval" and (r["N"], r["M"]) == (N, M)]
        assert len(evals) >= 4
        for r in evals:  # every implementation evaluates the same cost at the straight path
            assert r["cost"] == pytest.approx(evals[0]["cost"], rel=1e-9), r["method"]


def test_default_output_is_a_new_run_folder_and_progress_counts_down(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "bench.md").write_text("the committed record\n")
    lines = []
    result = run_bench(quick=True, grid={**GRID, "n_sweep": (30,), "m_sweep": (5, 4)},
                       log=lines.append, method_filter=lambda m: m.name == "lm-exact/vm")
    out = Path(result["out_dir"])
    assert out.parent == Path("runs") and out.name.startswith("bench-")
    assert (out / "bench.json").is_file()
    assert (tmp_path / "benchmarks" / "bench.md").read_text() == "the committed record\n"
    points = [line for line in lines if line.startswith("grid point")]
    assert [p.split(":")[0] for p in points] == ["grid point 1/2", "grid point 2/2"]
    assert "s left" in points[1] and "compiles in about" in points[0]


def test_colmap_rows_name_the_visibility_model_and_backend(tmp_path):
    """The real-scene rows plan with the config's default visibility model (learned where
    the map's misses fit one) and say so, with the backend that ran (virtual machine here)."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from colmap_synth import wall_points, write_model

    from nlpplan.app.bench import colmap_rows, markdown
    from nlpplan.app.config import config_from_dict
    from nlpplan.app.scene import build_scene

    folder = tmp_path / "m"
    write_model(folder, [f"im{k:02d}.png" for k in range(8)], [1] * 8, X=wall_points(30),
                miss=0.35, spacing=0.6)
    scene = build_scene(config_from_dict({"camera": {"up": [0, -1, 0]},
                                          "scene": {"kind": "colmap", "path": str(folder)}}))
    assert scene.visibility is not None  # the misses fit a learned model
    rows, info = colmap_rows(folder, {"reps": 1, "compiled": False}, lambda msg: None)
    assert info["visibility"] == "learned" and info["backend"] == "vm"
    assert [r["method"] for r in rows] == ["lm-exact/vm", "lm-gn/vm", "sqp-gn/vm",
                                           "ipopt-gn/vm", "ipopt-exact/vm"]
    for r in rows:
        assert r["visibility"] == "learned" and r["backend"] == "vm", r
        assert math.isfinite(r["u_all"]) and r["u_all"] > 0
    assert rows[0]["u_all_vs_full"] == 1.0
    md = markdown({"rows": rows, "colmap": info, "summary": {"acceptance": {}},
                   "setup": {"quick": True}, "machine": {}})
    assert "visibility model learned, backend vm" in md
