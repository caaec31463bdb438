"""Writers killed mid-write (SIGKILL: no clean-up runs) never leave a truncated file where a
complete one was: the old file or folder is there, or the new one, and the next write removes
the dead writer's temporaries.

The writers: :func:`uavarm._io.atomic_open` (checkpoints, CSV, JSON, PNG files, URDFs) and
:func:`uavarm.artifacts.staged_dir` (the folders of ``plan --out`` and ``report``). ``sweep`` and
``compare`` print their tables and write no file.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from uavarm._io import atomic_open, write_text_atomic
from uavarm.artifacts import MARKER, staged_dir, write_manifest

ROOT = Path(__file__).resolve().parents[1]


def _kill_when_ready(code: str, cwd: Path) -> None:
    """Run ``code`` in a child Python; SIGKILL it once it prints ``ready``."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "ready", (line, child.stderr.read() if child.poll() else "")
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name)


def test_a_file_writer_killed_mid_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "checkpoint.npz"
    path.write_bytes(b"complete old checkpoint")
    _kill_when_ready("""
        import time
        from uavarm._io import atomic_open
        with atomic_open("checkpoint.npz", "wb") as fh:
            fh.write(b"half of a new one")
            fh.flush()
            print("ready", flush=True)
            time.sleep(60)
        """, tmp_path)
    assert path.read_bytes() == b"complete old checkpoint"
    assert len(_temporaries(tmp_path)) == 1  # the dead writer's, until the next write
    write_text_atomic(path, "new")
    assert path.read_text() == "new" and _temporaries(tmp_path) == []


def test_a_concurrent_writers_temporary_is_left_alone(tmp_path):
    path = tmp_path / "f.csv"
    mine = tmp_path / f".f.csv.tmp-{os.getpid()}-abc.tmp"
    mine.write_text("in progress")
    write_text_atomic(path, "x")
    assert mine.exists()  # this process still runs: its temporary is not stale


def test_a_folder_writer_killed_while_filling_leaves_the_old_folder(tmp_path):
    out = tmp_path / "plan"
    out.mkdir()
    (out / "trajectory.csv").write_text("old, complete")
    write_manifest(out)  # a folder a stage wrote
    _kill_when_ready("""
        import time
        from pathlib import Path
        from uavarm.artifacts import staged_dir
        with staged_dir("plan") as tmp:
            (Path(tmp) / "trajectory.csv").write_text("new, ha")
            print("ready", flush=True)
            time.sleep(60)
        """, tmp_path)
    assert (out / "trajectory.csv").read_text() == "old, complete"
    assert len(_temporaries(tmp_path)) == 1
    with staged_dir(out) as tmp:
        (tmp / "trajectory.csv").write_text("new")
    assert (out / "trajectory.csv").read_text() == "new" and _temporaries(tmp_path) == []


def test_a_folder_writer_killed_between_its_renames_gets_the_old_folder_back(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "index.md").write_text("old report")
    write_manifest(out)
    _kill_when_ready("""
        import os, time
        from pathlib import Path
        import uavarm.artifacts as artifacts
        real = os.replace
        def replace_then_stop(src, dst):
            real(src, dst)
            if Path(src).name == "report":  # the old folder moved aside, the new not in
                print("ready", flush=True)
                time.sleep(60)
        artifacts.os.replace = replace_then_stop
        with artifacts.staged_dir("report") as tmp:
            (Path(tmp) / "index.md").write_text("new report")
        """, tmp_path)
    aside = list(tmp_path.glob(".report.old-*"))
    assert not out.exists() and len(aside) == 1 and (aside[0] / "index.md").exists()
    with pytest.raises(RuntimeError):
        with staged_dir(out):  # the next run puts the old folder back before anything else
            raise RuntimeError("this run fails too")
    assert (out / "index.md").read_text() == "old report"


def test_uavarm_plan_killed_while_writing_keeps_the_previous_plan(tmp_path):
    """The real writer: ``uavarm plan --out`` stopped (SIGKILL) while it draws its figure."""
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(textwrap.dedent("""
        name = "tiny"
        [target]
        kind = "line"
        points = [[0.0, 2.4], [0.4, 2.5]]
        duration = 1.0
        dt = 0.05
        [planner]
        iterations = 50
        max_iterations = 50
        attempts = 1
        """))
    out = tmp_path / "out"
    out.mkdir()
    for name in ("trajectory.csv", "plan.json", "plan.png"):
        (out / name).write_text(f"previous {name}")
    write_manifest(out)  # the previous plan's folder, as a stage leaves it
    _kill_when_ready("""
        import time
        import uavarm.plots as plots
        from uavarm.cli import main
        def save_then_stop(fig, path):
            print("ready", flush=True)
            time.sleep(120)
        plots.save = save_then_stop
        if __name__ == "__main__":
            main(["plan", "tiny.toml", "--quiet", "--out", "out"])
        """, tmp_path)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "plan.json", "plan.png",
                                                      "trajectory.csv"]
    assert (out / "plan.json").read_text() == "previous plan.json"


def test_atomic_open_removes_its_temporary_on_an_error(tmp_path):
    path = tmp_path / "a.json"
    with pytest.raises(ValueError):
        with atomic_open(path) as fh:
            fh.write("{")
            raise ValueError("stop")
    assert not path.exists() and _temporaries(tmp_path) == []


def test_a_folder_of_the_users_files_is_never_replaced(tmp_path, capsys):
    """``--out`` naming a folder that no stage wrote (no marker, not a plan): refused, and the
    user's files stay; a folder a stage wrote, or an empty one, is replaced whole."""
    from uavarm.artifacts import OutputError
    from uavarm.cli import main

    mine = tmp_path / "mynotes"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="did not write"):
        with staged_dir(mine):
            pass
    assert main(["plan", "--quiet", "--out", str(mine)]) == 2
    assert "did not write" in capsys.readouterr().err
    assert main(["report", "--quick", "--quiet", "--out", str(mine)]) == 2
    assert "did not write" in capsys.readouterr().err
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    for folder in (tmp_path / "empty", tmp_path / "ours"):
        folder.mkdir()
        with staged_dir(folder) as tmp:
            (tmp / "a.csv").write_text("1")
        with staged_dir(folder) as tmp:  # now marked: replaced again
            (tmp / "b.csv").write_text("2")
        assert sorted(p.name for p in folder.iterdir()) == [MARKER, "b.csv"]
