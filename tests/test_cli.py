"""The ``fashionnet`` command line (fashionnet.cli): its subcommands and the errors it reports
before touching anything."""

from __future__ import annotations

from fashionnet import cli


def test_cli_bad_config_fails_before_touching_the_run_folder(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nlearning_rate = 0.1\n")
    out = tmp_path / "run"
    assert cli.main(["train", "--config", str(bad), "--out", str(out)]) == cli.EXIT_ERROR
    assert "unknown key train.learning_rate" in capsys.readouterr().err
    assert not out.exists()


def test_cli_resume_needs_out(capsys):
    assert cli.main(["train", "--resume"]) == cli.EXIT_ERROR
    assert "--resume needs --out" in capsys.readouterr().err


def test_cli_has_every_spec_subcommand():
    parser = cli.build_parser()
    choices = parser._subparsers._group_actions[0].choices  # argparse keeps them here
    assert {"synth", "check-data", "train", "evaluate", "predict"} <= set(choices)
