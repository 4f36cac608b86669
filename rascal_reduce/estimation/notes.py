"""What a stage assumed or found, as data: the orchestrator issues it (faults.md, "No
silent fallbacks").

A stage returns its :class:`Note` s instead of warning itself, so that stages stay pure
and a worker process never warns: the parent issues them in stage order, each as a
``RascalWarning`` of its class and as a line of ``summary.json`` ``warnings``.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass

from rascal_reduce.core.errors import RascalWarning


@dataclass(frozen=True)
class Note:
    """A warning to issue: its class and its one-line message."""

    cls: type[RascalWarning]
    msg: str

    @property
    def line(self) -> str:
        """The ``summary.json`` ``warnings`` line: ``"<Class>: <message>"``."""
        return f"{self.cls.__name__}: {self.msg}"


def issue(notes: Iterable[Note], out: list[str]) -> None:
    """Issue each note as a warning of its class and record its line in ``out``."""
    for n in notes:
        out.append(n.line)
        warnings.warn(n.msg, n.cls, stacklevel=3)
