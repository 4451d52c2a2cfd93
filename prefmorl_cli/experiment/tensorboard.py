"""A run's metrics as TensorBoard events, written while it trains, for watching a long run.

With `tensorboard` set (`prefmorl train --tensorboard`, `tensorboard = true` in a sweep file), a run
writes `runs/<run id>/tensorboard/events.out.tfevents.*` as its records are made: every training
episode's columns (`episode/...`), every W update's loss, accuracy, pair counts and per-objective
weights (`W/...`), every evaluation (`eval/...`), and the DQN's loss, mean Q and epsilon every
`QUANTITIES_EVERY` env steps (`dqn/...`); the x axis is env steps. `tensorboard --logdir runs` shows
every run of a runs folder, and `prefmorl tensorboard --sweep FILE` prints the command that shows a
sweep's runs alone. The Parquet tables stay the store of record: the events are for watching, and a
run resumed from a checkpoint drops the events its earlier attempt wrote after that point
(TensorBoard's `purge_step`), so its curves are the run's as stored.

The writer is PyTorch's `torch.utils.tensorboard.SummaryWriter`, which needs the `tensorboard`
package: the optional extra `prefmorl[tensorboard]`, so that the base install stays small.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from prefmorl_cli.training.loop import Session

#: The folder of a run's event files, inside its run folder.
FOLDER = "tensorboard"
#: Env steps between two points of the DQN's loss, mean Q and epsilon (an update every few steps
#: would make event files larger than the run's tables).
QUANTITIES_EVERY = 1_000
#: The session's record lists, and the tag prefix each is written under.
RECORDS = (("episodes", "episode"), ("weight_updates", "W"), ("evals", "eval"))
#: Columns that say which record a row is (the x axis, an episode's number and env), not a metric.
IDS = frozenset({"env_step", "episode", "env", "update"})


class TensorBoardMissing(ValueError):
    """The `tensorboard` package is not installed (a setting that cannot be honoured here)."""


def require_tensorboard() -> None:
    """One-line TensorBoardMissing naming the extra unless the writer can be imported."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        raise TensorBoardMissing(
            "tensorboard: the package is not installed; pip install 'prefmorl[tensorboard]'"
        ) from None


class TensorBoardLog:
    """The `training.loop.LogFn` of one run: writes the records its session made since the last call.

    `start_step` is the env step the run resumes from (0: a new run); events the earlier attempt
    wrote at or after it are dropped, and records before it are not written again.
    """

    def __init__(self, folder: Path, start_step: int = 0) -> None:
        require_tensorboard()
        from torch.utils.tensorboard import SummaryWriter

        self.folder = Path(folder)
        self.writer = SummaryWriter(log_dir=str(self.folder), purge_step=start_step if start_step else None)
        self.start_step = start_step
        self._written = {name: 0 for name, _ in RECORDS}
        self._next_quantities = start_step
        self._updated = False

    def __call__(
        self, session: Session, epsilon: float, stats: Callable[[], dict[str, float]] | None
    ) -> None:
        for name, prefix in RECORDS:
            records = getattr(session.result, name)
            for record in records[self._written[name] :]:
                step = int(record["env_step"])
                if step < self.start_step:
                    continue  # the earlier attempt wrote it, and TensorBoard kept it
                for key, value in record.items():
                    if key not in IDS and _is_number(value):
                        self.writer.add_scalar(f"{prefix}/{key}", float(value), step)
            self._written[name] = len(records)
        step = session.env_steps
        first_update = stats is not None and not self._updated  # the loss's first point, not 1,000 later
        if step >= self._next_quantities or first_update:
            self._next_quantities = (step // QUANTITIES_EVERY + 1) * QUANTITIES_EVERY
            self.writer.add_scalar("dqn/epsilon", float(epsilon), step)
            for key, value in (stats() if stats is not None else {}).items():
                self.writer.add_scalar(f"dqn/{key}", float(value), step)
            self._updated = stats is not None

    def close(self) -> None:
        self.writer.close()


def _is_number(value: Any) -> bool:
    """A finite number TensorBoard can draw (bools count; NaN, a mean over no events, does not)."""
    try:
        return not isinstance(value, str) and math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def logdir_spec(folders: dict[str, Path]) -> str:
    """TensorBoard's `--logdir_spec` for the named runs' event folders: `name:path,name:path`."""
    return ",".join(f"{name}:{path / FOLDER}" for name, path in folders.items())
