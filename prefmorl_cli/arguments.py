"""Checks of the arguments commands take besides a config: numbers, folders and output files.

Numbers are checked by the config's own domains (`config.Domain`), so that `eval --seed -1` and
`train --seed -1` are refused in the same words. Every check raises ValueError with one line that
starts with the argument's name as the caller gives it (a flag such as `--seed`, or a parameter name
for the Python API), before the command reads, trains or writes anything.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from prefmorl_cli.config import INT64_MAX, MAX_EPISODES, Domain, value_problem

#: The domain of each argument of the commands besides a config's settings, by parameter name
#: (its flag is `--` + the name with dashes): `check_arguments(seed=seed)` checks one.
ARGUMENTS: dict[str, tuple[type, Domain]] = {
    "seed": (int, Domain(ge=0, le=INT64_MAX)),
    "episodes": (int, Domain(ge=1, le=MAX_EPISODES)),
    "crash_before": (int, Domain(ge=1)),
    "workers": (int, Domain(ge=1, le=1024)),
    # horizon: the discounted objectives it solves, and the charge rewards added to them
    "gamma": (float, Domain(gt=0, lt=1)),
    "charge_weight": (float, Domain(ge=-100, le=100)),
    "charge_below": (int, Domain(ge=0)),
    # bench: env steps a case times, and the seeds trained together
    "steps": (int, Domain(ge=1_000, le=100_000_000)),
    "members": (int, Domain(ge=1, le=64)),
}


def check_arguments(**values: Any) -> None:
    """ValueError for the first of `values` outside its `ARGUMENTS` domain (a list: every item);
    None is "not given" and passes."""
    for name, value in values.items():
        kind, domain = ARGUMENTS[name]
        flag = "--" + name.replace("_", "-")
        for item in value if isinstance(value, list | tuple) else [value]:
            if item is not None:
                problem = value_problem(kind, domain, item)
                if problem:
                    raise ValueError(f"{flag} {problem}")


def check_argument(name: str, value: Any, kind: Any, **bounds: Any) -> None:
    """ValueError unless `value` is of type `kind` inside `Domain(**bounds)` (as config fields are)."""
    problem = value_problem(kind, Domain(**bounds), value)
    if problem:
        raise ValueError(f"{name} {problem}")


def check_folder(name: str, path: Path, must_exist: bool = False) -> None:
    """ValueError unless `path` is a folder (or, unless `must_exist`, may become one).

    A file, a symlink loop, a path through a file or an unreadable folder are each one line.
    """
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        if must_exist:
            raise ValueError(f"{name} {path} does not exist") from None
        return
    except OSError as exc:
        reason = "is a symlink loop" if exc.errno == errno.ELOOP else f"cannot be read ({exc.strerror})"
        if exc.errno == errno.ENOTDIR:
            reason = "is not a folder (a part of it is a file)"
        raise ValueError(f"{name} {path} {reason}") from None
    if not stat.S_ISDIR(mode):
        raise ValueError(f"{name} {path} is not a folder")


def check_output_file(name: str, path: Path, suffixes: Sequence[str], default_suffix: str = "") -> Path:
    """The file an output argument writes to, checked before any work: ValueError naming `name`
    for a folder, a suffix not in `suffixes` (an empty suffix becomes `default_suffix` when given,
    and the path returned says so), or a parent folder that cannot be made.

    The rule for every file a command writes: missing parent folders are made when the file is
    written (`ensure_parent`), as `--runs-dir` makes the runs folder; a parent that exists as a
    file, or a folder that cannot be created there, is refused here, and nothing is created then.
    """
    path = Path(path)
    if path.is_dir():
        example = path / f"out{default_suffix or suffixes[0]}"
        raise ValueError(f"{name} {path} is a folder; name a file in it, e.g. {example}")
    if path.suffix == "" and default_suffix:
        path = path.with_name(path.name + default_suffix)
    if path.suffix.lower() not in suffixes:
        raise ValueError(f"{name} must end in {', '.join(suffixes)}, got {path.name}")
    parent = path.parent if str(path.parent) else Path(".")
    check_folder(f"{name}: the folder", parent)
    existing = parent
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    check_folder(f"{name}: the folder", existing, must_exist=True)
    if not os.access(existing, os.W_OK | os.X_OK):
        what = "cannot be written to" if existing == parent else f"cannot be created in {existing}"
        raise ValueError(f"{name}: the folder {parent} {what}")
    return path


def ensure_parent(path: Path) -> Path:
    """Make the missing parent folders of an output file that `check_output_file` accepted."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return Path(path)
