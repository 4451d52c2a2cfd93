"""Every command line of the README's "Common jobs" block is a tested path: training commands run
with a tiny budget, sweeps are planned (`--dry-run`: the file loads and names its runs), and the
reading commands run on a store of tiny runs; nothing is written outside a throw-away folder."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from cli_runs import TINY
from typer.testing import CliRunner

from prefmorl_cli.cli.app import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
#: Commands with a runs folder of their own: `--runs-dir` points them at the throw-away store.
WITH_RUNS_DIR = {"train", "eval", "runs", "sweep", "compare", "plot", "tensorboard"}
#: What a command may answer on a store of tiny runs that holds none of the runs it asks for (the
#: runs of a full sweep, two learner variants, TensorBoard events): the one line that says so.
MISSING_RUNS = (
    "no finished runs in",
    "neither a run id in",
    "matches none of the runs",  # a store of tiny runs holds no run of the paper's settings
    "ablations needs finished pmorl runs",
    "none of the named runs has TensorBoard events",
)


def readme_commands() -> list[str]:
    """The command lines of the "Common jobs" block, comments dropped, `a && b` as two commands."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"## Common jobs\n\n```sh\n(.*?)```", text, flags=re.S)
    assert block, "README.md has no Common jobs block"
    commands = []
    for line in block.group(1).splitlines():
        code = line.split(" #", 1)[0].strip()
        commands += [part.strip() for part in code.split("&&") if part.strip()]
    return commands


def as_tested(command: str, store: Path, other_tasks: Path, run_id: str, tmp: Path) -> list[str]:
    """The arguments the test gives `prefmorl` for one README command."""
    words = shlex.split(command)
    assert words[0] == ".venv/bin/prefmorl", command
    args = [str(ROOT / w) if w.startswith("sweeps/") else w for w in words[1:]]
    args = [run_id if w == "RUN" else w for w in args]
    for flag in ("--out", "--gif"):  # files the command writes go to the throw-away folder
        if flag in args:
            i = args.index(flag) + 1
            args[i] = str(tmp / args[i])
    if "--help" in args:
        return args
    command_name = args[0]
    if command_name == "train":
        task_of_its_own = "--env" in args or "--task" in args
        args = [*args, *TINY, "--runs-dir", str(other_tasks if task_of_its_own else store)]
    elif command_name == "sweep":
        args = [*args, "--dry-run", "--runs-dir", str(store)]
    elif command_name == "bench":
        args = [*args, "--help"]  # minutes at any budget that means something; `make bench` runs it
    elif command_name in WITH_RUNS_DIR:
        args = [*args, "--runs-dir", str(store)]
    return args


@pytest.mark.long
def test_every_command_of_the_readmes_common_jobs_runs_or_says_which_runs_it_lacks(tmp_path):
    pytest.importorskip("mo_gymnasium")
    pytest.importorskip("minigrid")
    pytest.importorskip("tensorboard")
    commands = readme_commands()
    assert len(commands) >= 20
    store, other_tasks = tmp_path / "runs", tmp_path / "other"
    # The training lines first, so that the reading lines find runs (RUN is the first one trained).
    trains = [c for c in commands if shlex.split(c)[1] == "train"]
    for command in [*trains, *[c for c in commands if c not in trains]]:
        run_ids = (
            sorted(p.name for p in store.iterdir() if not p.name.startswith(".")) if store.exists() else []
        )
        args = as_tested(command, store, other_tasks, run_ids[0] if run_ids else "RUN", tmp_path)
        result = runner.invoke(app, args, env={"COLUMNS": "200"})
        output = " ".join(result.output.split())
        assert result.exception is None or isinstance(result.exception, SystemExit), (
            command,
            result.exception,
        )
        if result.exit_code != 0:
            assert any(reason in output for reason in MISSING_RUNS), f"{command}\n{result.output[-2000:]}"
            assert len([line for line in result.output.splitlines() if line.strip()]) <= 2, result.output
    assert (tmp_path / "fig3a.pdf").is_file() and (tmp_path / "episode.gif").is_file()
    # pmorl, dqn, tuned and the paper's W; the --tensorboard line names the first run again (tiny,
    # same settings).
    assert len([p for p in store.iterdir() if not p.name.startswith(".")]) == 4
    assert len([p for p in other_tasks.iterdir() if not p.name.startswith(".")]) == 2  # Lunar Lander, DoorKey
