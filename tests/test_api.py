"""The Python API: the example of docs/api.md runs as written, and bad input is refused."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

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
