"""One exception hierarchy for hexjax: every error a user can cause is a ``HexjaxError``."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterable

EXIT_BAD_INPUT = 2
"""A command's exit status on bad input: tyro's, for a malformed command line, too."""


class HexjaxError(Exception):
    """Base class of every error hexjax raises on bad input."""


class UnknownNameError(HexjaxError, KeyError):
    """A name (robot, skill, task, config) that is not registered."""

    def __init__(self, kind: str, name: str, valid: Iterable[str], where: str = ""):
        """``where`` places the name ("of pour": "unknown variant 'x' of pour; valid variants
        of pour are: ...")."""
        self.kind, self.name, self.valid = kind, name, sorted(valid)
        at = f" {where}" if where else ""
        super().__init__(
            f"unknown {kind} {name!r}{at}; valid {kind}s{at} are: {', '.join(self.valid)}"
        )

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return self.args[0]


class RobotModelError(HexjaxError):
    """A robot model that cannot be found, parsed or converted for MJX."""


class ConfigError(HexjaxError, ValueError):
    """A configuration value out of its valid range or inconsistent with another."""


class CheckpointError(HexjaxError):
    """A checkpoint that is missing, corrupt, or made for another robot or skill."""


class DataError(HexjaxError):
    """A dataset or episode file that is missing, truncated or corrupt."""


def command[**P](main: Callable[P, int]) -> Callable[P, int]:
    """Wrap a command's ``main``: a ``HexjaxError`` prints one ``error:`` line and returns 2.

    Bad input then reads as a sentence naming the fix, never as a traceback from deep inside a
    library; other exceptions (bugs) still raise, with their traceback.
    """

    @functools.wraps(main)
    def wrapped(*args: P.args, **kwargs: P.kwargs) -> int:
        try:
            return main(*args, **kwargs)
        except HexjaxError as err:
            print(f"error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT

    return wrapped
