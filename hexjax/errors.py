"""One exception hierarchy for hexjax: every error a user can cause is a ``HexjaxError``."""

from __future__ import annotations

from collections.abc import Iterable


class HexjaxError(Exception):
    """Base class of every error hexjax raises on bad input."""


class UnknownNameError(HexjaxError, KeyError):
    """A name (robot, skill, task, config) that is not registered."""

    def __init__(self, kind: str, name: str, valid: Iterable[str]):
        self.kind, self.name, self.valid = kind, name, sorted(valid)
        super().__init__(f"unknown {kind} {name!r}; valid {kind}s are: {', '.join(self.valid)}")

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
