"""The command line through Typer's test runner."""

from __future__ import annotations

import json
import typing

import pandas as pd
import pytest
from typer.testing import CliRunner

from prefmorl_cli import __version__
from prefmorl_cli.cli.app import app
from prefmorl_cli.config import PAPER_LEARNER

runner = CliRunner()


def test_version_prints_the_package_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output


def test_help_lists_the_commands():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0 and "bench" in result.output


def test_bench_env_prints_steps_per_second_for_every_configuration():
    result = runner.invoke(app, ["bench", "env", "--steps", "2048"])
    assert result.exit_code == 0, result.output
    for name in ("gymnasium.make", "unwrapped", "DeliveryVectorEnv"):
        assert name in result.output
    assert "1024" in result.output and "steps/s" in result.output


def test_bench_env_prints_a_markdown_table_that_no_terminal_width_wraps():
    result = runner.invoke(
        app, ["bench", "env", "--steps", "2048", "--format", "markdown"], env={"COLUMNS": "40"}
    )
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    table = [line for line in lines if line.startswith("|")]
    assert table[0] == "| env | N | steps | seconds | steps/s | x gymnasium.make |"
    assert table[1] == "|---|---|---|---|---|---|"
    assert len(table) == 2 + 5  # made, unwrapped, and the batched env at N = 1, 64, 1024
    assert all(line.count("|") == 7 for line in table)
    assert table[-1].startswith("| DeliveryVectorEnv | 1024 |")


@pytest.mark.parametrize("command", [["env"], ["train"], ["sb3"]])
def test_bench_refuses_an_unknown_format_before_timing_anything(command, monkeypatch):
    from prefmorl_cli import bench

    def never(*args, **kwargs):
        raise AssertionError("timed although the format was bad")

    for name in ("bench_env", "bench_train", "bench_sb3"):
        monkeypatch.setattr(bench, name, never)
    result = runner.invoke(app, ["bench", *command, "--format", "html"], env={"COLUMNS": "200"})
    assert result.exit_code == 2  # Typer's usage error, before the command runs
    assert "Invalid value for '--format'" in result.output
    assert "'html' is not one of 'table', 'markdown'" in result.output
    assert "Traceback" not in result.output


TINY = [
    "--steps",
    "3000",
    "--num-envs",
    "4",
    "--eval-every",
    "1500",
    "--eval-episodes",
    "6",
    "--learning-starts",
    "500",
    "--hidden",
    "16,16",
    "--batch-size",
    "32",
    "--w-hidden",
    "8,8",
    "--w-episodes-per-round",
    "4",
    "--w-updates-per-round",
    "2",
]


def train_tiny(runs_dir, *args: str):
    return runner.invoke(app, ["train", *TINY, "--runs-dir", str(runs_dir), *args])


def test_train_stores_a_run_and_prints_its_summary_and_folder(tmp_path):
    result = train_tiny(
        tmp_path, "--method", "pmorl", "--objectives", "3", "--gamma", "0.9", "--name", "first"
    )
    assert result.exit_code == 0, result.output
    assert "run folder" in result.output and "deliveries" in result.output
    run = tmp_path / "first"
    for name in ("manifest.json", "episodes.parquet", "weights.parquet", "evals.parquet", "checkpoint.pt"):
        assert (run / name).is_file(), name
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "finished" and manifest["config"]["dqn"]["hidden"] == [16, 16]
    assert manifest["config"]["learner"]["updates_per_round"] == 2


def test_every_setting_has_an_option_with_its_default_in_help():
    result = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    for flag in (
        "--gamma",
        "--objectives",
        "--steps",
        "--seed",
        "--target-update-interval",
        "--w-top-k",
        "--env-battery-capacity",
        "--runs-dir",
        "--name",
    ):
        assert flag in result.output, flag


def test_a_finished_run_is_skipped_and_leaves_its_files_untouched(tmp_path):
    assert train_tiny(tmp_path, "--method", "dqn", "--name", "same").exit_code == 0
    before = (tmp_path / "same" / "manifest.json").read_text()
    again = train_tiny(tmp_path, "--method", "dqn", "--name", "same")
    assert again.exit_code == 0 and "already finished" in again.output
    assert (tmp_path / "same" / "manifest.json").read_text() == before
    redone = train_tiny(tmp_path, "--method", "dqn", "--name", "same", "--overwrite")
    assert redone.exit_code == 0 and "already finished" not in redone.output
    assert (
        json.loads((tmp_path / "same" / "manifest.json").read_text())["created"]
        != json.loads(before)["created"]
    )


def test_a_name_holding_another_config_is_refused_unless_overwrite(tmp_path):
    assert train_tiny(tmp_path, "--method", "dqn", "--name", "same").exit_code == 0
    before = (tmp_path / "same" / "manifest.json").read_text()
    refused = train_tiny(tmp_path, "--method", "dqn", "--name", "same", "--gamma", "0.8")
    assert refused.exit_code == 1 and "another config" in refused.output
    assert "Traceback" not in refused.output
    assert (tmp_path / "same" / "manifest.json").read_text() == before
    assert (
        train_tiny(tmp_path, "--method", "dqn", "--name", "same", "--gamma", "0.8", "--overwrite").exit_code
        == 0
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--method", "sarsa"], "'sarsa' is not one of 'pmorl', 'dqn', 'expert'"),
        (["--backend", "jax"], "Invalid value for '--backend'"),
        (["--w-retention", "lifo"], "Invalid value for '--w-retention'"),
        (["--objectives", "4"], "objectives"),
        (["--gamma", "0"], "gamma"),
        (["--gamma", "1.5"], "gamma"),
        (["--steps", "-5"], "steps"),
    ],
)
def test_bad_settings_give_one_line_errors_and_create_nothing(tmp_path, args, message):
    wide = {"COLUMNS": "200"}
    result = runner.invoke(app, ["train", "--runs-dir", str(tmp_path / "runs"), *args], env=wide)
    assert result.exit_code != 0
    assert message in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_unwritable_runs_folder_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = train_tiny(blocker / "runs", "--method", "dqn")
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "cannot write" in result.output


def test_eval_runs_the_stored_agent_and_refuses_a_non_run_folder(tmp_path):
    assert train_tiny(tmp_path, "--method", "pmorl", "--name", "agent").exit_code == 0
    result = runner.invoke(app, ["eval", "agent", "--runs-dir", str(tmp_path), "--episodes", "5"])
    assert result.exit_code == 0, result.output
    assert "deliveries" in result.output and "5 episodes" in result.output
    missing = runner.invoke(app, ["eval", str(tmp_path / "nowhere"), "--runs-dir", str(tmp_path)])
    assert missing.exit_code == 1 and "Traceback" not in missing.output


def test_eval_renders_an_episode_in_the_terminal_and_as_a_gif(tmp_path):
    assert train_tiny(tmp_path, "--method", "dqn", "--name", "agent").exit_code == 0
    gif = tmp_path / "episode.gif"
    result = runner.invoke(
        app,
        [
            "eval",
            "agent",
            "--runs-dir",
            str(tmp_path),
            "--episodes",
            "2",
            "--render",
            "ansi",
            "--gif",
            str(gif),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "battery=" in result.output
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


@pytest.mark.long
def test_runs_lists_every_run_and_compare_and_plot_read_them(tmp_path):
    for method, seed in (("pmorl", "0"), ("pmorl", "1"), ("dqn", "0"), ("dqn", "1")):
        assert train_tiny(tmp_path, "--method", method, "--seed", seed).exit_code == 0
    listing = runner.invoke(app, ["runs", "--runs-dir", str(tmp_path)], env={"COLUMNS": "200"})
    assert listing.exit_code == 0 and listing.output.count("finished") == 4
    csv = runner.invoke(app, ["compare", "--runs-dir", str(tmp_path), "--format", "csv"])
    assert csv.exit_code == 0, csv.output
    lines = csv.output.strip().splitlines()
    assert lines[0].startswith("method,objectives,gamma,variant,seeds") and len(lines) == 3
    assert lines[0].endswith(",pct_of_planner")
    markdown = runner.invoke(app, ["compare", "--runs-dir", str(tmp_path), "--format", "markdown"])
    assert markdown.exit_code == 0 and markdown.output.startswith("| method")
    for figure in ("fig3a", "fig3b", "weights"):
        out = tmp_path / f"{figure}.png"
        plotted = runner.invoke(app, ["plot", figure, "--runs-dir", str(tmp_path), "--out", str(out)])
        assert plotted.exit_code == 0, plotted.output
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_refuses_an_unknown_figure_with_a_usage_error_naming_the_choices(tmp_path):
    result = runner.invoke(app, ["plot", "fig9", "--runs-dir", str(tmp_path)], env={"COLUMNS": "200"})
    assert result.exit_code == 2 and "'fig9' is not one of 'fig3a', 'fig3b'" in result.output
    assert "Traceback" not in result.output and not any(tmp_path.iterdir())


def test_the_plot_choices_are_the_figures_compare_draws():
    from prefmorl_cli.analysis.compare import FIGURES
    from prefmorl_cli.cli.app import Figure

    assert typing.get_args(Figure) == (*FIGURES, "all")


def _literal_fields() -> list[tuple[str, tuple]]:
    """(flag, choices) of every config field typed as a Literal, found from the dataclasses."""
    from prefmorl_cli.cli.options import flags

    return [
        ("--" + f.param.replace("_", "-"), typing.get_args(f.hint))
        for f in flags()
        if typing.get_origin(f.hint) is typing.Literal
    ]


def test_help_lists_the_choices_of_every_enumerated_option():
    fields = dict(_literal_fields())
    assert {"--method", "--backend", "--w-backend", "--w-weight-inputs", "--w-retention"} <= set(fields)
    assert fields["--objectives"] == (1, 2, 3)
    train = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    assert train.exit_code == 0
    for flag, choices in fields.items():
        line = next(line for line in train.output.splitlines() if f" {flag} " in line)
        assert "<" + "|".join(str(c) for c in choices) + ">" in line, line
    for command, shown in (
        (["compare"], "<table|long|csv|markdown>"),
        (["runs"], "<table|long|csv|markdown>"),
        (["sweep"], "<local|ray>"),
        (["eval"], "<none|ansi>"),
        (["plot"], "<fig3a|fig3b|weights|ablations|helpers|all>"),
        (["bench", "train"], "<table|markdown>"),
    ):
        result = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"})
        assert result.exit_code == 0 and shown in result.output, command


def test_help_shows_the_presets_as_choices_and_flags_as_flags():
    from prefmorl_cli.config import PRESETS

    train = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    assert train.exit_code == 0
    lines = train.output.splitlines()
    preset = next(line for line in lines if " --preset " in line)
    assert "<" + "|".join(PRESETS) + ">" in preset and "<str>" not in preset
    for flag in ("--overwrite", "--help", "--double-dqn"):
        line = next(line for line in lines if f" {flag} " in line)
        assert "<bool>" not in line, line
    assert "<bool>" not in train.output
    assert "<int>" in next(line for line in lines if " --seed " in line)  # options with a value keep theirs


def test_choice_options_hand_the_config_the_plain_values_it_had_before(tmp_path, monkeypatch):
    from prefmorl_cli.config import TrainConfig, with_settings
    from prefmorl_cli.experiment import runner as run_module
    from prefmorl_cli.experiment.store import run_id_for
    from prefmorl_cli.tasks import resolve

    seen = []

    def record(config, *args, **kwargs):
        seen.append(config)
        raise ValueError("recorded")

    monkeypatch.setattr(run_module, "train_and_store", record)
    args = ["--method", "expert", "--objectives", "2", "--backend", "torch", "--w-backend", "numpy"]
    args += ["--w-weight-inputs", "state", "--w-retention", "fifo", "--w-comparison", "primary"]
    result = runner.invoke(app, ["train", "--runs-dir", str(tmp_path), *args])
    assert result.exit_code == 1 and "recorded" in result.output
    expected = with_settings(
        TrainConfig(),
        {"method": "expert", "task.helpers": (1,), "dqn.backend": "torch", "learner.backend": "numpy",
         "learner.weight_inputs": "state", "learner.retention": "fifo", "learner.comparison": "primary"},
    )  # fmt: skip
    (config,) = seen
    assert config == resolve(expected) and type(config.method) is str and config.task.helpers == (1,)
    assert run_id_for(config) == run_id_for(expected)
    # The expert's weights, not given, are the task's over the 2 objectives it was given.
    assert config.expert_weights == (1.0, 0.5) and config.objective_indices == (0, 1)


def test_same_seed_gives_the_same_stored_metrics(tmp_path):
    assert train_tiny(tmp_path, "--method", "pmorl", "--name", "a").exit_code == 0
    assert train_tiny(tmp_path, "--method", "pmorl", "--name", "b").exit_code == 0
    for table in ("episodes.parquet", "weights.parquet", "evals.parquet"):
        a = pd.read_parquet(tmp_path / "a" / table)
        b = pd.read_parquet(tmp_path / "b" / table)
        assert len(a) > 0 and a.equals(b), table


def test_a_run_that_fails_is_marked_failed_with_its_error(tmp_path, monkeypatch):
    import prefmorl_cli.experiment.runner as runner_module

    def explode(config, **kwargs):
        raise ValueError("the learner diverged")

    monkeypatch.setattr(runner_module, "train", explode)
    result = train_tiny(tmp_path, "--method", "dqn", "--name", "broken")
    assert result.exit_code == 1 and "the learner diverged" in result.output
    assert "Traceback" not in result.output
    manifest = json.loads((tmp_path / "broken" / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "the learner diverged" in manifest["error"]
    assert "explode" in (tmp_path / "broken" / "error.log").read_text()  # the traceback is kept
    listing = runner.invoke(app, ["runs", "--runs-dir", str(tmp_path)], env={"COLUMNS": "200"})
    assert "failed" in listing.output


def test_compare_and_plot_refuse_a_named_bad_run_unless_skip_bad(tmp_path, monkeypatch):
    import prefmorl_cli.experiment.runner as runner_module

    assert train_tiny(tmp_path, "--method", "dqn", "--name", "good").exit_code == 0
    assert train_tiny(tmp_path, "--method", "pmorl", "--name", "torn").exit_code == 0
    (tmp_path / "torn" / "evals.parquet").write_bytes(b"torn by a crash")
    monkeypatch.setattr(runner_module, "train", lambda config, **kwargs: 1 / 0)
    train_tiny(tmp_path, "--method", "dqn", "--gamma", "0.8", "--name", "broken")
    for command in (["compare"], ["plot", "fig3b", "--out", str(tmp_path / "f.png")]):
        for bad, message in (("broken", "failed, not finished"), ("torn", "evals.parquet is corrupt")):
            refused = runner.invoke(app, [*command, "good", bad, "--runs-dir", str(tmp_path)])
            assert refused.exit_code == 1 and message in refused.output and "--skip-bad" in refused.output
            assert "Traceback" not in refused.output
            kept = runner.invoke(app, [*command, "good", bad, "--runs-dir", str(tmp_path), "--skip-bad"])
            assert kept.exit_code == 0, kept.output
            assert "left out" in kept.output
    # Without names, the bad runs are left out and counted; the good one is compared.
    every = runner.invoke(app, ["compare", "--runs-dir", str(tmp_path), "--no-planner"])
    assert every.exit_code == 0 and "1 unfinished and 1 corrupt" in every.output
    listing = runner.invoke(app, ["runs", "--runs-dir", str(tmp_path)], env={"COLUMNS": "250"})
    assert listing.exit_code == 0 and "corrupt" in listing.output and "failed" in listing.output


def test_eval_planner_needs_no_run_and_plays_the_same_seeded_episodes(tmp_path):
    result = runner.invoke(app, ["eval", "--planner", "--episodes", "10", "--seed", "5"])
    assert result.exit_code == 0, result.output
    assert "planner" in result.output and "10 episodes from seed 5" in result.output
    assert "crashed before t=90" in result.output
    nothing = runner.invoke(app, ["eval", "--runs-dir", str(tmp_path)])
    assert nothing.exit_code == 1 and "--planner" in nothing.output


def test_plot_all_draws_every_figure_into_the_figures_folder(tmp_path):
    assert train_tiny(tmp_path, "--method", "pmorl", "--name", "learned").exit_code == 0
    assert train_tiny(tmp_path, "--method", "dqn", "--name", "baseline").exit_code == 0
    result = runner.invoke(app, ["plot", "all", "--runs-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    for name in ("fig3a", "fig3b", "weights"):
        assert (tmp_path / "figures" / f"{name}.png").stat().st_size > 1000, name
    refused = runner.invoke(app, ["plot", "all", "--runs-dir", str(tmp_path), "--out", "x.png"])
    assert refused.exit_code == 1 and "--out names one file" in refused.output


def test_bench_sb3_prints_both_trainers_on_the_same_budget():
    pytest.importorskip("stable_baselines3")
    result = runner.invoke(app, ["bench", "sb3", "--steps", "1000", "--episodes", "4"])
    assert result.exit_code == 0, result.output
    assert "stable-baselines3 DQN" in result.output and "prefmorl dqn" in result.output


@pytest.fixture(scope="module")
def short_bench():
    """One real `bench_train` of 2,000 steps with 2 members, shared by the tests that read it (it
    starts five training processes)."""
    from prefmorl_cli.bench import bench_train

    return bench_train(steps=2_000, members=2)


@pytest.mark.long
@pytest.mark.xdist_group("bench")  # with the other user of the module's `short_bench`
def test_bench_train_prints_speed_memory_and_where_the_time_goes(short_bench, monkeypatch):
    from prefmorl_cli import bench

    asked = []
    monkeypatch.setattr(bench, "bench_train", lambda **kwargs: asked.append(kwargs) or short_bench)
    result = runner.invoke(
        app, ["bench", "train", "--steps", "2000", "--members", "2"], env={"COLUMNS": "250"}
    )
    assert result.exit_code == 0, result.output
    assert asked == [{"steps": 2_000, "seed": 0, "members": 2}]
    for text in ("pmorl, 1 seed", "dqn, 1 seed", "pmorl, 2 seeds together", "env steps/s/core", "w_fit"):
        assert text in result.output, text
    # The floor under each job, and the make-reproduce job's products one by one.
    for text in (
        "products-only",
        "matrix products of 'pmorl, 2 seeds together'",
        "W fit forward 1",
        "us per env step",
    ):
        assert text in result.output, text


@pytest.mark.long
@pytest.mark.xdist_group("bench")
def test_bench_train_shares_cover_the_wall_time(short_bench):
    from prefmorl_cli.bench import PHASES

    results = short_bench
    assert [r.name for r in results] == [
        "pmorl, 1 seed",
        "dqn, 1 seed",
        "pmorl, 2 seeds together",
        "dqn, 2 seeds together",
        "pmorl, 2 seeds together, --w-backend numpy",
    ]
    assert [r.members for r in results] == [1, 1, 2, 2, 2]
    for r in results:
        assert r.seconds > 0 and r.peak_rss_mb > 50
        assert set(r.shares) == set(PHASES) and all(v >= 0 for v in r.shares.values())
        assert sum(r.shares.values()) == pytest.approx(1.0)
    assert all(results[i].shares["w_fit"] > 0 for i in (0, 2, 4))
    assert results[1].shares["w_fit"] == results[3].shares["w_fit"] == 0  # dqn fits no W
    for r in results:
        assert r.products and 0 < r.product_seconds < r.seconds
        assert r.ceiling == pytest.approx(r.members * r.steps / r.product_seconds)
        fits_w = any(p.name.startswith("W fit") for p in r.products)
        assert fits_w == r.name.startswith("pmorl")
        # Acting stacks the members; 2,000 steps end before learning starts, so there is no Q update.
        assert {p.stack for p in r.products if p.name.startswith("Q act")} >= {r.members}
        assert not any(p.name.startswith("Q online") for p in r.products)


def test_a_preset_sets_the_flags_not_given_and_a_given_flag_overrides_it(tmp_path, monkeypatch):
    from prefmorl_cli import config

    monkeypatch.setitem(config.PRESETS, "fast", {"dqn.n_step": 3, "seed": 5, "learner.top_k": 7})
    result = train_tiny(tmp_path, "--preset", "fast", "--seed", "2", "--name", "p")
    assert result.exit_code == 0, result.output
    stored = json.loads((tmp_path / "p" / "manifest.json").read_text())["config"]
    assert stored["dqn"]["n_step"] == 3 and stored["learner"]["top_k"] == 7
    assert stored["seed"] == 2  # given on the command line
    assert stored["dqn"]["hidden"] == [16, 16]  # TINY's flag, given as well


def test_an_unknown_preset_is_a_one_line_error(tmp_path):
    result = train_tiny(tmp_path, "--preset", "nope")
    assert result.exit_code != 0 and "unknown preset 'nope'" in result.output
    assert not any(tmp_path.iterdir())


def test_compare_and_plot_take_the_runs_of_a_sweep_file(tmp_path):
    for method in ("pmorl", "dqn"):
        assert train_tiny(tmp_path, "--method", method).exit_code == 0
    spec = tmp_path / "only-dqn.toml"
    flags = dict(zip(TINY[::2], TINY[1::2], strict=True))
    spec.write_text(
        "[base]\n"
        f'method = "dqn"\ntotal_steps = {flags["--steps"]}\nnum_envs = {flags["--num-envs"]}\n'
        f"eval_every = {flags['--eval-every']}\neval_episodes = {flags['--eval-episodes']}\n"
        f"dqn.learning_starts = {flags['--learning-starts']}\ndqn.hidden = [16, 16]\n"
        f"dqn.batch_size = {flags['--batch-size']}\nlearner.hidden = [8, 8]\n"
        f"learner.episodes_per_round = 4\nlearner.updates_per_round = 2\n"
    )
    args = ["--runs-dir", str(tmp_path), "--sweep", str(spec), "--no-planner", "--format", "csv"]
    result = runner.invoke(app, ["compare", *args])
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.strip().splitlines() if not line.startswith("method")]
    assert len(rows) == 1 and rows[0].startswith("dqn,")
    missing = runner.invoke(
        app, ["compare", "--runs-dir", str(tmp_path), "--sweep", str(tmp_path / "no.toml")]
    )
    assert missing.exit_code == 1 and "no such sweep file" in missing.output


#: A run of a few hundred steps, named by a preset so that its variant is short.
#: A preset of the paper's W (as tuned and wide are), so that pmorl and dqn runs of it share its name.
TINY_PRESET = {
    **PAPER_LEARNER,
    "total_steps": 400, "num_envs": 4, "eval_every": 400, "eval_episodes": 2, "dqn.learning_starts": 100,
    "dqn.hidden": (8,), "dqn.batch_size": 16, "learner.hidden": (8,), "learner.episodes_per_round": 2,
    "learner.updates_per_round": 1,
}  # fmt: skip
NARROW = {"COLUMNS": "80"}


def _train_preset(runs_dir, *args: str) -> None:
    for method in ("pmorl", "dqn"):
        result = runner.invoke(
            app, ["train", "--preset", "tiny", "--method", method, "--runs-dir", str(runs_dir), *args]
        )
        assert result.exit_code == 0, result.output


def test_runs_and_compare_at_80_columns_in_a_pipe_print_whole_run_ids_and_variants(tmp_path, monkeypatch):
    from prefmorl_cli import config

    monkeypatch.setitem(config.PRESETS, "tiny", TINY_PRESET)
    _train_preset(tmp_path, "--n-step", "3", "--w-top-k", "50")
    ids = sorted(path.name for path in tmp_path.iterdir() if not path.name.startswith("."))
    variant = "tiny + dqn.n_step=3, learner.top_k=50"
    listing = runner.invoke(app, ["runs", "--runs-dir", str(tmp_path)], env=NARROW, terminal_width=80)
    assert listing.exit_code == 0, listing.output
    lines = listing.output.splitlines()
    for run_id in ids:
        assert f"run         {run_id}" in lines  # too wide for a table: one block per run
    assert lines.count(f"variant     {variant}") == 2 and lines.count("status      finished") == 2
    compared = runner.invoke(app, ["compare", "--runs-dir", str(tmp_path)], env=NARROW, terminal_width=80)
    assert compared.exit_code == 0, compared.output
    lines = compared.output.splitlines()
    assert {"method        pmorl", "method        dqn"} <= set(lines)
    assert lines.count(f"variant       {variant}") == 2


def test_runs_and_compare_that_fit_80_columns_are_tables_no_line_wider(tmp_path, monkeypatch):
    from prefmorl_cli import config

    monkeypatch.setitem(config.PRESETS, "tiny", TINY_PRESET)
    _train_preset(tmp_path)
    ids = sorted(path.name for path in tmp_path.iterdir() if not path.name.startswith("."))
    for command in ("runs", "compare"):
        result = runner.invoke(app, [command, "--runs-dir", str(tmp_path)], env=NARROW, terminal_width=80)
        assert result.exit_code == 0, result.output
        lines = result.output.splitlines()
        assert max(len(line) for line in lines) <= 80
        header = next(line.split() for line in lines if line.split()[:1] in (["run"], ["method"]))
        assert "variant" in header  # a table with its header, not one block per row
        rows = [line.split() for line in lines if line.split()[:1] in (["pmorl"], ["dqn"]) or "-obj" in line]
        assert len(rows) == 2 and all("tiny" in row for row in rows)
    listing = runner.invoke(app, ["runs", "--runs-dir", str(tmp_path)], env=NARROW).output.splitlines()
    for run_id in ids:
        method = run_id.split("-")[0]
        assert [run_id, "finished", method, "tiny", "400"] in [line.split()[:5] for line in listing]


def test_runs_writes_csv_and_markdown_for_machines(tmp_path, monkeypatch):
    from prefmorl_cli import config

    monkeypatch.setitem(config.PRESETS, "tiny", TINY_PRESET)
    _train_preset(tmp_path)
    csv = runner.invoke(app, ["runs", "--runs-dir", str(tmp_path), "--format", "csv"], env=NARROW)
    frame = pd.read_csv(pd.io.common.StringIO(csv.output))
    assert sorted(frame["run_id"]) == sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert set(frame["status"]) == {"finished"} and set(frame["variant"]) == {"tiny"}
    assert set(frame["steps"]) == {400} and set(frame["objectives"]) == {1, 3}
    markdown = runner.invoke(app, ["runs", "--runs-dir", str(tmp_path), "--format", "markdown"], env=NARROW)
    lines = markdown.output.splitlines()
    assert lines[0] == "| run | status | method | variant | objectives | gamma | seed | steps | deliveries |"
    assert len(lines) == 4 and all(line.count("|") == 10 for line in lines)
