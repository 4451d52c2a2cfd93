"""Every error the command line reports is one line on stderr: `error: <what>`, never a usage box.

Typer's own parsing errors (a flag that takes an integer given `abc`, an unknown option, a value out
of an option's range) and the settings refused by `config.validate` come out the same way as the
library's errors do, so a user, a script and a test can read any refusal from one line.
"""

from __future__ import annotations

import sys
from typing import Any

import typer
from typer.core import TyperGroup

# Typer carries its own copy of click: its exceptions are found from one Typer re-exports.
ClickException: type[Exception] = next(
    c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException"
)


class SettingError(ClickException):  # type: ignore[misc, valid-type]
    """A setting given on the command line is outside its domain; the message names its flag."""

    exit_code = 2


class OneLineErrors(TyperGroup):
    """The app's group: parsing and usage errors as one line, with the command's --help to read."""

    def main(  # type: ignore[override]
        self,
        args: Any = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except ClickException as error:
            typer.echo(f"error: {describe(error)}", err=True)
            sys.exit(error.exit_code)  # type: ignore[attr-defined]
        except typer.Abort:
            typer.echo("aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


def describe(error: Exception) -> str:
    """One line for a click error: its message, and for a usage error where to read the usage."""
    message = " ".join(error.format_message().split())  # type: ignore[attr-defined]
    context = getattr(error, "ctx", None)
    if isinstance(error, SettingError) or context is None:
        return message
    return f"{message} (see '{context.command_path} --help')"
