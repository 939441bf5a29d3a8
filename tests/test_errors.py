"""Bad input at the command line: one ``error:`` line and exit status 2, nothing lost."""

from __future__ import annotations

import pytest

from hexjax import robots
from hexjax.errors import EXIT_BAD_INPUT, UnknownNameError, command
from hexjax.wbc.motions import __main__ as motions_cli


def test_command_turns_a_user_error_into_one_line_and_status_2(capsys):
    @command
    def main(name: str) -> int:
        raise UnknownNameError("robot", name, ["compact", "g1"])

    assert main("h2") == EXIT_BAD_INPUT == 2
    err = capsys.readouterr().err
    assert err == "error: unknown robot 'h2'; valid robots are: compact, g1\n"


def test_an_unknown_name_can_say_where_it_was_looked_up():
    err = UnknownNameError("variant", "slow", ["fast", "default"], "of mirror_pose")
    assert str(err) == (
        "unknown variant 'slow' of mirror_pose; valid variants of mirror_pose are: default, fast"
    )


def test_command_passes_results_and_bugs_through():
    @command
    def ok(code: int) -> int:
        return code

    @command
    def bug() -> int:
        raise ZeroDivisionError("a bug keeps its traceback")

    assert ok(0) == 0 and ok(1) == 1 and ok.__name__ == "ok"
    with pytest.raises(ZeroDivisionError):
        bug()


def test_robots_cli_names_the_valid_robots(capsys):
    assert robots.cli(["--robots", "nope", "--no-check-mjx"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown robot 'nope'") and "compact" in err


def test_motions_cli_refuses_to_replace_a_library(tmp_path, capsys):
    kept = tmp_path / "walk.npz"
    kept.write_bytes(b"an earlier library")
    assert motions_cli.cli(["--robot", "compact", "--out", str(tmp_path)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert kept.read_bytes() == b"an earlier library"


def test_motions_cli_rejects_an_unknown_robot(tmp_path, capsys):
    assert motions_cli.cli(["--robot", "nope", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: unknown robot 'nope'")
    assert not any(tmp_path.iterdir())
