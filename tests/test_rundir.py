"""The run folder (fashionnet.rundir): the check before a run, atomic writes, epoch logs."""

from __future__ import annotations

import csv
import json
import math

import pytest

from fashionnet import rundir


def test_a_fresh_run_needs_a_missing_or_empty_folder(tmp_path):
    with rundir.locked(tmp_path / "new"):
        assert rundir.prepare_run_folder(tmp_path / "new", resume=False) is None
    assert not (tmp_path / "new").exists()  # created for the run, removed again while empty
    assert rundir.prepare_run_folder(tmp_path, resume=False) is None
    (tmp_path / "notes.txt").write_text("mine")
    problem = rundir.prepare_run_folder(tmp_path, resume=False)
    assert "is not empty (holds notes.txt)" in problem and "--resume" in problem
    with pytest.raises(rundir.RunFolderError, match="is a file"):
        with rundir.locked(tmp_path / "notes.txt"):
            pass
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_run_stopped_before_its_first_checkpoint_is_started_again(tmp_path):
    (tmp_path / rundir.CONFIG_NAME).write_text("[train]\n")
    assert rundir.prepare_run_folder(tmp_path, resume=False) is None
    problem = rundir.prepare_run_folder(tmp_path, resume=True)
    assert "before its first checkpoint" in problem and "without --resume" in problem


def test_the_lock_admits_one_run_at_a_time(tmp_path):
    run = tmp_path / "run"
    with rundir.locked(run):
        assert (run / rundir.LOCK_NAME).exists()
        with pytest.raises(rundir.RunFolderError, match="in use by another fashionnet train"):
            with rundir.locked(run):
                pass
        (run / "last.pt").write_bytes(b"")
    assert sorted(p.name for p in run.iterdir()) == ["last.pt"]  # lock file gone, folder kept
    with rundir.locked(run):  # free again
        assert rundir.prepare_run_folder(run, resume=True) is None


def test_a_resume_needs_last_pt(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    assert "nothing to resume" in rundir.prepare_run_folder(tmp_path, resume=True)
    (tmp_path / rundir.LAST_NAME).write_bytes(b"")
    assert rundir.prepare_run_folder(tmp_path, resume=True) is None


def test_atomic_writes_leave_no_temporary_file(tmp_path):
    rundir.write_text_atomic(tmp_path / "a.txt", "one")
    rundir.write_text_atomic(tmp_path / "a.txt", "two")
    rundir.write_json_atomic(tmp_path / "b.json", {"x": [1, 2.5]})
    assert (tmp_path / "a.txt").read_text() == "two"
    assert json.loads((tmp_path / "b.json").read_text()) == {"x": [1, 2.5]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.json"]
    with pytest.raises(ValueError):
        rundir.write_json_atomic(tmp_path / "c.json", {"x": math.nan})
    assert not (tmp_path / "c.json").exists()


def test_epoch_logs_as_jsonl_and_csv(tmp_path):
    history = [{"stage": 1, "epoch": 1, "loss_heatmap": 0.5},
               {"stage": 2, "epoch": 1, "loss_category": 2.0}]  # fmt: skip
    rundir.write_logs(tmp_path, history)
    lines = (tmp_path / rundir.LOG_NAME).read_text().splitlines()
    assert [json.loads(line) for line in lines] == history
    with (tmp_path / rundir.CSV_NAME).open() as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["stage", "epoch", "loss_heatmap", "loss_category"]
    assert rows[1]["loss_category"] == "2.0" and rows[1]["loss_heatmap"] == ""
