"""The best-fixed baseline: chosen on validation episodes, reported on evaluation episodes."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from prefmorl_cli.agents.dqn import DQN
from prefmorl_cli.analysis.compare import (
    best_fixed_candidates,
    choose_best_fixed,
    compare_runs,
    is_validation,
    legend,
)
from prefmorl_cli.cli.app import app
from prefmorl_cli.config import EVALUATION_SEED, VALIDATION_SEED, DQNConfig, TrainConfig
from prefmorl_cli.envs.delivery import N_ACTIONS, OBS_DIM
from prefmorl_cli.experiment.store import create_run
from prefmorl_cli.tasks.delivery import env_config
from prefmorl_cli.training.evaluation import evaluate

runner = CliRunner()
SMALL = DQNConfig(hidden=(8,))


def _candidate(runs_dir, weights, seed, validation, gamma=0.9, eval_seed=VALIDATION_SEED):
    """A finished expert run with a random Q-network and a chosen validation score."""
    config = TrainConfig(
        method="expert",
        expert_weights=weights,
        seed=seed,
        eval_seed=eval_seed,
        eval_episodes=20,
        dqn=dataclasses.replace(SMALL, gamma=gamma),
    )
    torch.manual_seed(1_000 * seed + int(100 * sum(weights)))
    return _finished(runs_dir, config, validation)


def test_best_fixed_picks_the_best_mean_validation_score_among_weightings_with_every_seed(tmp_path):
    pool = [
        _candidate(tmp_path, (1.0, 0.0, 0.0), 0, 2.0),
        _candidate(tmp_path, (1.0, 0.0, 0.0), 1, 2.0),
        _candidate(tmp_path, (1.0, 0.5, 0.0), 0, 5.0),
        _candidate(tmp_path, (1.0, 0.5, 0.0), 1, 1.0),  # mean 3.0: the best with both seeds
        _candidate(tmp_path, (1.0, 1.0, 1.0), 0, 9.0),  # one seed only: not eligible
    ]
    table = best_fixed_candidates(pool)
    assert table["weights"].tolist()[:2] == [(1.0, 0.5, 0.0), (1.0, 0.0, 0.0)]
    assert table["eligible"].tolist() == [True, True, False]
    (choice,) = choose_best_fixed(pool)
    assert choice.weights == (1.0, 0.5, 0.0) and choice.validation == 3.0 and choice.candidates == 2
    assert [run.config.seed for run in choice.runs] == [0, 1]


def test_best_fixed_scores_the_chosen_agents_on_the_evaluation_episodes_not_the_validation_ones(
    tmp_path, monkeypatch
):
    from prefmorl_cli.experiment.runner import load_agent
    from prefmorl_cli.training import evaluation

    pool = [_candidate(tmp_path, (1.0, 0.25, 0.1), seed, 4.0) for seed in (0, 1)]
    seeds = []

    played = evaluation.evaluate_episodes

    def recording(policy, env, episodes, seed):
        seeds.append((episodes, seed))
        return played(policy, env, episodes, seed)

    monkeypatch.setattr(evaluation, "evaluate_episodes", recording)
    (choice,) = choose_best_fixed(pool)
    assert seeds == [(20, EVALUATION_SEED)] * 2
    for run, reported in zip(choice.runs, choice.scores, strict=True):
        agent, _ = load_agent(run)
        assert (
            reported
            == evaluate(agent.greedy, env_config(run.config.task.env_kwargs), 20, EVALUATION_SEED).deliveries
        )


def test_best_fixed_chooses_once_per_setting(tmp_path):
    pool = [
        _candidate(tmp_path, (1.0, 0.0, 0.0), 0, 2.0, gamma=0.9),
        _candidate(tmp_path, (1.0, 0.5, 0.0), 0, 1.0, gamma=0.9),
        _candidate(tmp_path, (1.0, 0.0, 0.0), 0, 1.0, gamma=0.8),
        _candidate(tmp_path, (1.0, 0.5, 0.0), 0, 2.0, gamma=0.8),
    ]
    chosen = {choice.gamma: choice.weights for choice in choose_best_fixed(pool)}
    assert chosen == {0.9: (1.0, 0.0, 0.0), 0.8: (1.0, 0.5, 0.0)}


def test_expert_runs_on_evaluation_episodes_are_not_candidates(tmp_path):
    run = _candidate(tmp_path, (1.0, 0.5, 0.5), 0, 7.0, eval_seed=EVALUATION_SEED)
    assert not is_validation(run.config)
    assert choose_best_fixed([]) == []


@pytest.fixture
def trained_pool(tmp_path):
    """Tiny trained runs: a dqn baseline (two seeds) and two weightings x two seeds on validation."""
    tiny = ["--steps", "600", "--eval-every", "600", "--eval-episodes", "10", "--hidden", "8",
            "--learning-starts", "100", "--batch-size", "32", "--runs-dir", str(tmp_path)]  # fmt: skip
    for seed in ("0", "1"):
        assert runner.invoke(app, ["train", *tiny, "--method", "dqn", "--seed", seed]).exit_code == 0
        for weights in ("1,0,0", "1,0.5,0.5"):
            args = ["--method", "expert", "--expert-weights", weights, "--eval-seed", str(VALIDATION_SEED)]
            result = runner.invoke(app, ["train", *tiny, *args, "--seed", seed])
            assert result.exit_code == 0, result.output
    return tmp_path


def test_compare_folds_the_validation_runs_into_one_best_fixed_row(trained_pool):
    table = compare_runs(trained_pool, group_by=["method", "objectives", "gamma"], planner=False)
    assert table["method"].tolist() == ["best-fixed", "dqn"]
    assert table.set_index("method").loc["best-fixed", "seeds"] == 2
    told = []
    compare_runs(trained_pool, group_by=["method"], planner=False, say=told.append)
    assert len(told) == 1 and "chosen among 2 weightings" in told[0]


def test_best_fixed_is_reported_on_fresh_seeds_when_there_are_some_and_marked_when_not(tmp_path):
    for seed, (good, bad) in enumerate([(6.0, 2.0), (7.0, 3.0)]):
        _candidate(tmp_path, (1.0, 0.1, 1.0), seed, good)
        _candidate(tmp_path, (1.0, 0.5, 0.5), seed, bad)
    # Only the grid: its own seeds, re-evaluated on the evaluation episodes, and marked as chosen there.
    grid = compare_runs(tmp_path, group_by=["method"], planner=False, baseline=("method", "best-fixed"))
    assert grid["method"].tolist() == ["best-fixed"] and grid["selected_on"].tolist() == ["best-fixed"]
    assert "best-fixed on seeds 0-1 and eval_seed 2000000" in " ".join(legend(grid))
    # A pmorl run on the validation episodes is no candidate: a row of its own, scored there.
    config = TrainConfig(method="pmorl", seed=3, eval_seed=VALIDATION_SEED, eval_episodes=20, dqn=SMALL)
    _finished(tmp_path, config, 4.5)
    rows = compare_runs(
        tmp_path, group_by=["method", "variant"], planner=False, baseline=("method", "best-fixed")
    )
    assert rows.set_index("method").loc["pmorl", "mean"] == 4.5 and len(rows) == 2
    # The chosen weighting on seeds 5-7, evaluated on the evaluation episodes: those are the row.
    for seed, score in zip((5, 6, 7), (5.0, 5.5, 6.5), strict=True):
        _candidate(tmp_path, (1.0, 0.1, 1.0), seed, score, eval_seed=EVALUATION_SEED)
    _candidate(tmp_path, (1.0, 0.5, 0.5), 8, 9.0, eval_seed=EVALUATION_SEED)  # another weighting stays expert
    told = []
    table = compare_runs(
        tmp_path, group_by=["method"], planner=False, baseline=("method", "best-fixed"), say=told.append
    ).set_index("method")
    assert table.loc["best-fixed", "seeds"] == 3 and table.loc["best-fixed", "mean"] == pytest.approx(17 / 3)
    assert table.loc["best-fixed", "selected_on"] == "" and table.loc["expert", "mean"] == 9.0
    assert any("on seeds 5-7, which its choice did not see" in line for line in told)


def test_compare_metric_compares_another_column_of_the_final_evaluation_and_refuses_an_unknown_one(
    trained_pool,
):
    from prefmorl_cli.experiment.store import open_run

    table = compare_runs(trained_pool, group_by=["method"], planner=False, metric="crash_rate")
    dqn = [open_run(p) for p in trained_pool.iterdir() if p.name.startswith("dqn")]
    crashes = sorted(run.manifest["summary"]["crash_rate"] for run in dqn)
    assert table.set_index("method").loc["dqn", "mean"] == pytest.approx(sum(crashes) / len(crashes))
    with pytest.raises(ValueError, match="--metric 'return'"):  # the benchmark's evaluations hold no returns
        compare_runs(trained_pool, group_by=["method"], planner=False, metric="return")
    with pytest.raises(ValueError, match="--metric 'nope' is in no run's final evaluation"):
        compare_runs(trained_pool, group_by=["method"], planner=False, metric="nope")


def test_compare_without_best_fixed_lists_every_weighting_with_its_validation_score(trained_pool):
    result = runner.invoke(
        app,
        ["compare", "--runs-dir", str(trained_pool), "--no-best-fixed", "--no-planner", "--format", "csv",
         "--group-by", "method,expert_weights"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    rows = result.output.strip().splitlines()[1:]
    assert sorted(row.split(",")[0] for row in rows) == ["dqn", "expert", "expert"]


def test_figures_leave_out_the_validation_runs(trained_pool, monkeypatch):
    from prefmorl_cli.analysis import figures as plots
    from prefmorl_cli.analysis.compare import make_figure

    drawn = {}

    def capture(curves, planner=None, score=None, protocol=None):
        drawn["labels"] = set(curves["label"])
        return plots.Figure()

    monkeypatch.setattr(plots, "fig3a", capture)
    monkeypatch.setattr(plots, "save_figure", lambda figure, path: None)
    make_figure("fig3a", trained_pool, out=trained_pool / "f.png")
    assert drawn["labels"] == {"dqn (delivery only)"}


def test_variant_names_the_settings_that_differ_from_the_defaults_or_the_preset(monkeypatch):
    from prefmorl_cli import config
    from prefmorl_cli.analysis.compare import variant
    from prefmorl_cli.config import LearnerConfig

    assert variant(TrainConfig(method="dqn", seed=3, dqn=DQNConfig(gamma=0.7))) == "paper"
    paper = LearnerConfig(top_k=50, weight_output="sigmoid", tie_break="everywhere")
    changed = TrainConfig(dqn=DQNConfig(n_step=3), learner=paper)
    assert variant(changed) == "dqn.n_step=3, learner.top_k=50"
    # Variants are named against the paper's W, so the defaults' own W is named by its preset.
    assert variant(TrainConfig()) == "unfarmable"
    assert variant(TrainConfig(learner=LearnerConfig(top_k=50))) == "unfarmable + learner.top_k=50"
    assert (
        variant(TrainConfig(method="expert", expert_weights=(1.0, 0.1, 0.0))) == "expert_weights=[1, 0.1, 0]"
    )
    monkeypatch.setitem(config.PRESETS, "fast", {"dqn.n_step": 3, "learner.top_k": 50})
    assert variant(changed) == "fast"
    assert variant(dataclasses.replace(changed, seed=4, dqn=DQNConfig(n_step=3, gamma=0.8))) == "fast"


def test_a_baseline_trained_with_a_preset_is_named_by_it_though_the_presets_w_settings_do_not_apply():
    from prefmorl_cli.analysis.compare import variant
    from prefmorl_cli.config import PRESETS, preset_settings, with_settings

    assert "learner.helper_weight_max" in PRESETS["tuned"]
    for method in ("pmorl", "dqn", "expert"):
        assert variant(with_settings(TrainConfig(method=method), preset_settings("tuned"))) == "tuned"
    wide = with_settings(TrainConfig(), preset_settings("wide"))
    assert variant(wide) == "wide"  # pmorl with the wide network only is not "tuned"
    # A dqn run with the wide network is the dqn of both presets; it is named by the first, "tuned".
    assert variant(with_settings(TrainConfig(method="dqn"), preset_settings("wide"))) == "tuned"


def test_a_preset_with_more_settings_is_named_as_the_largest_preset_it_contains_plus_the_rest():
    from prefmorl_cli.analysis.compare import variant
    from prefmorl_cli.config import preset_settings, with_settings

    tuned = with_settings(TrainConfig(), preset_settings("tuned"))
    more = with_settings(tuned, {"learner.segment_length": 10, "dqn.n_step": 3})
    assert variant(more) == "tuned + dqn.n_step=3, learner.segment_length=10"
    wide = with_settings(TrainConfig(), {**preset_settings("wide"), "learner.helper_weight_max": 2.0})
    assert variant(wide) == "wide + learner.helper_weight_max=2"
    # A setting that contradicts every preset leaves the plain list.
    other = with_settings(
        TrainConfig(),
        {**preset_settings("paper"), "dqn.hidden": (256, 256), "learner.helper_weight_max": 4.0},
    )
    assert variant(other) == "dqn.hidden=[256, 256], learner.helper_weight_max=4"


def test_curves_give_runs_of_other_settings_lines_of_their_own(trained_pool):
    from prefmorl_cli.analysis.compare import curves, select_runs

    labels = set(curves(select_runs(trained_pool, []))["label"])
    # Every run here shares the tiny budget; only the validation episodes set some apart.
    assert labels == {
        "dqn (delivery only)",
        "expert (1, 0, 0), eval_seed=2000000",
        "expert (1, 0.5, 0.5), eval_seed=2000000",
    }


def test_a_preset_is_marked_selected_on_the_seeds_it_was_chosen_on_on_either_episode_set():
    from prefmorl_cli.analysis.compare import selected_on
    from prefmorl_cli.config import PRESET_SELECTION, preset_settings, with_settings

    def config(preset, seed, **more):
        return with_settings(TrainConfig(), {**preset_settings(preset), "seed": seed, **more})

    assert PRESET_SELECTION["tuned"].seeds == (0, 1, 2, 3, 4) == PRESET_SELECTION["wide"].seeds
    assert [selected_on(config("tuned", seed)) for seed in (0, 4, 5, 9)] == ["tuned", "tuned", "", ""]
    # The validation episodes its choice was checked on flatter it as much as the evaluation ones.
    assert selected_on(config("tuned", 3, eval_seed=VALIDATION_SEED)) == "tuned"
    # A config built on a preset carries its choice.
    assert [selected_on(config("wide", seed)) for seed in (4, 5)] == ["wide", ""]
    assert selected_on(config("tuned", 1, **{"dqn.prioritized_replay": True})) == "tuned"
    # Other episodes, another method or no preset: not chosen there.
    assert selected_on(config("tuned", 0, eval_seed=EVALUATION_SEED + 1)) == ""
    assert selected_on(config("tuned", 0, method="dqn")) == ""
    assert selected_on(config("paper", 0)) == ""


def _finished(runs_dir, config, deliveries):
    """A run that reads back as finished: empty tables, an untrained agent (from torch's current
    seed) and a chosen score."""
    from prefmorl_cli.experiment.store import RUN_TABLES, SCHEMAS

    run = create_run(runs_dir, config)
    for name in RUN_TABLES:
        run.write_table(name, SCHEMAS[name].empty_table().to_pandas())
    run.save_checkpoint({"dqn": DQN(OBS_DIM, N_ACTIONS, config.dqn).state_dict(), "weights": None})
    run.mark_finished({"deliveries": deliveries})
    return run


def _tuned_store(runs_dir, seeds):
    """Finished (untrained) runs with chosen scores: pmorl and dqn with the `tuned` preset on `seeds`."""
    from prefmorl_cli.config import preset_settings, with_settings

    for seed, score in zip(seeds, (8.0, 9.0, 8.5), strict=True):
        for method, deliveries in (("pmorl", score), ("dqn", score - 3.0)):
            settings = {**preset_settings("tuned"), "seed": seed, "method": method}
            _finished(runs_dir, with_settings(TrainConfig(), settings), deliveries)


def test_compare_marks_and_footnotes_a_row_reported_on_the_seeds_its_preset_was_chosen_on(tmp_path):
    _tuned_store(tmp_path / "chosen", (0, 1, 2))
    _tuned_store(tmp_path / "fresh", (5, 6, 7))
    args = ["--no-planner", "--format", "markdown", "--group-by", "method,variant"]
    chosen = runner.invoke(app, ["compare", "--runs-dir", str(tmp_path / "chosen"), *args])
    fresh = runner.invoke(app, ["compare", "--runs-dir", str(tmp_path / "fresh"), *args])
    assert chosen.exit_code == 0 and fresh.exit_code == 0, chosen.output + fresh.output
    rows = {line.split(" | ")[0]: line for line in chosen.output.splitlines() if line.startswith("| ")}
    # The pmorl runs were chosen on; the preset's dqn baseline was not (the study chose for pmorl).
    assert "| tuned | 3 \N{DAGGER} |" in rows["| pmorl"] and "| tuned | 3 |" in rows["| dqn"]
    assert "\N{DAGGER} has runs on the seeds its preset or weighting was chosen on" in chosen.output
    assert "tuned on seeds 0-4 and eval_seed 1000000 and 2000000" in chosen.output
    assert "\N{DAGGER}" not in fresh.output and "| 3 |" in fresh.output
    # csv: the preset is named in a column of its own.
    csv = runner.invoke(
        app, ["compare", "--runs-dir", str(tmp_path / "chosen"), *args[:1], "--format", "csv"]
    )
    header, *lines = csv.output.strip().splitlines()
    column = header.split(",").index("selected_on")
    assert sorted(line.split(",")[column] for line in lines) == ["", "tuned"]


def test_compare_prints_t_welch_and_improvement_intervals_and_says_so(tmp_path):
    from scipy import stats

    _tuned_store(tmp_path, (5, 6, 7))
    result = runner.invoke(
        app, ["compare", "--runs-dir", str(tmp_path), "--no-planner", "--format", "markdown"]
    )
    assert result.exit_code == 0, result.output
    header = result.output.splitlines()[0]
    assert header == "| method | objectives | gamma | variant | seeds | mean | iqm | diff_vs_dqn | P(>dqn) |"
    (row,) = [line for line in result.output.splitlines() if line.startswith("| pmorl")]
    scores, baseline = [8.0, 9.0, 8.5], [5.0, 6.0, 5.5]
    mean = stats.ttest_1samp(scores, 0.0).confidence_interval()
    diff = stats.ttest_ind(scores, baseline, equal_var=False).confidence_interval()
    z2 = stats.norm.ppf(0.975) ** 2
    assert (
        f"8.50 [{mean.low:.2f}, {mean.high:.2f}]" in row and f"3.00 [{diff.low:.2f}, {diff.high:.2f}]" in row
    )
    assert f"1.00 [{3 / (3 + z2):.2f}, 1.00]" in row  # every tuned run beats every dqn run
    assert "mean: Student-t; diff_vs_dqn: Welch" in result.output and "iqm: no interval" in result.output


def test_compare_of_pmorl_runs_alone_prints_the_table_without_differences_and_says_why(tmp_path):
    _tuned_store(tmp_path, (5, 6, 7))
    for dqn in tmp_path.glob("dqn-*"):
        shutil.rmtree(dqn)
    result = runner.invoke(
        app, ["compare", "--runs-dir", str(tmp_path), "--no-planner", "--format", "markdown"]
    )
    assert result.exit_code == 0, result.output
    header = next(line for line in result.output.splitlines() if line.startswith("| method"))
    assert header == "| method | objectives | gamma | variant | seeds | mean | iqm |"
    assert "no method=dqn run among these runs, so no differences are shown" in " ".join(
        result.output.split()
    )
    # A baseline the user names that matches nothing stays an error.
    named = runner.invoke(app, ["compare", "--runs-dir", str(tmp_path), "--baseline", "method=dqn"])
    assert named.exit_code != 0 and "--baseline method=dqn matches none of the runs" in named.output


def test_a_designers_weighting_is_labelled_by_what_it_is_and_another_by_its_weights():
    pytest.importorskip("minigrid")
    from types import SimpleNamespace

    from prefmorl_cli.analysis.compare import curve_labels
    from prefmorl_cli.config import TaskConfig
    from prefmorl_cli.tasks import resolve

    doorkey = TaskConfig(name="minigrid-doorkey")
    designer = resolve(TrainConfig(method="expert", task=doorkey))
    other = dataclasses.replace(designer, expert_weights=(1.0, 0.5))
    labels = curve_labels([SimpleNamespace(config=designer), SimpleNamespace(config=other)])
    assert labels[0].startswith("expert (MiniGrid's reward)") and labels[1].startswith("expert (1, 0.5)")
    delivery = curve_labels([SimpleNamespace(config=TrainConfig(method="expert"))])
    assert delivery == ["expert (1, 0.5, 0.5)"]  # the paper's expert is named by its weights, as published


def test_summary_metric_sums_every_objectives_return_for_return_and_reads_other_columns_as_they_are():
    pytest.importorskip("minigrid")
    from prefmorl_cli.analysis.compare import summary_metric
    from prefmorl_cli.config import TaskConfig

    config = TrainConfig(task=TaskConfig(name="minigrid-doorkey"))
    summary = {"return_goal": 0.5, "return_key": 1.0, "return_door": 2.0, "return_minigrid_reward": 0.25,
               "success_rate": 0.5}  # fmt: skip
    assert summary_metric(summary, config, "return") == pytest.approx(3.75)
    assert summary_metric(summary, config) == 0.5  # the task's score: its success rate
    assert summary_metric(summary, config, "return_door") == 2.0
    assert np.isnan(summary_metric({"return_goal": 1.0}, config, "return"))


def test_the_lunar_landers_return_weighs_the_engines_power_as_gymnasiums_lunar_lander_does():
    pytest.importorskip("mo_gymnasium")
    pytest.importorskip("Box2D")
    from prefmorl_cli.analysis.compare import summary_metric
    from prefmorl_cli.config import TaskConfig

    config = TrainConfig(task=TaskConfig(name="gym", env_id="mo-lunar-lander-v3"))
    summary = {"return_landing": 100.0, "return_shaping": 50.0, "return_main_fuel": -100.0,
               "return_side_fuel": -100.0}  # fmt: skip
    assert summary_metric(summary, config, "return") == pytest.approx(100 + 50 - 30 - 3)


def test_fixed_weightings_of_a_task_are_variants_and_its_own_weighting_is_not():
    from prefmorl_cli.analysis.compare import variant
    from prefmorl_cli.config import TaskConfig
    from prefmorl_cli.tasks import resolve

    task = TaskConfig(name="minigrid-doorkey", env_kwargs={"size": 5})
    designer = resolve(TrainConfig(method="expert", task=task))
    assert "expert_weights" not in variant(designer)  # MiniGrid's reward: the task's own
    both = dataclasses.replace(task, helpers=(1, 2))
    grid = [
        resolve(TrainConfig(method="expert", expert_weights=w, task=both))
        for w in ((1.0, 0.2, 0.2), (1.0, 1.0, 0.2))
    ]
    names = [variant(config) for config in grid]
    # `compare --no-best-fixed` lists a grid's weightings as rows of their own, never one pooled row.
    assert names == ["expert_weights=[1, 0.2, 0.2]", "expert_weights=[1, 1, 0.2]"]
