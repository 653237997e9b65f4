"""The command line under hostile input: output folders it must not destroy, YAML alias
bombs, broken point files, failed or non-finite results (exit 3), out-of-range values,
progress on stderr, and SIGINT / SIGTERM at random moments (exit 130 / 143)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_guards import laughs, run_with_timeout

from nlpplan.app import interrupts
from nlpplan.app.cli import main
from nlpplan.app.config import load_config
from nlpplan.app.output import MARKER, atomic_dir, atomic_files
from nlpplan.app.progress import Reporter
from nlpplan.errors import CompileError, ConfigError, OutputError, SceneError
from nlpplan.scenes.files import load_point_arrays

ROOT = Path(__file__).resolve().parents[2]
POINTCLOUD = str(ROOT / "configs/pointcloud.yaml")
FAST = ["--set", "scene.n_points=40", "--set", "path.waypoints=2",
        "--set", "output.figures=false", "--quiet"]


def cli(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def hidden(folder: Path) -> list[str]:
    """Temporaries an interrupted or failed write could leave (``.X.tmp-*``, ``.X.old-*``)."""
    return [p.name for p in folder.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


# --------------------------------------------------------------------------------------------
# Item 2: outputs never destroy what nlpplan did not write


def test_unrelated_folder_and_file_are_refused(tmp_path, capsys):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "thesis.tex").write_text("precious")
    code, _, err = cli(["run", POINTCLOUD, "--out", str(victim), *FAST], capsys)
    assert code == 2 and "did not write" in err and "--force" in err
    assert err.count("\n") == 1
    assert (victim / "thesis.tex").read_text() == "precious"
    target = tmp_path / "notes.txt"
    target.write_text("keep")
    for extra in ([], ["--force"]):
        code, _, err = cli(["run", POINTCLOUD, "--out", str(target), *FAST, *extra], capsys)
        assert code == 2 and "is a file" in err
        assert target.read_text() == "keep"
    code, _, err = cli(["run", POINTCLOUD, "--out", "", *FAST], capsys)
    assert code == 2 and "empty path" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "victim"]


def test_previous_output_is_replaced_and_force_replaces_a_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)[0] == 0
    marker = (out / MARKER).read_text()
    assert marker.startswith("nlpplan ") and "kind: run" in marker
    (out / "stale.txt").write_text("from the first run")
    # a folder nlpplan wrote is replaced as a whole
    assert cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)[0] == 0
    assert not (out / "stale.txt").exists() and (out / "result.json").is_file()
    other = tmp_path / "other"
    other.mkdir()
    (other / "x").write_text("x")
    assert cli(["run", POINTCLOUD, "--out", str(other), *FAST, "--force"], capsys)[0] == 0
    assert not (other / "x").exists() and (other / MARKER).is_file()
    assert hidden(tmp_path) == []


@pytest.mark.parametrize("name", ["../../victim", "/tmp/abs", ".", "..", "a/b", "a\\b",
                                  "tab\there", "\udcff"])
def test_name_must_be_a_plain_printable_name(name):
    with pytest.raises(ConfigError, match=r"^name: expected a non-empty plain name"):
        load_config(POINTCLOUD, [f"name={json.dumps(name)}"])


def test_failed_run_leaves_no_parent_folders_or_temporaries(tmp_path, capsys):
    empty = tmp_path / "points.npy"
    empty.write_bytes(b"")
    out = tmp_path / "new" / "deep" / "D"
    code, _, err = cli(["run", POINTCLOUD, "--out", str(out), "--set", "scene.kind=file",
                        "--set", f"scene.points={empty}", *FAST], capsys)
    assert code == 2 and str(empty) in err and "empty (0 bytes)" in err
    assert err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["points.npy"]


def test_interrupt_inside_atomic_dir_keeps_the_previous_folder(tmp_path):
    out = tmp_path / "a" / "b"
    with atomic_dir(out) as tmp:
        (tmp / "v").write_text("1")
    for exc in (KeyboardInterrupt, interrupts.Terminated):
        with pytest.raises(exc), atomic_dir(out) as tmp:
            (tmp / "v").write_text("2")
            raise exc()
        assert (out / "v").read_text() == "1" and hidden(out.parent) == []
    with pytest.raises(KeyboardInterrupt), atomic_dir(tmp_path / "x" / "y" / "z"):
        raise KeyboardInterrupt
    assert not (tmp_path / "x").exists()


def test_atomic_files_keep_other_files(tmp_path):
    folder = tmp_path / "benchmarks"
    folder.mkdir()
    (folder / "README.md").write_text("mine")
    with pytest.raises(OutputError, match="did not write"), atomic_files(folder):
        pass
    with atomic_files(folder, force=True) as tmp:
        (tmp / "bench.json").write_text("{}")
    assert (folder / "README.md").read_text() == "mine"
    assert (folder / "bench.json").read_text() == "{}" and (folder / MARKER).is_file()
    with pytest.raises(KeyboardInterrupt), atomic_files(folder) as tmp:  # marked now
        (tmp / "bench.json").write_text("half")
        raise KeyboardInterrupt
    assert (folder / "bench.json").read_text() == "{}"
    assert sorted(p.name for p in folder.iterdir()) == [MARKER, "README.md", "bench.json"]
    with pytest.raises(interrupts.Terminated), atomic_files(tmp_path / "n" / "b"):
        raise interrupts.Terminated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["benchmarks"]


# --------------------------------------------------------------------------------------------
# Item 4: YAML alias bombs


def test_alias_bomb_in_config_file_is_refused_fast(tmp_path):
    bomb = laughs().replace("\n", "\n  ")  # nested under solver.options
    path = tmp_path / "bomb.yaml"
    path.write_text("solver:\n  options:\n  " + bomb)
    assert len(path.read_bytes()) < 600
    t0 = time.perf_counter()
    box = run_with_timeout(lambda: load_config(path), 5.0)
    assert time.perf_counter() - t0 < 1.0  # a guard: the bomb itself takes minutes
    assert isinstance(box.get("error"), ConfigError)
    assert "expands to more than" in str(box["error"]) and str(path) in str(box["error"])


def test_alias_bomb_in_set_is_refused_fast(tmp_path, capsys):
    # the same bomb as one YAML flow mapping, the value of --set
    levels = [f"a: &a [{', '.join(['lol'] * 9)}]"]
    for prev, name in zip("abcdefgh", "bcdefghi", strict=True):
        levels.append(f"{name}: &{name} [{', '.join(['*' + prev] * 9)}]")
    value = "{" + ", ".join(levels) + "}"
    box = run_with_timeout(lambda: main(["run", POINTCLOUD, "--out", str(tmp_path / "o"),
                                         "--set", f"solver.options={value}", "--quiet"]),
                           5.0)
    err = capsys.readouterr().err
    assert box.get("value") == 2 and "--set solver.options" in err and "expands" in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------
# Item 5: point files


def _point_files(folder: Path) -> dict[str, tuple[Path, str]]:
    pts = np.random.default_rng(3).normal(size=(12, 3))
    np.save(folder / "good.npy", pts)
    raw = (folder / "good.npy").read_bytes()
    np.savez(folder / "good.npz", points=pts)
    rawz = (folder / "good.npz").read_bytes()
    files = {
        "empty.npy": (b"", "empty (0 bytes)"),
        "short.npy": (raw[: len(raw) - 40], "truncated"),
        "header.npy": (raw[:40], "truncated"),
        "junk.npy": (b"not numpy at all", "not a numpy array file"),
        "short.npz": (rawz[: len(rawz) // 2], "truncated"),
        "bad.csv": (b"1,2,3\n4,5\n", "line 2: expected 3 comma-separated numbers"),
        "head.csv": (b"x,y,z\n1,2,3\n", "line 1"),
        "latin.csv": (b"\xff\xfe1,2,3\n", "not a UTF-8 text file"),
    }
    out = {}
    for name, (data, message) in files.items():
        (folder / name).write_bytes(data)
        out[name] = (folder / name, message)
    np.save(folder / "objects.npy", np.array([1, "a", None], dtype=object), allow_pickle=True)
    out["objects.npy"] = (folder / "objects.npy", "Python objects")
    np.save(folder / "complex.npy", pts + 1e-3j)
    out["complex.npy"] = (folder / "complex.npy", "complex numbers")
    np.savez(folder / "complex.npz", points=pts, prior=np.ones((12, 6)) * (1 + 1j))
    out["complex.npz"] = (folder / "complex.npz", "'prior' holds complex numbers")
    return out


def test_point_file_errors_name_the_file_and_the_fault(tmp_path):
    for name, (path, message) in _point_files(tmp_path).items():
        with pytest.raises(SceneError) as info:
            load_point_arrays(path)
        text = str(info.value)
        assert str(path) in text and message in text, (name, text)
        for leak in ("usecols", "allow_pickle", "Failed to read all data"):
            assert leak not in text, (name, text)
    assert np.array_equal(load_point_arrays(tmp_path / "good.npz")["points"],
                          np.load(tmp_path / "good.npy"))


def test_broken_point_file_through_the_cli_is_one_line(tmp_path, capsys):
    files = _point_files(tmp_path)
    path, message = files["short.npz"]
    code, _, err = cli(["run", POINTCLOUD, "--out", str(tmp_path / "o"), "--set",
                        "scene.kind=file", "--set", f"scene.points={path}", *FAST], capsys)
    assert code == 2 and err.startswith("nlpplan: error: scene.points:")
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


# --------------------------------------------------------------------------------------------
# Items 6 and 8: exit status of failed results, messages of out-of-range values


def test_all_sweep_points_failed_exits_3_and_writes_the_folder(tmp_path, capsys):
    out = tmp_path / "s"
    # an interest point behind the history cameras sees nothing: every point fails
    code, _, err = cli(["run", POINTCLOUD, "--out", str(out), *FAST,
                        "--set", "sweep.path.interest=[[0, -100, 0], [0, -200, 0]]"], capsys)
    assert code == 3 and err.startswith("nlpplan: failed: all 2 sweep points failed")
    result = json.loads((out / "result.json").read_text())
    assert result["failed"] == 2 and all("error" in r["result"] for r in result["sweep"])


def test_non_finite_result_exits_3_naming_the_quantity(tmp_path, capsys):
    out = tmp_path / "q"
    goal = [-60.0, 0.0, 0.0]
    code, _, err = cli(["run", str(ROOT / "configs/doorway.yaml"), "--out", str(out),
                        "--set", "cost.q=300", "--set", f"path.goal={goal}",
                        "--set", "receding.enabled=false", "--set", "output.figures=false",
                        "--set", "path.waypoints=2", "--quiet"], capsys)
    result = json.loads((out / "result.json").read_text())
    # independent: the straight path's D = sum of segment lengths^q overflows a double
    path = np.array(result["straight"]["path"])
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert np.log10(seg).max() * 300 > 308.3
    # CasADi's own WARNING lines on NaN are silenced on the solver side (another item)
    ours = [line for line in err.splitlines() if not line.startswith("CasADi - ")]
    assert code == 3 and len(ours) == 1 and "path_cost is not finite" in ours[0]
    assert result["straight"]["path_cost"] is None
    assert "RuntimeWarning" not in err


@pytest.mark.parametrize("override, message", [
    ("camera.sigma=1e-300", "camera.sigma: expected a number from 1e-06 to 1e+06 (pixels"),
    ("camera.sigma=1e7", "camera.sigma: expected a number from 1e-06 to 1e+06 (pixels"),
    ("path.goal=[1e200, 0, 0]", "path.goal: expected 3 finite numbers with |x| <= 1e+12"),
    ("path.history=[[0, 1e13, 0]]", "path.history[0]: expected 3 finite numbers"),
    ("path.interest=[0, 0, -1e300]", "path.interest: expected 3 finite numbers with |x|"),
])
def test_out_of_range_values_are_named(override, message):
    with pytest.raises(ConfigError) as info:
        load_config(POINTCLOUD, [override])
    assert str(info.value).startswith(message)


def test_sigma_at_the_range_ends_gives_a_finite_prior():
    from nlpplan.app.scene import build_scene

    for sigma in (1e-6, 1e6):
        cfg = load_config(POINTCLOUD, [f"camera.sigma={sigma}", "scene.n_points=40",
                                       "scene.regularization=1e-9"])
        prior = build_scene(cfg).prior
        assert np.all(np.isfinite(prior))


# --------------------------------------------------------------------------------------------
# Item 3 (in process): an interrupt that a library turned into another error


def test_swallowed_interrupt_in_a_sweep_is_not_a_failed_point(tmp_path, capsys, monkeypatch):
    import nlpplan.app.sweep as sweep

    calls = []

    def interrupted_run(cfg):
        calls.append(cfg)
        interrupts._pending.append(signal.SIGINT)  # what the SIGINT handler records
        raise TypeError("Implicit conversion of the interrupted solve")  # what CasADi raised

    monkeypatch.setattr(sweep, "run_one", interrupted_run)
    out = tmp_path / "s"
    code, _, err = cli(["run", POINTCLOUD, "--out", str(out), *FAST,
                        "--set", "sweep.cost.alpha=[1.0e-7, 2.0e-7, 3.0e-7]"], capsys)
    assert code == 130 and "interrupted" in err and len(calls) == 1
    assert not out.exists() and hidden(tmp_path) == []


def test_terminated_run_exits_143_and_keeps_the_previous_folder(tmp_path, capsys,
                                                                 monkeypatch):
    import nlpplan.app.experiment as experiment

    out = tmp_path / "r"
    assert cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)[0] == 0
    before = (out / "result.json").read_bytes()

    def terminated(*args, **kwargs):
        raise interrupts.Terminated()

    monkeypatch.setattr(experiment, "plan_scene", terminated)
    code, _, err = cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)
    assert code == 143 and "terminated" in err
    assert (out / "result.json").read_bytes() == before and hidden(tmp_path) == []


# --------------------------------------------------------------------------------------------
# Item 9: progress


class _Tty:
    def __init__(self, tty: bool):
        self.tty, self.text = tty, ""

    def isatty(self):
        return self.tty

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_reporter_follows_the_terminal_unless_forced():
    for tty, forced, shown in ((True, None, True), (False, None, False),
                               (False, True, True), (True, False, False)):
        stream = _Tty(tty)
        Reporter(forced, stream).note("solving")
        assert ("nlpplan: solving" in stream.text) == shown


def test_progress_and_quiet_flags(tmp_path, capsys):
    code, _, err = cli(["run", POINTCLOUD, "--out", str(tmp_path / "a"),
                        *FAST[:-1], "--progress"], capsys)
    assert code == 0 and "nlpplan: building the problem" in err and "nlpplan: solved" in err
    code, _, err = cli(["run", POINTCLOUD, "--out", str(tmp_path / "b"), *FAST], capsys)
    assert code == 0 and err == ""


def test_building_line_names_the_backend_it_compiles():
    """The progress line's compile estimate is that of the backend the planner will build:
    none in the virtual machine, the point kernels' (once per K) where they apply."""
    from nlpplan.app.options import planner_options
    from nlpplan.app.progress import compile_estimate_s
    from nlpplan.app.runs import _building_line, run_planner
    from nlpplan.codegen import build

    lines = {}
    for compiled in ("false", "null"):
        cfg = load_config(POINTCLOUD, [f"solver.compiled={compiled}"])
        planner, _ = run_planner(planner_options(cfg), 10)
        lines[compiled] = _building_line(cfg, planner, 10)
    assert "compiles" not in lines["false"]
    if build.find_compiler() is not None:
        K = load_config(POINTCLOUD).path.waypoints
        assert "point kernels" in lines["null"]
        assert f"about {compile_estimate_s(K, 'known', 'kernels'):.0f} s" in lines["null"]
    assert compile_estimate_s(20, "known", "kernels") > 4 * compile_estimate_s(20)


# --------------------------------------------------------------------------------------------
# Item 3 (subprocess): real signals at random moments


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (from /proc)."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            parents.setdefault(ppid, []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _signal_run(args, out: Path, sig: int, delay: float, env) -> tuple[int, set[int]]:
    proc = subprocess.Popen([sys.executable, "-m", "nlpplan", "run", *args, "--out", str(out)],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    time.sleep(delay)
    kids = _children(proc.pid)
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)  # a hang guard, not a timing
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    deadline = time.monotonic() + 20
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert b"Traceback" not in err, err.decode()
    return proc.returncode, {k for k in kids if _alive(k)}


@pytest.fixture(scope="module")
def env():
    return {**os.environ, "PYTHONPATH": str(ROOT)}


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_a_run(tmp_path, sig, env):
    rng = random.Random(15 + sig)
    clean = None
    for i, delay in enumerate(sorted(rng.uniform(0.5, 4.0) for _ in range(6))):
        out = tmp_path / f"D{i}"
        code, _ = _signal_run(["configs/doorway.yaml", "--set", "output.figures=false"], out,
                              sig, delay, env)
        assert hidden(tmp_path) == []
        if code == 0:  # finished first: its numbers must be a clean run's
            if clean is None:
                clean = tmp_path / "clean"
                subprocess.run([sys.executable, "-m", "nlpplan", "run", "configs/doorway.yaml",
                                "--set", "output.figures=false", "--out", str(clean), "--quiet"],
                               cwd=ROOT, env=env, check=True, timeout=600)
            got = json.loads((out / "result.json").read_text())
            ref = json.loads((clean / "result.json").read_text())
            assert got["optimized"]["path"] == ref["optimized"]["path"]
            assert got["receding"]["optimized"]["mean"] == ref["receding"]["optimized"]["mean"]
        else:  # -sig: the signal came while the interpreter itself started (a loaded machine)
            assert code in (interrupts.EXIT_CODES[sig], -sig) and not out.exists()
    # with a previous run's folder in place, an interrupted run leaves it intact
    out = tmp_path / "kept"
    subprocess.run([sys.executable, "-m", "nlpplan", "run", *POINTCLOUD_FAST, "--out", str(out)],
                   cwd=ROOT, env=env, check=True, timeout=600)
    before = (out / "result.json").read_bytes()
    code, _ = _signal_run(["configs/doorway.yaml"], out, sig, 2.0, env)
    assert code == interrupts.EXIT_CODES[sig] and (out / "result.json").read_bytes() == before
    assert hidden(tmp_path) == []


POINTCLOUD_FAST = [POINTCLOUD, "--set", "scene.n_points=40", "--set", "path.waypoints=2",
                   "--set", "output.figures=false", "--quiet"]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_stop_a_sweep_and_its_workers(tmp_path, sig, env):
    rng = random.Random(150 + sig)
    args = ["configs/table1.yaml", "--workers", "2", "--set", "scene.n_points=30",
            "--set", "receding.trials=2", "--set", "output.figures=false"]
    for i, delay in enumerate(sorted(rng.uniform(2.0, 5.0) for _ in range(2))):
        out = tmp_path / f"S{i}"
        code, survivors = _signal_run(args, out, sig, delay, env)
        assert survivors == set() and hidden(tmp_path) == []
        if code != 0:  # else it finished first and wrote its folder
            assert code == interrupts.EXIT_CODES[sig] and not out.exists()
        else:
            assert (out / "result.json").is_file()


@pytest.mark.parametrize("error", [ConfigError, SceneError, CompileError])
def test_bad_input_found_while_solving_is_one_line_exit_2(tmp_path, capsys, monkeypatch,
                                                          error):
    """An error the core raises on purpose during the solve (a start or goal inside a hard
    obstacle's margin, a compiler failure) reaches the user, never a 'failed' status."""
    from nlpplan.planner import Planner

    def inside(self, *args, **kwargs):
        raise error("path.goal [-10, 0, 0] lies inside obstacles[0] (sphere) and its margin")

    monkeypatch.setattr(Planner, "plan", inside)
    out = tmp_path / "o"
    code, _, err = cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)
    assert code == 2 and err == ("nlpplan: error: path.goal [-10, 0, 0] lies inside "
                                 "obstacles[0] (sphere) and its margin\n")
    assert not out.exists()


def test_codegen_and_bench_targets(tmp_path, capsys):
    """``nlpplan codegen`` marks its export and refuses what ``run`` refuses; ``nlpplan
    bench`` refuses a file before any timing starts."""
    small = ["--set", "scene.n_points=40", "--set", "path.waypoints=2"]
    out = tmp_path / "c"
    assert cli(["codegen", POINTCLOUD, "--out", str(out), *small], capsys)[0] == 0
    assert "kind: codegen" in (out / MARKER).read_text() and (out / "export.json").is_file()
    assert cli(["codegen", POINTCLOUD, "--out", str(out), *small], capsys)[0] == 0  # re-export
    other = tmp_path / "src"
    other.mkdir()
    (other / "main.c").write_text("int main(void) { return 0; }\n")
    code, _, err = cli(["codegen", POINTCLOUD, "--out", str(other), *small], capsys)
    assert code == 2 and "did not write" in err and (other / "main.c").is_file()
    code, _, err = cli(["bench", "--out", str(other / "main.c"), "--quiet"], capsys)
    assert code == 2 and "is a file" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c", "src"]
