"""Shared fixtures.

- ``inlab_sample`` / ``ctu_sample``: the real sample folders in ``../shared/data`` beside the
  checkout (never copied into the repo); a test asking for one is skipped, with the reason,
  when it is absent. ``shared_data`` is the folder itself, for tests that only use it when
  present.
- One torch thread for the whole session (autouse): results do not depend on the machine's
  core count, and a test run does not compete with itself for the cores.
- Generated synthetic data never lands in the user's cache: $FASHIONNET_CACHE points into the
  session's temporary folder (autouse).
- ``subprocess_env``: the environment for ``fashionnet`` / ``torchrun`` child processes
  (one OpenMP / MKL thread each, the session's cache).
- ``weights_path``: the ImageNet EfficientNet-Lite0 weights of the [pretrained] extra; a test
  asking for it is skipped, with the reason, when the wheel is absent.
- ``tiny_run``: one tiny training run through the CLI (both stages, evaluation, figures),
  shared by the train, evaluate and predict tests.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TINY_RUN_CONFIG = """
[data]
synthetic_n = 30
synthetic_size = 64
cache_dir = "{cache}"
[model]
width = 0.125
input_size = 32
batch_norm = true
[train]
batch_size = 8
val_batch_size = 16
epochs1 = {epochs1}
epochs2 = {epochs2}
patience = 5
workers = 0
device = "cpu"
deterministic = true
"""


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data beside the checkout, for tests that use it when present (it may be
    absent)."""
    return SHARED_DATA


def _shared(name: str) -> Path:
    folder = SHARED_DATA / name
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent (the real sample data lives in ../shared/data)")
    return folder


@pytest.fixture(scope="session")
def inlab_sample() -> Path:
    """../shared/data/inlab-sample: 10 robot-lab photos + info.csv (a TEST set only)."""
    return _shared("inlab-sample")


@pytest.fixture(scope="session")
def ctu_sample() -> Path:
    """../shared/data/ctu-sample: CTU spread-garment images with their YAML files."""
    return _shared("ctu-sample")


@pytest.fixture(scope="session", autouse=True)
def one_thread():
    """torch on one thread for the session (no-op where torch is not installed)."""
    try:
        import torch
    except ImportError:  # elasticwarp alone needs numpy only
        yield
        return
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session", autouse=True)
def isolated_cache(tmp_path_factory) -> Path:
    """$FASHIONNET_CACHE in the session's temporary folder."""
    cache = tmp_path_factory.mktemp("fashionnet-cache")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("FASHIONNET_CACHE", str(cache))
        yield cache


@pytest.fixture(scope="session")
def subprocess_env(isolated_cache) -> dict[str, str]:
    """Environment of child processes: one OpenMP / MKL thread, the session's cache."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class TinyRun:
    """A finished tiny run: its config file, run folder and epochs per stage."""

    config: Path
    run_dir: Path
    epochs1: int
    epochs2: int


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> TinyRun:
    """``fashionnet train`` on 30 synthetic garments at 32 px: 1 + 2 epochs."""
    from fashionnet import cli

    base = tmp_path_factory.mktemp("tiny-run")
    config = base / "tiny.toml"
    epochs1, epochs2 = 1, 2
    config.write_text(
        TINY_RUN_CONFIG.format(cache=base / "cache", epochs1=epochs1, epochs2=epochs2)
    )
    run_dir = base / "run"
    code = cli.main(["train", "--config", str(config), "--out", str(run_dir), "--no-progress"])
    assert code == 0
    return TinyRun(config, run_dir, epochs1, epochs2)


@pytest.fixture(scope="session")
def weights_path():
    from fashionnet import backbones

    try:
        return backbones.default_weights_path()
    except ImportError as error:
        pytest.skip(f"the ImageNet weights wheel is not installed (extra [pretrained]): {error}")
