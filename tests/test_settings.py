"""Settings stated once: the bake's and the QA's CLI options are their dataclasses' fields."""

import argparse
from dataclasses import fields

import pytest

from usd_shexp.commands import bake as bake_command
from usd_shexp.commands import validate as validate_command
from usd_shexp.settings import cli_settings
from usd_shexp.usd.bake.options import BakeOptions
from usd_shexp.usd.validate.settings import QASettings


def _parse(module, *argv):
    parser = argparse.ArgumentParser()
    module.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(list(argv))


@pytest.mark.parametrize("cls, module, command, attrs", [
    (BakeOptions, bake_command, ["bake", "s.usda", "-o", "o.usda"], {}),
    (QASettings, validate_command, ["validate", "s.usda"],
     {"sample": "qa_sample", "resolution": "qa_resolution"}),
])
def test_cli_defaults_are_the_settings_defaults(cls, module, command, attrs):
    args = _parse(module, *command)
    options = [name for name, *_ in cli_settings(cls)]
    assert options, cls
    for f in fields(cls):
        if f.name in options:
            assert getattr(args, attrs.get(f.name, f.name)) == f.default, f.name


def test_bounds_are_checked_with_the_option_names():
    assert BakeOptions().problems() == [] and QASettings().problems() == []
    assert BakeOptions(capture_size=0, bounces=-1, jobs=-2).problems() == [
        "--capture-size must be >= 1, got 0", "--bounces must be >= 0, got -1", "--jobs must be >= 0, got -2"]
    assert QASettings(sample=-1, resolution=3).problems() == [
        "--qa-sample must be >= 0, got -1", "--qa-resolution must be >= 4, got 3"]
