"""Grid sizes and the bundled presets (fashionnet.experiment.settings, configs/ablation.toml)."""

from __future__ import annotations

import dataclasses

import pytest

from fashionnet.experiment import settings as st
from fashionnet.experiment.grid import Cell


def test_bundled_presets():
    assert set(st.GRIDS) == {"default", "quick"}
    assert st.DEFAULT_SEEDS == (0, 1, 2) and st.QUICK_SEEDS == (0,) and st.DEFAULT_JOBS == 2
    assert st.QUICK.synthetic_n < st.DEFAULT.synthetic_n
    assert isinstance(st.DEFAULT.lr, float) and isinstance(st.DEFAULT.input_size, int)
    assert st.DEFAULT.input_size % 32 == 0 and st.QUICK.input_size % 32 == 0


def test_settings_are_validated():
    with pytest.raises(ValueError, match="robotic_n"):
        dataclasses.replace(st.QUICK, robotic_n=0)
    with pytest.raises(ValueError, match="held_n must be an int >= 1"):
        dataclasses.replace(st.QUICK, held_n=0)
    with pytest.raises(ValueError, match="input_size"):
        dataclasses.replace(st.QUICK, input_size=33)
    with pytest.raises(ValueError, match="synthetic_n"):
        dataclasses.replace(st.QUICK, synthetic_n=3)


def test_training_config_of_a_cell(tmp_path):
    config = st.DEFAULT.training_config(Cell("baseline", "EW", 3), tmp_path, "cpu", 0)
    assert config.model.kind == "baseline" and config.augment.preset == "EW"
    assert config.train.seed == 3 and config.data.synthetic_style == "upright"
    assert config.model.input_size == st.DEFAULT.input_size
    assert config.data.cache_dir == str(tmp_path)


def _preset_file(tmp_path, **changes):
    table = {**st.QUICK.to_dict(), "seeds": [0]}
    table.update(changes)
    table = {k: v for k, v in table.items() if v is not None}
    lines = ["jobs = 1", "[mine]"]
    for key, value in table.items():
        lines.append(f"{key} = {value!r}".replace("'", '"'))
    path = tmp_path / "grid.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_a_preset_file_round_trips(tmp_path):
    presets, jobs = st.load_presets(_preset_file(tmp_path, lr=1))
    assert jobs == 1 and presets["mine"].seeds == (0,)
    assert presets["mine"].settings == dataclasses.replace(st.QUICK, lr=1.0)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"epochs": 3}, r"\[mine\]: unknown keys \['epochs'\]"),
        ({"patience": None}, r"missing keys \['patience'\]"),
        ({"width": "wide"}, "width must be float, got str 'wide'"),
        ({"seeds": []}, "seeds must be a non-empty list"),
        ({"robotic_n": 0}, "robotic_n must be an int >= 1"),
    ],
)
def test_bad_preset_files_name_the_file_and_key(tmp_path, changes, message):
    path = _preset_file(tmp_path, **changes)
    with pytest.raises(ValueError, match=message) as error:
        st.load_presets(path)
    assert str(path) in str(error.value)
