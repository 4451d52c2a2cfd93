"""The command line through Typer's test runner."""

from __future__ import annotations

from typer.testing import CliRunner

from prefmorl_cli import __version__
from prefmorl_cli.cli import app

runner = CliRunner()


def test_version_prints_the_package_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output


def test_help_lists_the_commands():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0 and "bench" in result.output


def test_bench_env_prints_steps_per_second_for_every_configuration():
    result = runner.invoke(app, ["bench", "env", "--steps", "2048"])
    assert result.exit_code == 0, result.output
    for name in ("gymnasium.make", "unwrapped", "DeliveryVectorEnv"):
        assert name in result.output
    assert "1024" in result.output and "steps/s" in result.output
