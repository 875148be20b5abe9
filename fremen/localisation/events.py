"""What the localiser and mapper cores return besides their results: drops and log records.

A core neither logs nor counts by itself. Each event method returns an :class:`Outputs`
(or a subclass with the event's results), and the node shell forwards its drops to the
node's drop counter and its records to the node's logger, so that a unit test can assert
on exactly what a node would have reported.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

__all__ = ["Drop", "Log", "Outputs"]


@dataclass(frozen=True)
class Drop:
    """An input that was dropped: ``reason`` is the counter's key (``"stale_odom"``)."""

    reason: str
    detail: str = ""


@dataclass(frozen=True)
class Log:
    """A log record: ``level`` is a :mod:`logging` level."""

    level: int
    message: str


@dataclass
class Outputs:
    """The drops and log records of one event, in the order they happened."""

    drops: list[Drop] = field(default_factory=list)
    logs: list[Log] = field(default_factory=list)

    def drop(self, reason: str, detail: str = "") -> None:
        self.drops.append(Drop(reason, detail))

    def add_drop(self, drop: Drop) -> None:
        self.drops.append(drop)

    def info(self, message: str) -> None:
        self.logs.append(Log(logging.INFO, message))

    def warning(self, message: str) -> None:
        self.logs.append(Log(logging.WARNING, message))

    @property
    def drop_reasons(self) -> list[str]:
        return [d.reason for d in self.drops]
