"""Every output path follows the --out rules: ``--rerun FILE`` never replaces a file nlpplan
did not write (without --force) and never loses one to a failed run; two writers of one
output: one wins, the other says so, nothing is left behind; leftovers of killed writers
are removed once it is safe."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from nlpplan._atomic import clean_leftovers, writer_lock
from nlpplan.app.cli import main
from nlpplan.app.output import MARKER, is_recording

ROOT = Path(__file__).resolve().parents[2]
POINTCLOUD = str(ROOT / "configs/pointcloud.yaml")
FAST = ["--set", "scene.n_points=30", "--set", "path.waypoints=2", "--set",
        "output.figures=false", "--set", "solver.compiled=false", "--set",
        "receding.enabled=false", "--quiet"]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH",
                                                                              "")])}


def cli(args, capsys):
    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_rerun_never_replaces_a_file_nlpplan_did_not_write(tmp_path, capsys):
    pytest.importorskip("rerun")
    user = tmp_path / "notes.rrd"
    user.write_text("my notes")
    code, out, err = cli(["run", POINTCLOUD, "--out", str(tmp_path / "r"), "--rerun",
                          str(user), *FAST], capsys)
    assert code == 2
    assert err.strip() == (f"nlpplan: error: --rerun: {str(user)!r} exists and is not a "
                           "recording nlpplan wrote; choose a new file name, or pass --force "
                           "to replace it")
    assert user.read_text() == "my notes"
    assert not (tmp_path / "r").exists() and hidden(tmp_path) == []


def test_a_failed_run_keeps_the_file_even_with_force(tmp_path, capsys, monkeypatch):
    pytest.importorskip("rerun")
    from nlpplan.app import experiment
    from nlpplan.errors import SceneError

    def fails(*a, **k):
        raise SceneError("the scene broke half-way")

    monkeypatch.setattr(experiment, "plan_scene", fails)
    user = tmp_path / "notes.rrd"
    user.write_text("my notes")
    code, out, err = cli(["run", POINTCLOUD, "--out", str(tmp_path / "r"), "--rerun",
                          str(user), "--force", *FAST], capsys)
    assert code == 2 and err.strip() == "nlpplan: error: the scene broke half-way"
    assert user.read_text() == "my notes"
    assert not (tmp_path / "r").exists() and hidden(tmp_path) == []


def test_rerun_replaces_its_own_recording_and_force_a_users(tmp_path, capsys):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    rrd = tmp_path / "deep" / "er" / "run.rrd"  # missing folders are created
    for extra in ([], []):  # the second run replaces the first one's recording
        code, out, err = cli(["run", POINTCLOUD, "--out", str(tmp_path / "r"), "--rerun",
                              str(rrd), *FAST, *extra], capsys)
        assert code == 0, err
        assert is_recording(rrd)
        assert list(RrdReader(rrd).stream().collect().stream())  # rerun reads it back
    assert hidden(rrd.parent) == [] and hidden(tmp_path) == []
    user = tmp_path / "user.rrd"
    user.write_bytes(b"RRF2 not nlpplan's")
    assert cli(["run", POINTCLOUD, "--out", str(tmp_path / "r"), "--rerun", str(user),
                "--force", *FAST], capsys)[0] == 0
    assert is_recording(user)


def test_a_recording_that_was_not_written_replaces_nothing(tmp_path, capsys, monkeypatch):
    """A recorder that could not write (rerun writes from its own thread: a full disk does
    not raise) leaves the previous recording and no folder."""
    pytest.importorskip("rerun")
    from nlpplan.app import viz

    rrd, out = tmp_path / "run.rrd", tmp_path / "r"
    assert cli(["run", POINTCLOUD, "--out", str(out), "--rerun", str(rrd), *FAST],
               capsys)[0] == 0
    before, listing = rrd.read_bytes(), sorted(p.name for p in out.iterdir())
    result = (out / "result.json").read_bytes()
    monkeypatch.setattr(viz, "record_run", lambda *a, **k: None)  # writes nothing
    code, _, err = cli(["run", POINTCLOUD, "--out", str(out), "--rerun", str(rrd), *FAST,
                        "--set", "seed=3"], capsys)
    assert code == 2
    assert err.strip() == ("nlpplan: error: --rerun: the recording was not written (0 bytes, "
                           "no rerun header); nothing was written, the previous files are "
                           "kept")
    assert rrd.read_bytes() == before and sorted(p.name for p in out.iterdir()) == listing
    assert (out / "result.json").read_bytes() == result
    assert hidden(tmp_path) == []


@pytest.mark.parametrize("case", ["inside", "folder", "parent-file", "empty"])
def test_rerun_targets_that_are_refused(tmp_path, capsys, case):
    out = tmp_path / "r"
    rerun = {"inside": out / "x.rrd", "folder": tmp_path, "parent-file":
             tmp_path / "f" / "x.rrd", "empty": " "}[case]
    (tmp_path / "f").write_text("a file")
    code, _, err = cli(["run", POINTCLOUD, "--out", str(out), "--rerun", str(rerun), *FAST],
                       capsys)
    assert code == 2
    expected = {
        "inside": f"--rerun: {str(rerun)!r} is inside the output folder {str(out)!r}, which "
                  "is replaced whole; choose a file outside it",
        "folder": f"--rerun: {str(rerun)!r} is a folder; expected a file name (e.g. run.rrd)",
        "parent-file": f"--rerun: cannot create the folder {str(tmp_path / 'f')!r} (",
        "empty": "--rerun: expected a file name, got an empty path"}[case]
    assert err.strip().startswith(f"nlpplan: error: {expected}")
    assert not out.exists() and hidden(tmp_path) == []
    assert (tmp_path / "f").read_text() == "a file"


HOLDER = """
import sys, time
from pathlib import Path
from nlpplan._atomic import writer_lock
with writer_lock(Path(sys.argv[1])):
    print("held", flush=True)
    sys.stdin.readline()
"""


def _hold(target: Path):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(target)], env=ENV,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _release(proc) -> None:
    proc.stdin.write("\n")
    proc.stdin.close()
    assert proc.wait(timeout=60) == 0


@pytest.mark.parametrize("which", ["--out", "--rerun"])
def test_a_second_writer_is_refused_and_leaves_nothing(tmp_path, capsys, which):
    if which == "--rerun":
        pytest.importorskip("rerun")
    out, rrd = tmp_path / "r", tmp_path / "rec.rrd"
    assert cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)[0] == 0
    before = sorted(p.name for p in out.iterdir())
    target = out if which == "--out" else rrd
    holder = _hold(target)
    try:
        code, _, err = cli(["run", POINTCLOUD, "--out", str(out), "--rerun", str(rrd),
                            *FAST], capsys)
        assert code == 2
        assert err.strip() == (f"nlpplan: error: {which}: another nlpplan process (pid "
                               f"{holder.pid}) is writing {str(target)!r}; this one wrote "
                               "nothing (wait for it to finish, or choose another name)")
        assert sorted(p.name for p in out.iterdir()) == before and not rrd.exists()
        assert hidden(tmp_path) == [f".{target.name}.lock"]  # the holder's, still held
    finally:
        _release(holder)
    assert hidden(tmp_path) == []  # the holder removed its lock file
    assert cli(["run", POINTCLOUD, "--out", str(out), "--rerun", str(rrd), *FAST],
               capsys)[0] == 0
    assert hidden(tmp_path) == []


SLOW_RUN = """
import sys, time
from nlpplan.app import experiment
real = experiment.plan_scene
def slow(*a, **k):
    print("running", flush=True)
    time.sleep(float(sys.argv[1]))
    return real(*a, **k)
experiment.plan_scene = slow
from nlpplan.app.cli import main
sys.exit(main(sys.argv[2:]))
"""


def test_two_concurrent_runs_on_one_out_one_wins_the_other_says_so(tmp_path):
    out = tmp_path / "r"
    args = ["run", POINTCLOUD, "--out", str(out), *FAST]
    first = subprocess.Popen([sys.executable, "-c", SLOW_RUN, "3", *args], env=ENV,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert first.stdout.readline().strip() == "running"  # it holds the output now
    second = subprocess.run([sys.executable, "-c", SLOW_RUN, "0", *args], env=ENV,
                            capture_output=True, text=True, timeout=300)
    out1, err1 = first.communicate(timeout=300)
    assert first.returncode == 0, err1
    assert second.returncode == 2
    assert second.stderr.strip() == (
        f"nlpplan: error: --out: another nlpplan process (pid {first.pid}) is writing "
        f"{str(out)!r}; this one wrote nothing (wait for it to finish, or choose another "
        "name)")
    assert (out / "result.json").is_file() and (out / MARKER).is_file()
    assert hidden(tmp_path) == []


def test_leftovers_of_killed_writers_are_removed_under_the_lock(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)[0] == 0
    stale = [tmp_path / ".r.tmp-abcd1234", tmp_path / ".r.old-99999"]
    for p in stale:
        p.mkdir()
        (p / "result.json").write_text("{}")
    (tmp_path / ".r.lock").write_text("4242\n")  # a killed writer's lock file, not held
    mine = [tmp_path / ".r.tmp-notes", tmp_path / "notes.txt", tmp_path / ".other.tmp-abcd1234"]
    for p in mine:
        p.write_text("mine")
    assert cli(["run", POINTCLOUD, "--out", str(out), *FAST], capsys)[0] == 0
    assert not any(p.exists() for p in stale) and not (tmp_path / ".r.lock").exists()
    assert all(p.read_text() == "mine" for p in mine)
    assert (out / "result.json").is_file()


def test_an_old_swap_folder_without_its_output_is_kept(tmp_path):
    """Killed between the two renames of a swap, ``.<name>.old-<pid>`` is the only copy."""
    only = tmp_path / ".r.old-123"
    only.mkdir()
    with writer_lock(tmp_path / "r"):
        assert clean_leftovers(tmp_path / "r") == []
    assert only.is_dir()
    assert hidden(tmp_path) == [".r.old-123"]
