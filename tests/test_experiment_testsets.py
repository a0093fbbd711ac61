"""The ablation's test sets (fashionnet.experiment.testsets): finding the in-lab folder."""

from __future__ import annotations

import pytest

from fashionnet.experiment.testsets import CHECKOUT, resolve_inlab


def test_inlab_lookup(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="no info.csv"):
        resolve_inlab(tmp_path / "missing")
    assert resolve_inlab(None, use_default=False) == (
        None,
        "in-lab test skipped: disabled (--no-inlab)",
    )
    folder = tmp_path / "shared" / "data" / "inlab-sample"
    folder.mkdir(parents=True)
    (folder / "info.csv").write_text("image_name\n", encoding="utf-8")
    monkeypatch.chdir(tmp_path / "shared")  # ../shared/data/inlab-sample from here
    root, note = resolve_inlab(None)
    assert root == folder.resolve() and str(folder.resolve()) in note


def test_the_checkout_is_the_folder_holding_the_package():
    assert (CHECKOUT / "python" / "fashionnet" / "experiment" / "testsets.py").is_file()
