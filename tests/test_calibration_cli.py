"""``calibrate_command`` as typer sees it: option parsing and refusals (no search is run)."""

from __future__ import annotations

import typer
from typer.testing import CliRunner

from ehakit.calibration.cli import calibrate_command
from ehakit.calibration.driver import CHECKPOINT


def app() -> typer.Typer:
    a = typer.Typer()
    a.command("calibrate")(calibrate_command)

    @a.command("other")
    def other() -> None:  # a second command, so typer keeps the sub-command name
        """Unused."""

    return a


def run(*args: str):
    return CliRunner().invoke(app(), ["calibrate", *args])


def test_help_lists_every_option():
    result = run("--help")
    assert result.exit_code == 0
    for option in ("--out", "--seed", "--budget", "--resume", "--force", "--workers"):
        assert option in result.output


def test_unknown_budget_is_refused_with_the_choices():
    result = run("--budget", "huge")
    assert result.exit_code == 2
    assert "smoke" in result.output and "full" in result.output


def test_unknown_gain_reading_is_refused_with_the_allowed_ones(tmp_path):
    result = run("--out", str(tmp_path), "--readings", "deg-furlongs")
    assert result.exit_code == 2
    assert "rad-rad/s" in result.output


def test_existing_calibration_is_not_overwritten_without_resume_or_force(tmp_path):
    (tmp_path / CHECKPOINT).write_bytes(b"")
    result = run("--out", str(tmp_path), "--budget", "smoke")
    assert result.exit_code == 2
    assert "--resume" in result.output and "--force" in result.output
