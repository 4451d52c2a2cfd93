"""A run's metrics as TensorBoard events: written while it trains, read back by TensorBoard's own
reader, the same numbers as the stored tables, and no change to the run itself."""

from __future__ import annotations

import builtins
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_runs import TINY, snapshot
from typer.testing import CliRunner

from prefmorl_cli.cli.app import app
from prefmorl_cli.experiment.store import open_run, to_wide

pytest.importorskip("tensorboard")
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

runner = CliRunner()
#: TINY with a run long enough for several W updates, evaluations and loss points.
WATCHED = [*TINY, "--steps", "2400", "--eval-every", "800", "--w-episodes-per-round", "4"]


def train(runs_dir: Path, *args: str) -> Path:
    result = runner.invoke(app, ["train", *WATCHED, "--runs-dir", str(runs_dir), *args])
    assert result.exit_code == 0, result.output
    (run,) = [p for p in runs_dir.iterdir() if not p.name.startswith(".")]
    return run


def scalars(folder: Path) -> dict[str, pd.Series]:
    """Every scalar tag of the event files in `folder`, as TensorBoard reads them: value by step."""
    events = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    events.Reload()
    return {
        tag: pd.Series([e.value for e in events.Scalars(tag)], index=[e.step for e in events.Scalars(tag)])
        for tag in events.Tags()["scalars"]
    }


def test_a_run_trained_with_tensorboard_shows_its_learning_curve_and_w_weights_as_stored(tmp_path):
    run = train(tmp_path, "--tensorboard")
    tags = scalars(run / "tensorboard")
    stored = open_run(run)
    evals = to_wide(stored.read_table("evals"), ["env_step"])
    curve = tags["eval/deliveries"]
    assert list(curve.index) == evals["env_step"].tolist() == [800, 1600, 2400]
    np.testing.assert_allclose(curve.to_numpy(), evals["deliveries"].to_numpy(), rtol=1e-6)
    weights = to_wide(stored.read_table("weights"), ["env_step", "update"])
    for helper in ("w_charging", "w_acceleration"):
        shown = tags[f"W/{helper}"]
        fired = weights[weights[helper].notna()]  # a helper that never fired in a round has no point
        assert len(shown) == len(fired) > 0
        np.testing.assert_allclose(shown.to_numpy(), fired[helper].to_numpy(), rtol=1e-6)
    episodes = stored.read_table("episodes")
    assert len(tags["episode/deliveries"]) == len(episodes)
    assert {"dqn/loss", "dqn/q_mean", "dqn/epsilon", "W/loss"} <= set(tags)
    assert "episode/env" not in tags and "episode/episode" not in tags  # ids are not metrics
    assert tags["dqn/epsilon"].is_monotonic_decreasing


def test_tensorboard_changes_neither_the_run_id_nor_what_the_run_stores(tmp_path):
    watched = train(tmp_path / "watched", "--tensorboard", "--seed", "4")
    plain = train(tmp_path / "plain", "--seed", "4")
    assert watched.name == plain.name and not (plain / "tensorboard").exists()
    for name in ("episodes", "weights", "evals"):
        pd.testing.assert_frame_equal(open_run(watched).read_table(name), open_run(plain).read_table(name))


def test_seeds_trained_together_each_write_their_own_events(tmp_path):
    from prefmorl_cli.cli.options import build_config, flags
    from prefmorl_cli.config import with_settings
    from prefmorl_cli.experiment.runner import train_and_store_many

    base = with_settings(
        build_config(flags(), {}, given=set()),
        {"total_steps": 1600, "num_envs": 4, "eval_every": 800, "eval_episodes": 2, "dqn.learning_starts": 64,
         "dqn.batch_size": 32, "dqn.hidden": (8,), "learner.hidden": (8,), "learner.episodes_per_round": 4,
         "learner.updates_per_round": 1, "tensorboard": True},
    )  # fmt: skip
    configs = [with_settings(base, {"seed": seed}) for seed in (0, 1)]
    outcomes = train_and_store_many(configs, tmp_path)
    assert [o.action for o in outcomes] == ["trained", "trained"]
    losses = [scalars(o.run.path / "tensorboard")["dqn/loss"] for o in outcomes]
    assert all(len(loss) > 0 for loss in losses) and not losses[0].equals(losses[1])


def test_without_the_tensorboard_package_the_flag_is_a_one_line_error_that_creates_nothing(
    tmp_path, monkeypatch
):
    real_import = builtins.__import__

    def no_tensorboard(name, *args, **kwargs):
        if name.startswith("torch.utils.tensorboard"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    runs_dir = tmp_path / "runs"
    before = snapshot(runs_dir)
    result = runner.invoke(app, ["train", *TINY, "--runs-dir", str(runs_dir), "--tensorboard"])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "pip install 'prefmorl[tensorboard]'" in " ".join(result.output.split())
    assert snapshot(runs_dir) == before


def test_the_tensorboard_command_names_the_event_folders_of_a_sweeps_runs(tmp_path):
    run = train(tmp_path / "runs", "--tensorboard")
    sweep = tmp_path / "one.toml"
    settings = dict(zip(WATCHED[::2], WATCHED[1::2], strict=True))
    del settings["--checkpoint-every"]
    sweep.write_text(
        'name = "one"\n[base]\ntensorboard = true\n'
        + "".join(f"{_path(flag)} = {_toml(value)}\n" for flag, value in settings.items())
        + '[[grid]]\nmethod = ["pmorl", "dqn"]\n'
    )
    result = runner.invoke(app, ["tensorboard", "--runs-dir", str(tmp_path / "runs"), "--sweep", str(sweep)])
    assert result.exit_code == 0, result.output
    assert f"tensorboard --logdir_spec {run.name}:{run / 'tensorboard'}" in result.output
    assert "1 of the 2 runs have no TensorBoard events" in " ".join(result.output.split())
    folder = runner.invoke(app, ["tensorboard", "--runs-dir", str(tmp_path / "runs")])
    assert folder.output.strip() == f"tensorboard --logdir {tmp_path / 'runs'}"


def _path(flag: str) -> str:
    from prefmorl_cli.cli.options import flags

    param = flag.removeprefix("--").replace("-", "_")
    found = next(f for f in flags() if f.param == param)
    return found.field if found.section is None else f"{found.section}.{found.field}"


def _toml(value: str) -> str:
    return f"[{value}]" if "," in value or value == "8" else value


def test_the_python_api_writes_events_under_tensorboard_log_as_it_learns(tmp_path):
    from prefmorl_cli.api import PrefMORL
    from prefmorl_cli.experiment.store import run_id_for

    model = PrefMORL(
        "efficient-delivery", tensorboard_log=tmp_path / "tb", learning_starts=64, batch_size=32,
        eval_every=400, eval_episodes=2, **{"dqn.hidden": (8,)},
    ).learn(800)  # fmt: skip
    tags = scalars(tmp_path / "tb" / run_id_for(model.config))
    assert list(tags["eval/deliveries"].index) == [400, 800] and len(tags["dqn/loss"]) > 0


def test_a_resumed_run_shows_each_point_once_the_stored_runs_curves(tmp_path):
    from prefmorl_cli.cli.options import build_config, flags
    from prefmorl_cli.config import with_settings
    from prefmorl_cli.experiment.runner import train_and_store

    config = with_settings(
        build_config(flags(), {}, given=set()),
        {"total_steps": 2400, "num_envs": 4, "eval_every": 800, "eval_episodes": 2, "checkpoint_every": 800,
         "dqn.learning_starts": 64, "dqn.batch_size": 32, "dqn.hidden": (8,), "learner.hidden": (8,),
         "learner.episodes_per_round": 4, "learner.updates_per_round": 1, "tensorboard": True},
    )  # fmt: skip

    def stop_after_the_second_checkpoint(step: int, metrics: dict) -> None:
        if step >= 1_800:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_and_store(config, tmp_path, progress=stop_after_the_second_checkpoint)
    outcome = train_and_store(config, tmp_path)
    assert outcome.action == "trained" and outcome.resumed_from == 1_600
    tags = scalars(outcome.run.path / "tensorboard")
    assert list(tags["eval/deliveries"].index) == [800, 1600, 2400]
    episodes = outcome.run.read_table("episodes")
    assert list(tags["episode/length"].index) == episodes["env_step"].tolist()
    assert tags["dqn/epsilon"].index.is_unique
