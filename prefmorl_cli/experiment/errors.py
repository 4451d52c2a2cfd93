"""The run store's error: every failure a user can cause or meet there is one line naming the folder."""

from __future__ import annotations


class StoreError(Exception):
    """A run folder cannot be created, read or written; the message is one line and names the folder."""


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type's name when it has none)."""
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__
