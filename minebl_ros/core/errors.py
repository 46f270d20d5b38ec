"""The package's error base class, and the expected "no result" outcome kept apart from it.

Every error raised on purpose (bad input, bad configuration, a fault the package can name) derives
from ``MineblError``; each module's own error also keeps the built-in class callers have always
caught (``ValueError`` for bad values, ``LookupError`` for TF lookups, ``RuntimeError`` for a process
that failed), so ``except ValueError`` around a call keeps working.

``NoResult`` is not an error: a frame with too few anchors, nothing identified, or a target out of
reach is what the robot meets every day. It is neither a ``MineblError`` nor a ``ValueError``, so a
handler of errors never swallows it and a handler of "nothing this frame" never swallows a fault.
"""

from __future__ import annotations


class MineblError(Exception):
    """Base of every error the package raises on purpose."""


class NoResult(Exception):  # noqa: N818 - an outcome, not an error
    """No result this frame, for a reason that is part of normal operation (``reason``: a short code)."""

    def __init__(self, message: str, reason: str = "no_result") -> None:
        super().__init__(message)
        self.reason = reason
