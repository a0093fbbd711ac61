"""``fashionnet experiment ablation`` on the command line (fashionnet.experiment.commands)."""

from __future__ import annotations

import pytest

from fashionnet import cli
from fashionnet.experiment import commands
from fashionnet.experiment.grid import AUGS, MODELS


def test_command_line_parses_the_ablation_flags():
    args = cli.build_parser().parse_args(
        "experiment ablation --quick --out OUT --inlab IN --seeds 0 1 --models paper "
        "--augs R EW --device cpu".split()
    )
    assert args.func is commands._ablation
    assert (args.quick, args.out, args.inlab, args.seeds) == (True, "OUT", "IN", [0, 1])
    assert (args.models, args.augs, args.device) == (["paper"], ["R", "EW"], "cpu")
    defaults = cli.build_parser().parse_args(["experiment", "ablation"])
    assert defaults.models == list(MODELS) and defaults.augs == list(AUGS)
    assert not defaults.quick and defaults.seeds is None and defaults.jobs == 2


def test_command_line_rejects_unknown_choices(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["experiment", "ablation", "--augs", "flip"])
    assert "invalid choice: 'flip'" in capsys.readouterr().err


def test_the_command_as_typed():
    assert commands.command_line(["experiment", "ablation", "--quick"]) == (
        "fashionnet experiment ablation --quick"
    )
    assert commands.command_line([]) == "fashionnet experiment ablation"
