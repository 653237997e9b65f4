"""Sweeps: the grid, failures recorded, the Table 1 output, and the same numbers on every
backend (in process, a local process pool, a local Dask cluster)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.experiment import json_safe, run_sweep
from nlpplan.app.sweep import Progress, receding_table, run_grid, sweep_grid, table_markdown

ROOT = Path(__file__).resolve().parents[2]
# Two path weights, and an interest point behind the history cameras that sees nothing: a
# run that fails while building its scene.
SWEEP = ["scene.n_points=30", "path.waypoints=2", "receding.trials=2", "output.figures=false",
         "sweep.cost.alpha=[1.0e-7, 2.0e-8]", "sweep.path.interest=[centroid, [0, -100, 0]]"]


def config(*extra):
    return load_config(ROOT / "configs/pointcloud.yaml", [*SWEEP, *extra])


def without_timings(obj):
    """Everything but wall-clock times, which differ from run to run, as plain JSON data."""

    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if "time" not in k}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    return strip(json_safe(obj))


@pytest.fixture(scope="module")
def sequential():
    return run_sweep(config(), workers=1, progress=False)


def test_grid_is_every_combination_in_key_order():
    grid = sweep_grid({"a.x": (1, 2), "b.y": ("u", "v", "w")})
    assert grid[:2] == [{"a.x": 1, "b.y": "u"}, {"a.x": 1, "b.y": "v"}] and len(grid) == 6


def test_failed_run_is_recorded_and_the_sweep_goes_on(sequential):
    runs = sequential["sweep"]
    assert len(runs) == 4 and sequential["failed"] == 2
    for run in runs:
        failed = run["overrides"]["path.interest"] != "centroid"
        assert ("error" in run["result"]) == failed
        if failed:
            assert run["result"]["error"].startswith("SceneError: scene: no point")
        else:
            assert "receding" in run["result"]


def test_table_rows_hold_the_table_1_quantities(sequential):
    rows = sequential["table"]
    assert [r["alpha"] for r in rows] == [1e-7, 1e-7, 2e-8, 2e-8]
    ok = [r for r in rows if "error" not in r]
    assert len(ok) == 2
    for row in ok:
        for mode in ("optimized", "straight"):
            entry = row[mode]
            for q in ("relative_error", "reconstruction_error"):
                lo, hi = entry[f"{q}_ci95"]
                assert lo <= entry[q] <= hi
        assert row["optimized"]["relative_error"] < row["straight"]["relative_error"]
        assert row["ratio"]["relative_error"] == pytest.approx(
            row["optimized"]["relative_error"] / row["straight"]["relative_error"])
    # the straight path does not depend on alpha: same noise, same numbers
    assert ok[0]["straight"] == ok[1]["straight"]
    # smaller alpha, larger detour, smaller relative error
    assert ok[1]["optimized"]["relative_error"] < ok[0]["optimized"]["relative_error"]
    text = table_markdown(rows, "# t")
    assert text.count("\n| ") == 5 and "failed: SceneError" in text


def test_process_pool_gives_the_same_numbers(sequential):
    pooled = run_sweep(config(), workers=2, progress=False)
    assert without_timings(pooled) == without_timings(sequential)


def test_local_dask_cluster_gives_the_same_numbers(sequential):
    pytest.importorskip("distributed", reason="dask[distributed] (extra nlpplan[dask]) is not "
                                              "installed")
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, protocol="tcp") as cluster:
        remote = run_sweep(config(), dask=cluster.scheduler_address, progress=False)
    assert without_timings(remote) == without_timings(sequential)


def test_cli_sweep_writes_table_and_figure(tmp_path, capsys):
    out = tmp_path / "t"
    args = ["run", str(ROOT / "configs/table1.yaml"), "--out", str(out), "--workers", "2",
            "--progress", "--set", "scene.n_points=30", "--set", "path.waypoints=2",
            "--set", "receding.trials=2", "--set", "sweep.cost.alpha=[1.0e-7, 2.0e-8]"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "2/2 runs" in captured.err  # the progress bar
    result = json.loads((out / "result.json").read_text())
    rows = result["table"]
    assert [r["alpha"] for r in rows] == [1e-7, 2e-8]
    assert set(rows[0]) >= {"alpha", "optimized", "straight"}
    assert set(rows[0]["optimized"]) >= {"relative_error", "reconstruction_error",
                                         "relative_error_ci95", "reconstruction_error_ci95"}
    assert (out / "table1.md").read_text().startswith("# table1")
    assert (out / "paths.png").stat().st_size > 10_000
    assert "| 1e-07 |" in captured.out


def test_progress_bar_counts_runs_and_failures():
    stream = io.StringIO()
    bar = Progress(3, stream=stream)
    for failed in (False, True, False):
        bar.update(failed)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 3 and "3/3 runs, 1 failed" in lines[-1]


def test_bad_backend_arguments_are_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="workers"):
        run_grid(config(), workers=0)
    code = main(["run", str(ROOT / "configs/table1.yaml"), "--out", str(tmp_path / "o"),
                 "--workers", "0"])
    assert code == 2 and "--workers" in capsys.readouterr().err
    assert receding_table([{"overrides": {"cost.alpha": 1e-7}, "result": {"error": "x"}}]) == [
        {"alpha": 1e-7, "overrides": {"cost.alpha": 1e-7}, "error": "x"}]
