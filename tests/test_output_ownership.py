"""Outputs own only what they wrote: every output folder carries a manifest of uavarm's files; a
write replaces those and no others, refuses a folder with anything else in it (one line, exit
2, nothing changed), and never touches a user's file beside it that only looks like one of its
temporaries or set-aside folders. The six cases of the bad-input review, planted."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from uavarm.artifacts import MARKER, staged_dir, written_files
from uavarm.cli import main

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "tests" / "data" / "default_plan.csv"


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _refused(capsys, argv: list[str], folder: Path) -> None:
    before = _tree(folder)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "did not write" in err[0], err
    assert _tree(folder) == before  # nothing lost, nothing changed


@pytest.fixture
def users_plan_folder(tmp_path) -> Path:
    out = tmp_path / "res"
    (out / "photos").mkdir(parents=True)
    for name in ("plan.json", "trajectory.csv"):
        (out / name).write_text("{}")
    (out / "precious.txt").write_text("mine")
    (out / "photos" / "cat.jpg").write_bytes(b"\xff\xd8 a cat")
    return out


def test_plan_refuses_a_folder_that_holds_a_plan_and_the_users_files(users_plan_folder, capsys):
    _refused(capsys, ["plan", "--quiet", "--out", str(users_plan_folder)], users_plan_folder)


@pytest.mark.parametrize("marker", [None, "", "uavarm output: replace me\n",
                                    json.dumps({"written_by": "uavarm", "files": ["run.csv"]})])
def test_track_refuses_a_run_folder_with_a_users_file(tmp_path, capsys, marker):
    """Without a manifest, with a stray or an older marker, or with a manifest that does not
    list it: the user's file is not uavarm's."""
    out = tmp_path / "trk"
    out.mkdir()
    for name in ("run.csv", "run.json"):
        (out / name).write_text("t\n")
    (out / "precious.txt").write_text("mine")
    if marker is not None:
        (out / MARKER).write_text(marker)
    _refused(capsys, ["track", "--controller", "baseline", "--base-trajectory", str(PLAN),
                      "--out", str(out), "--quiet"], out)


def test_the_report_refuses_its_own_folder_once_it_holds_a_users_note(tmp_path, capsys):
    out = tmp_path / "report"
    with staged_dir(out) as tmp:  # a report folder as a stage leaves it, with its manifest
        (tmp / "index.md").write_text("# report\n")
        (tmp / "metrics.json").write_text("{}\n")
    assert written_files(out) == {"index.md", "metrics.json"}
    (out / "MY_NOTES.txt").write_text("mine")
    _refused(capsys, ["report", "--quick", "--quiet", "--out", str(out)], out)


def test_a_users_folders_and_files_beside_the_output_are_never_touched(tmp_path):
    """``.res.old/`` and ``.res.tmp-999999-mydata`` look like what a write sets aside or
    leaves behind, but carry no token of uavarm's: a write replaces ``res`` and keeps them."""
    out = tmp_path / "res"
    old = tmp_path / ".res.old"
    old.mkdir()
    (old / "keep.txt").write_text("mine")
    stale = tmp_path / ".res.tmp-999999-mydata"
    stale.write_text("mine too")
    for content in ("first", "second"):  # a new folder, then its replacement
        with staged_dir(out) as tmp:
            (tmp / "a.csv").write_text(content)
    assert (out / "a.csv").read_text() == "second"
    assert (old / "keep.txt").read_text() == "mine" and stale.read_text() == "mine too"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".res.old", ".res.tmp-999999-mydata",
                                                          "res"]


def test_a_dead_writers_own_temporary_is_cleaned(tmp_path):
    from uavarm._io import remove_stale_temporaries

    path = tmp_path / "f.csv"
    dead = tmp_path / ".f.csv.tmp-999999-0123456789abcdef-x.tmp"  # uavarm's pattern
    dead.write_text("half")
    mine = tmp_path / f".f.csv.tmp-{os.getpid()}-0123456789abcdef-y.tmp"
    mine.write_text("in progress")
    assert remove_stale_temporaries(path) == [dead]
    assert mine.exists()


def test_train_refuses_a_folder_with_the_users_figures(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "figures.json").write_text('{"mine": true}')
    (out / "rollout.csv").write_text("my,data\n")
    _refused(capsys, ["train", "--base", str(PLAN), "--episodes", "50", "--out", str(out),
                      "--quiet"], out)


def test_a_training_folder_lists_what_it_wrote_and_takes_the_next_run(tmp_path, capsys):
    out = tmp_path / "o"
    argv = ["train", "--base", str(PLAN), "--episodes", "50", "--bins", "11", "--out",
            str(out), "--quiet"]
    assert main(argv) == 0
    assert written_files(out) >= {"figures.json", "rollout.csv", "qtable.npz"}
    assert main(argv) == 0  # the same folder again: it holds nothing but uavarm's files
    capsys.readouterr()


def test_a_large_folder_given_by_mistake_is_refused_without_reading_all_of_it(tmp_path):
    from uavarm.artifacts import check_output_dir, foreign_files

    big = tmp_path / "home"
    for k in range(300):
        (big / f"d{k}").mkdir(parents=True)
        (big / f"d{k}" / "f.txt").write_text("mine")
    assert len(foreign_files(big, limit=2)) == 2 and len(foreign_files(big)) == 300
    with pytest.raises(Exception, match=r"did not write \('.*' and more\)"):
        check_output_dir(big)
