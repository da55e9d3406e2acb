"""The public API and the CLI are reachable as the README says."""

import subprocess
import sys

import jexo
from jexo.cli import COMMANDS, build_parser


def test_every_public_name_resolves():
    for name in jexo.__all__:
        assert getattr(jexo, name) is not None, name


def test_names_have_the_sizes_the_models_use():
    assert (len(jexo.CHANNELS), len(jexo.FEATURES), len(jexo.OUTPUTS)) == (15, 12, 8)
    assert "step_length_l" in jexo.FEATURES and "dknee_r" in jexo.OUTPUTS


def test_cli_help_lists_every_subcommand():
    out = subprocess.run([sys.executable, "-m", "jexo.cli", "--help"], capture_output=True,
                         text=True, check=True).stdout
    for name in COMMANDS:
        assert name in out, f"`jexo --help` does not list {name}"
    parser = build_parser()
    assert set(parser._subparsers._group_actions[0].choices) == set(COMMANDS)
