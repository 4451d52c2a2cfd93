"""The Python API: the example of docs/api.md runs as written, and bad input is refused."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from prefmorl_cli import config as cfg
from prefmorl_cli.api import PrefMORL, setting_path

ROOT = Path(__file__).resolve().parents[1]


def python_blocks(markdown: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", markdown, flags=re.S)


def test_the_docs_example_trains_on_its_own_env_reaches_the_goal_and_stores_a_run(tmp_path):
    (code,) = python_blocks((ROOT / "docs" / "api.md").read_text(encoding="utf-8"))
    script = tmp_path / "example.py"
    script.write_text(code, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "goal reached: 1.0" in done.stdout  # the corridor is deterministic: all or nothing
    assert "acts the same: True" in done.stdout  # PrefMORL.load of the saved run
    (run,) = (tmp_path / "runs").iterdir()
    assert run.name.startswith("corridor-pmorl-obj2-") and (run / "manifest.json").is_file()
    assert {p.name for p in run.glob("*.parquet")} == {"episodes.parquet", "weights.parquet", "evals.parquet"}


def test_setting_names_resolve_to_their_one_field_and_ambiguity_is_refused():
    assert setting_path("learning_starts") == "dqn.learning_starts"
    assert setting_path("episodes_per_round") == "learner.episodes_per_round"
    assert setting_path("dqn.hidden") == "dqn.hidden"
    with pytest.raises(ValueError, match="ambiguous: say dqn.hidden or learner.hidden"):
        setting_path("hidden")
    with pytest.raises(ValueError, match="unknown setting 'nope'"):
        setting_path("nope")


def test_a_scalar_reward_env_is_refused_before_training():
    import gymnasium as gym

    with pytest.raises(ValueError, match="scalar reward"):
        PrefMORL(lambda: gym.make("CartPole-v1"), name="cartpole-scalar")


def test_evaluate_before_learn_says_to_learn_first():
    model = PrefMORL("efficient-delivery", objectives=2)
    with pytest.raises(RuntimeError, match="learn"):
        model.evaluate()


@pytest.mark.parametrize(
    ("task", "settings"),
    [
        ("efficient-delivery", {"objectives": 3}),
        ("minigrid-doorkey", {"method": "expert"}),
        ("mo-lunar-lander-v3", {"num_envs": 2}),
    ],
)
def test_a_saved_and_loaded_model_acts_and_evaluates_exactly_as_the_one_that_saved_it(
    tmp_path, task, settings
):
    if task.startswith("mo-"):
        pytest.importorskip("mo_gymnasium")
    if task == "minigrid-doorkey":
        pytest.importorskip("minigrid")
    tiny = {
        "learning_starts": 64, "batch_size": 32, "buffer_size": 1_000, "dqn.hidden": (8,),
        "learner.hidden": (8,), "episodes_per_round": 2, "updates_per_round": 1, "eval_every": 400,
        "eval_episodes": 2,
    }  # fmt: skip
    model = PrefMORL(task, seed=3, **{**tiny, **settings}).learn(400)
    path = model.save(tmp_path / "runs")
    loaded = PrefMORL.load(path)
    assert loaded.config == model.config
    obs = np.random.default_rng(0).uniform(-1, 1, (64, obs_dim(model))).astype(np.float32)
    assert np.array_equal(loaded.predict(obs), model.predict(obs))
    assert np.array_equal(loaded.result.agent.q_values_numpy(obs), model.result.agent.q_values_numpy(obs))
    assert loaded.evaluate(episodes=3, seed=7) == model.evaluate(episodes=3, seed=7)
    assert loaded.score == model.score
    if model.result.learner is not None:  # W comes back too
        for key, value in model.result.learner.network.state_dict().items():
            assert torch.equal(loaded.result.learner.network.state_dict()[key], value), key
    for name, frame in model.frames().items():
        assert len(loaded.frames()[name]) == len(frame), name


def obs_dim(model: PrefMORL) -> int:
    return model.result.agent.online.linears()[0].in_features


def test_loading_a_missing_or_unfinished_run_is_refused(tmp_path):
    from prefmorl_cli.experiment.store import StoreError

    with pytest.raises(StoreError, match="does not exist"):
        PrefMORL.load(tmp_path / "nope")
    tiny = {
        "learning_starts": 64,
        "batch_size": 32,
        "dqn.hidden": (8,),
        "eval_every": 400,
        "eval_episodes": 2,
    }
    path = PrefMORL("efficient-delivery", method="dqn", **tiny).learn(400).save(tmp_path / "runs")
    manifest = json.loads((path / "manifest.json").read_text())
    (path / "manifest.json").write_text(json.dumps({**manifest, "status": "killed"}))
    with pytest.raises(ValueError, match="the run is killed, not finished"):
        PrefMORL.load(path)


def test_efficient_delivery_takes_primary_helpers_and_env_kwargs_as_every_task_does():
    model = PrefMORL("efficient-delivery", helpers=(1,), env_kwargs={"episode_length": 50, "size": 8})
    kwargs = {"episode_length": 50, "size": 8}
    assert model.config.task == cfg.TaskConfig(primary=0, helpers=(1,), env_kwargs=kwargs)
    # Its own spelling of them is the same run: `--objectives 2 --env-episode-length 50 --env-size 8`.
    spelled = PrefMORL("efficient-delivery", objectives=2, **{"env.episode_length": 50, "env.size": 8})
    assert spelled.config == model.config
    with pytest.raises(ValueError, match="task.primary must be 0 on Efficient Delivery"):
        PrefMORL("efficient-delivery", primary=1)
    with pytest.raises(ValueError, match="task.helpers must be one of Efficient Delivery's selections"):
        PrefMORL("efficient-delivery", helpers=(2,))
    with pytest.raises(ValueError, match="has no setting 'sise' on efficient-delivery"):
        PrefMORL("efficient-delivery", env_kwargs={"sise": 8})


def test_efficient_delivery_settings_are_refused_on_another_task_even_at_their_defaults():
    pytest.importorskip("minigrid")
    with pytest.raises(ValueError, match="objectives is Efficient Delivery's setting"):
        PrefMORL("minigrid-doorkey", objectives=3)
    with pytest.raises(ValueError, match="env.size is Efficient Delivery's setting"):
        PrefMORL("minigrid-doorkey", **{"env.size": 10})
    with pytest.raises(ValueError, match="task.env_kwargs.size must be one of 5, 6, 8, 16, got 1000000"):
        PrefMORL("minigrid-doorkey", env_kwargs={"size": 1_000_000})
