"""experiments/sb3_lunar_lander.py: SB3's DQN and prefmorl's designer row scored on the same episodes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from prefmorl_cli.experiment.runner import train_and_store
from prefmorl_cli.experiment.sweeps import load_sweep

ROOT = Path(__file__).resolve().parent.parent
pytest.importorskip("stable_baselines3")


def _script():
    spec = importlib.util.spec_from_file_location(
        "sb3_lunar_lander", ROOT / "experiments" / "sb3_lunar_lander.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _short_sweep(tmp_path: Path) -> Path:
    """The shipped sweep file with 1,000 env steps and 3 evaluation episodes, the designer row only."""
    text = (ROOT / "sweeps" / "mo-lunar-lander.toml").read_text()
    base = text[text.index("[base]") : text.index("# The designer")]
    base = base.replace("total_steps = [100_000, 300_000]", "total_steps = 1_000")
    base = base.replace("eval_episodes = 50", "eval_episodes = 3").replace(
        "seed = [0, 1, 2, 3, 4]", "seed = [0, 1]"
    )
    path = tmp_path / "short.toml"
    path.write_text(
        f'name = "short"\n{base}[[grid]]\nmethod = "expert"\nexpert_weights = [1, 1, 0.3, 0.03]\n'
    )
    return path


@pytest.mark.long
def test_sb3_and_the_designer_row_are_scored_on_the_same_episodes_in_one_table(tmp_path, capsys):
    script, sweep = _script(), _short_sweep(tmp_path)
    configs = script.designer_configs(1_000, sweep)
    assert [c.seed for c in configs] == [0, 1] and configs[0].dqn.double_dqn is False
    for config in configs:
        train_and_store(config, tmp_path / "runs")
    script.main(
        ["train", "--seeds", "0", "--steps", "1000", "--out", str(tmp_path / "sb3"), "--sweep", str(sweep)]
    )
    record = json.loads((tmp_path / "sb3" / "sb3-dqn-s0-1000.json").read_text())
    assert record["episodes"] == 3 and record["eval_seed"] == configs[0].eval_seed
    assert len(record["episode_gym_returns"]) == 3
    capsys.readouterr()
    script.main(
        [
            "table",
            "--sb3",
            str(tmp_path / "sb3"),
            "--runs-dir",
            str(tmp_path / "runs"),
            "--steps",
            "1000",
            "--sweep",
            str(sweep),
        ]
    )
    out = capsys.readouterr().out
    assert "| 0 |" in out and "| 1 | - | - |" in out  # seed 1: prefmorl's only
    assert "gym_return, prefmorl - SB3" in out and "over 2 seeds" in out
    script.main(["rows", "--runs-dir", str(tmp_path / "runs"), "--steps", "1000", "--sweep", str(sweep)])
    out = capsys.readouterr().out
    assert "| expert (1, 1, 0.3, 0.03) | 2 (" in out and "per seed" in out
    script.main(
        [
            "table",
            "--validation",
            "--runs-dir",
            str(tmp_path / "runs"),
            "--steps",
            "1000",
            "--sweep",
            str(sweep),
        ]
    )
    out = capsys.readouterr().out
    assert "validation episodes (env seeds 2,000,000 + i)" in out
    assert "| 0 | - | - |" in out and "prefmorl - SB3" not in out  # prefmorl's side only


def test_the_zoo_config_is_the_one_the_sweep_file_cites():
    script = _script()
    zoo = script.ZOO_DQN
    config = next(
        c for c in load_sweep(ROOT / "sweeps" / "mo-lunar-lander.toml").configs if c.method == "expert"
    )
    dqn = config.dqn
    assert (dqn.learning_rate, dqn.batch_size, dqn.buffer_size, dqn.gamma) == (
        zoo["learning_rate"],
        zoo["batch_size"],
        zoo["buffer_size"],
        zoo["gamma"],
    )
    assert dqn.target_update_interval == zoo["target_update_interval"]
    assert (dqn.exploration_fraction, dqn.epsilon_end) == (
        zoo["exploration_fraction"],
        zoo["exploration_final_eps"],
    )
    assert list(dqn.hidden) == zoo["policy_kwargs"]["net_arch"] and config.num_envs == 1
    # gradient_steps -1 with train_freq 4 on one env: one gradient step per env step.
    assert dqn.train_freq == 1 and zoo["gradient_steps"] == -1


@pytest.mark.long
def test_rows_choose_best_fixed_on_the_validation_episodes_and_report_it_on_the_evaluation_episodes(
    tmp_path, capsys
):
    import re

    script, sweep = _script(), _short_sweep(tmp_path)
    sweep.write_text(
        sweep.read_text()
        + '\n[[grid]]\nmethod = "expert"\neval_seed = 2_000_000\nexpert_weights = [[1, 1, 0, 0]]\n'
    )
    for config in load_sweep(sweep).configs:
        train_and_store(config, tmp_path / "runs")
    capsys.readouterr()
    script.main(["rows", "--runs-dir", str(tmp_path / "runs"), "--steps", "1000", "--sweep", str(sweep)])
    out = capsys.readouterr().out
    found = re.findall(r"best-fixed candidate \(([^)]*)\): validation return (\S+)", out)
    means = {weights: float(value) for weights, value in found}
    assert set(means) == {"1, 1, 0.3, 0.03", "1, 1, 0, 0"}
    chosen = max(means, key=means.get)
    assert f"| best-fixed: ({chosen}) † | 2 (" in out and "reported on the evaluation episodes" in out
