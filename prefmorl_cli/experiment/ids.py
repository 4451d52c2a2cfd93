"""Run ids, `[<task>-]<method>-obj<n>-g<gamma>-s<seed>-<hash8>`: from a hash of the config's identity."""

from __future__ import annotations

import json
import re
from hashlib import sha256
from typing import Any

from prefmorl_cli.config import TrainConfig
from prefmorl_cli.experiment.errors import StoreError
from prefmorl_cli.tasks import find_task, identity, resolve, task_label

#: A safe folder name: letters, digits, - _ . and no leading dot.
SAFE_ID = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,199}")
#: The form of the ids `run_id_for` derives, on any task: `[<task>-]<method>-obj<n>-g<gamma>-s<seed>-<hash>`.
DERIVED_ID = re.compile(r"(?:[A-Za-z0-9_.-]+-)?(?:pmorl|dqn|expert)-obj\d+-g[0-9.e+-]+-s\d+-[0-9a-f]{8}")


def run_id_for(config: TrainConfig) -> str:
    """A readable, deterministic id: `{method}-obj{n}-g{gamma}-s{seed}-{hash8}`.

    `n` is the number of objectives the learner sees and `hash8` the first 8 hex digits of the
    sha256 of the canonical JSON of the config's identity (every field that can change a result),
    so the same config always gets the same id and two configs that could differ in their results
    get different ones.
    """
    return derived_id(resolve(config))  # what a config leaves open is the task's: the id is of what runs


def derived_id(config: TrainConfig) -> str:
    """`run_id_for` of a config whose task settings are filled in (a manifest's), without the task."""
    hash8 = config_hash(config)[:8]
    n = len(config.objective_indices)
    # A task's runs start with its label, so that a listing tells them apart, unless the task's ids
    # were made before there were other tasks (`Task.id_prefix`).
    known = find_task(config.task.name)
    if known is not None and not known.id_prefix:
        task = ""
    else:
        task = re.sub(r"[^A-Za-z0-9_.-]", "_", task_label(config)) + "-"
    return f"{task}{config.method}-obj{n}-g{config.dqn.gamma}-s{config.seed}-{hash8}"


def config_hash(config: TrainConfig) -> str:
    """The sha256 (hex) of the canonical JSON of the config's identity (every field that can change a
    result); a run id ends with its first 8 digits, and a manifest stores it whole."""
    return hash_of(identity(config))


def hash_of(data: dict[str, Any]) -> str:
    canonical = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return sha256(canonical.encode()).hexdigest()


def check_run_id(run_id: str) -> None:
    """Refuse ids that are not a safe folder name: letters, digits, - _ . and no leading dot."""
    if not isinstance(run_id, str) or not SAFE_ID.fullmatch(run_id):
        raise StoreError(
            f"invalid run id {run_id!r}: use letters, digits, '-', '_' and '.', not starting with a dot"
        )
