"""Checkpoints (fashionnet.checkpoint): atomic writes, safe loading (no code from the file),
clear errors, RNG capture."""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from fashionnet import checkpoint as ckpt
from fashionnet import cli


def _state(model: nn.Module) -> dict:
    return {
        "model_hparams": {"width": 0.125},
        "model": model.state_dict(),
        "config": {"train": {"seed": 0}},
        "stage": 1,
        "epoch": 3,
        "history": [{"stage": 1, "epoch": 1, "loss": 0.5, "val": None}],
    }


class _Payload:
    """Unpickling this would create the marker file: the attack a checkpoint must not run."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_round_trip(tmp_path):
    model = nn.Linear(3, 2)
    path = ckpt.save(_state(model), tmp_path / "last.pt")
    state = ckpt.load(path)
    assert state["format"] == ckpt.FORMAT and state["version"] == ckpt.VERSION
    assert state["epoch"] == 3 and state["history"][0]["loss"] == 0.5
    assert torch.equal(state["model"]["weight"], model.weight.detach())
    assert sorted(os.listdir(tmp_path)) == ["last.pt"]


def test_interrupted_write_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch):
    path = ckpt.save(_state(nn.Linear(3, 2)), tmp_path / "last.pt")
    before = path.read_bytes()

    def dying_save(obj, stream):
        stream.write(b"PK\x03\x04 half a checkpoint")
        raise KeyboardInterrupt  # as if the process were stopped mid-write

    monkeypatch.setattr(ckpt.torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save(_state(nn.Linear(3, 2)), path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["last.pt"]  # no temp file left behind
    monkeypatch.undo()
    assert ckpt.load(path)["epoch"] == 3


def test_a_pickle_that_would_run_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": ckpt.FORMAT, "version": 1, "model": _Payload(marker)}, evil)
    with pytest.raises(ckpt.CheckpointError, match="refused") as error:
        ckpt.load(evil)
    assert str(evil) in str(error.value)
    assert not marker.exists()
    # the same file given to the CLI
    assert cli.main(["evaluate", str(evil), "--out", str(tmp_path / "eval")]) == cli.EXIT_ERROR
    assert not marker.exists()
    # a raw pickle (not torch's zip format) is refused too
    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps(_Payload(marker), protocol=2))
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load(raw)
    assert not marker.exists()


def test_truncated_foreign_and_missing_files(tmp_path):
    good = ckpt.save(_state(nn.Linear(3, 2)), tmp_path / "good.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ckpt.CheckpointError, match="truncated") as error:
        ckpt.load(truncated)
    assert str(truncated) in str(error.value)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weight": torch.zeros(2)}, foreign)
    with pytest.raises(ckpt.CheckpointError, match="not a fashionnet checkpoint"):
        ckpt.load(foreign)
    future = tmp_path / "future.pt"
    torch.save({"format": ckpt.FORMAT, "version": 99}, future)
    with pytest.raises(ckpt.CheckpointError, match="version 99"):
        ckpt.load(future)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ckpt.load(tmp_path / "absent.pt")


def test_load_errors_say_which_file_and_what_is_wrong(tmp_path):
    absent = tmp_path / "absent.pt"
    with pytest.raises(FileNotFoundError) as error:
        ckpt.load(absent)
    assert str(error.value) == f"checkpoint {str(absent)!r} does not exist"
    foreign = tmp_path / "foreign.pt"
    torch.save([1, 2], foreign)
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load(foreign)
    assert str(error.value) == (
        f"{foreign}: not a fashionnet checkpoint (no format='fashionnet-checkpoint' key)"
    )
    future = tmp_path / "future.pt"
    torch.save({"format": ckpt.FORMAT}, future)
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load(future)
    assert str(error.value) == (
        f"{future}: checkpoint version None is not supported (this fashionnet reads version 1)"
    )
    partial = tmp_path / "partial.pt"
    torch.save({"format": ckpt.FORMAT, "version": 1, "model": {}, "epoch": 1}, partial)
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load(partial)
    assert str(error.value) == (
        f"{partial}: checkpoint lacks keys ['model_hparams', 'config', 'stage']"
    )
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load(truncated)
    assert str(error.value).startswith(f"{truncated}: not a readable checkpoint (truncated?): ")


def test_oversized_deep_or_odd_containers_are_refused_by_name(tmp_path, monkeypatch):
    monkeypatch.setattr(ckpt, "MAX_OBJECTS", 5000)  # the walk is the same for 10**6, slower
    inner = [0] * 100
    cases = {
        "shared.pt": ({"history": [inner] * 50}, "'history' holds more than 5000 objects"),
        "deep.pt": ({"notes": _nest(ckpt.MAX_DEPTH)}, "'notes' nests deeper than 16 levels"),
        "keys.pt": ({"config": {1.5: 0}}, "'config' has a dict key other than str / int"),
    }
    for name, (extra, message) in cases.items():
        path = ckpt.save({**_state(nn.Linear(3, 2)), **extra}, tmp_path / name)
        with pytest.raises(ckpt.CheckpointError) as error:
            ckpt.load(path)
        assert str(error.value) == f"{path}: {message}"
    # just within the bounds: loads
    within = {"notes": _nest(ckpt.MAX_DEPTH - 1), "shared": [inner] * 45}
    ckpt.load(ckpt.save({**_state(nn.Linear(3, 2)), **within}, tmp_path / "within.pt"))


def _nest(depth: int) -> list:
    """Lists nested so the innermost one is at level ``depth + 1`` (a key's value is
    level 1)."""
    value: list = []
    for _ in range(depth):
        value = [value]
    return value


def test_non_finite_weights_are_named_first_three_then_dots(tmp_path):
    model = nn.Sequential(*(nn.Linear(2, 2) for _ in range(3)))
    state = {"model": {k: v.clone() for k, v in model.state_dict().items()}}
    for key in ("0.weight", "1.bias"):
        state["model"][key][0] = float("nan")
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load_model_state(model, state, "two.pt")
    assert str(error.value) == (
        "two.pt: weights hold NaN or infinite values (0.weight, 1.bias): the run that wrote it "
        "diverged"
    )
    state["model"]["2.bias"][0] = float("inf")
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load_model_state(model, state, "three.pt")
    assert "values (0.weight, 1.bias, 2.bias): the run" in str(error.value)
    for key in ("0.bias", "2.weight"):
        state["model"][key][0] = float("inf")
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load_model_state(model, state, "four.pt")
    assert "values (0.weight, 0.bias, 1.bias, ...): the run" in str(error.value)


def test_weights_of_another_shape_are_a_clear_error(tmp_path):
    path = ckpt.save(_state(nn.Linear(3, 2)), tmp_path / "last.pt")
    with pytest.raises(ckpt.CheckpointError, match="do not fit this model") as error:
        ckpt.load_model_state(nn.Linear(4, 2), ckpt.load(path), path)
    assert str(path) in str(error.value)


def test_rng_capture_and_restore_survive_a_weights_only_round_trip(tmp_path):
    random.seed(1)
    np.random.seed(1)  # noqa: NPY002 - the global stream is what is captured
    torch.manual_seed(1)
    path = ckpt.save({"rng": ckpt.capture_rng()}, tmp_path / "rng.pt")
    first = (random.random(), np.random.rand(), torch.rand(1).item())  # noqa: NPY002
    ckpt.restore_rng(torch.load(path, weights_only=True)["rng"])
    again = (random.random(), np.random.rand(), torch.rand(1).item())  # noqa: NPY002
    assert first == again


SCHEMA_CASES = [
    ({"model": [1.0]}, "model must be a dict of parameter names to tensors, got list"),
    ({"model": {"w": 1.0}}, "model must be a dict of parameter names to tensors, got dict"),
    (
        {"model_hparams": {"width": [1]}},
        "model_hparams must be a dict of FashionNet keyword arguments, got dict",
    ),  # fmt: skip
    (
        {"model_hparams": 0.5},
        "model_hparams must be a dict of FashionNet keyword arguments, got 0.5",
    ),  # fmt: skip
    ({"config": "x" * 100}, "config must be a dict of config sections, got '" + "x" * 79),
    ({"stage": 3}, "stage must be one of (1, 2), got 3"),
    ({"stage": True}, "stage must be one of (1, 2), got True"),
    ({"epoch": -1}, "epoch must be an integer >= 0, got -1"),
    ({"epoch": 2.0}, "epoch must be an integer >= 0, got 2.0"),
    ({"optimizer": []}, "optimizer must be a dict, got list"),
    ({"rng": {}}, "rng must be a list, got dict"),
    ({"history": (1,)}, "history must be a list, got tuple"),
    ({"history": [1]}, "history must be a list of flat dicts (one per epoch), got list"),
    (
        {"history": [{"loss": [0.5]}]},
        "history must be a list of flat dicts (one per epoch), got list",
    ),  # fmt: skip
    ({"world_size": 0}, "world_size must be an integer >= 1, got 0"),
    ({"world_size": "2"}, "world_size must be an integer >= 1, got '2'"),
    ({"notes": {1, 2}}, "'notes' holds a set"),
]


@pytest.mark.parametrize(("change", "message"), SCHEMA_CASES)
def test_every_schema_check_names_the_file_the_key_and_the_value(tmp_path, change, message):
    path = ckpt.save({**_state(nn.Linear(3, 2)), **change}, tmp_path / "bad.pt")
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.load(path)
    assert str(error.value) == f"{path}: {message}"


def test_a_valid_resume_state_with_every_optional_key_loads(tmp_path):
    extra = {key: kind() for key, kind in ckpt.RESUME_KEYS.items()} | {"world_size": 2}
    state = ckpt.load(ckpt.save({**_state(nn.Linear(3, 2)), **extra}, tmp_path / "last.pt"))
    ckpt.check_resumable(state, "last.pt")
    assert state["world_size"] == 2 and state["stage"] == 1


def test_save_refuses_a_non_dict_and_check_resumable_lists_the_missing_keys():
    with pytest.raises(TypeError, match=r"^state must be a dict, got list$"):
        ckpt.save([1], "never.pt")
    state = {"optimizer": {}, "rng": [], "history": []}
    with pytest.raises(ckpt.CheckpointError) as error:
        ckpt.check_resumable(state, "best.pt")
    assert str(error.value) == (
        "best.pt: not a resumable checkpoint (it lacks ['scheduler', 'scaler', 'early_stopping'])"
    )


def test_restoring_names_the_file_and_the_part_and_keeps_checkpoint_errors():
    with pytest.raises(ckpt.CheckpointError) as error:
        with ckpt.restoring("last.pt", "the optimizer"):
            raise KeyError("state")
    assert str(error.value) == "last.pt: cannot restore the optimizer: KeyError('state')"
    assert isinstance(error.value.__cause__, KeyError)
    with pytest.raises(ckpt.CheckpointError) as error:
        with ckpt.restoring("last.pt", "x"):
            raise ValueError("v" * 1000)
    assert len(str(error.value)) == 500
    original = ckpt.CheckpointError("other.pt: as it was")
    with pytest.raises(ckpt.CheckpointError) as error:
        with ckpt.restoring("last.pt", "the scheduler"):
            raise original
    assert error.value is original
    with pytest.raises(ZeroDivisionError):  # not a malformed-checkpoint error: passes through
        with ckpt.restoring("last.pt", "x"):
            raise ZeroDivisionError


def test_code_is_refused_under_torch_before_2_6_too(tmp_path, monkeypatch):
    """torch < 2.6 (supported: torch>=2.4) loads full pickles by default: load must ask for
    weights_only itself."""
    real_load = torch.load

    def old_default_load(*args, weights_only=False, **kwargs):
        return real_load(*args, weights_only=weights_only, **kwargs)

    monkeypatch.setattr(ckpt.torch, "load", old_default_load)
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": ckpt.FORMAT, "version": 1, "model": _Payload(marker)}, evil)
    with pytest.raises(ckpt.CheckpointError, match="refused"):
        ckpt.load(evil)
    assert not marker.exists()


def test_cuda_states_are_captured_and_restored_only_where_cuda_is(monkeypatch):
    """Simulated CUDA: capture_rng adds the devices' states under "cuda", restore_rng sets them
    back; without CUDA a state that has them (from a GPU machine) restores the rest."""
    cuda = ckpt.torch.cuda
    fake = [torch.tensor([1, 2], dtype=torch.uint8)]
    restored = []
    monkeypatch.setattr(cuda, "is_available", lambda: True)
    monkeypatch.setattr(cuda, "get_rng_state_all", lambda: list(fake))
    monkeypatch.setattr(cuda, "set_rng_state_all", restored.append)
    state = ckpt.capture_rng()
    assert state["cuda"] == fake
    ckpt.restore_rng(state)
    assert restored == [fake]
    monkeypatch.setattr(cuda, "is_available", lambda: False)
    assert "cuda" not in ckpt.capture_rng()
    random.seed(5)
    expected = random.random()
    random.seed(5)
    without = ckpt.capture_rng()
    ckpt.restore_rng({**without, "cuda": fake})  # a GPU machine's checkpoint on a CPU one
    assert restored == [fake] and random.random() == expected
