"""Bad input never gets in: every case of the hostile probe is refused in one line, before runs/ is touched.

Each test runs one command through Typer's runner and checks the contract: a non-zero exit, exactly one
line of output naming the setting, no traceback, and the runs folder exactly as it was (same paths, same
modification times, so not even a lock file or a failed run folder is left behind).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from cli_runs import TINY, snapshot
from typer.testing import CliRunner

from prefmorl_cli.cli.app import app
from prefmorl_cli.experiment.store import list_runs

runner = CliRunner()


def refused(args: list[str], message: str, runs_dir: Path) -> str:
    """Run `prefmorl *args`; assert the contract and that the one line holds `message`."""
    before = snapshot(runs_dir)
    result = runner.invoke(app, args, env={"COLUMNS": "300"})
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code != 0, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    assert len(lines) == 1, result.output
    assert message in lines[0], lines[0]
    assert snapshot(runs_dir) == before
    return lines[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A runs folder holding one finished tiny pmorl run; tests copy it before they change it."""
    runs_dir = tmp_path_factory.mktemp("finished") / "runs"
    result = runner.invoke(app, ["train", *TINY, "--runs-dir", str(runs_dir)])
    assert result.exit_code == 0, result.output
    return runs_dir


@pytest.fixture
def runs(finished, tmp_path) -> Path:
    """A copy of the finished runs folder this test may change."""
    copy = tmp_path / "runs"
    shutil.copytree(finished, copy)
    return copy


def only_run(runs_dir: Path) -> Path:
    (folder,) = [p for p in runs_dir.iterdir() if not p.name.startswith(".")]
    return folder


def sweep_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    return path


# -- train: settings outside their domains, refused before a folder or lock exists ----------------


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--steps", str(10**30)], "--steps must be <= 10,000,000,000, got 1000000000000000000000000000000"),
        (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
        (["--eval-every", "0"], "--eval-every must be >= 1, got 0"),
        (["--w-holdout-fraction", "1.5"], "--w-holdout-fraction must be in [0, 1), got 1.5"),
        (["--epsilon-start", "2"], "--epsilon-start must be in [0, 1], got 2.0"),
        (["--tau", "0"], "--tau must be in (0, 1], got 0.0"),
        (["--learning-rate", "nan"], "--learning-rate must be a finite number, got nan"),
        (["--learning-rate", "inf"], "--learning-rate must be a finite number, got inf"),
        (
            ["--expert-weights", "1,nan,1"],
            "--expert-weights values must each be a finite number, got 1.0,nan,1.0",
        ),
        (["--eval-episodes", "0"], "--eval-episodes must be >= 1, got 0"),
        (["--learning-rate", "-1"], "--learning-rate must be > 0, got -1.0"),
        (["--buffer-size", "0"], "--buffer-size must be >= 1, got 0"),
        (["--hidden", "0,0"], "--hidden values must each be in [1, 4096], got 0,0"),
        (["--env-size", "0"], "--env-size must be in [3, 1000], got 0"),
        (
            ["--env-station", "20,20"],
            "--env-station must be a cell of the grid: row and col below --env-size (10)",
        ),
        (["--env-battery-capacity", "0"], "--env-battery-capacity must be >= 1, got 0"),
        (["--seed", "-1"], "--seed must be >= 0, got -1"),
        (["--learning-starts", "10"], "--learning-starts must be >= --batch-size (32), got 10"),
        (["--w-top-k", "301"], "--w-top-k must be <= --w-buffer-capacity (300), got 301"),
        (["--steps", "abc"], "Invalid value for '--steps'"),
    ],
    ids=lambda value: " ".join(value) if isinstance(value, list) else None,
)
def test_train_refuses_a_setting_outside_its_domain_before_touching_the_runs_folder(runs, flags, message):
    refused(["train", *TINY, "--runs-dir", str(runs), *flags], message, runs)


def test_train_refuses_a_bad_setting_into_a_missing_runs_folder_without_creating_it(tmp_path):
    runs_dir = tmp_path / "runs"
    refused(["train", "--runs-dir", str(runs_dir), "--learning-rate", "-1"], "--learning-rate", runs_dir)
    assert not runs_dir.exists()


def test_train_refuses_a_bad_setting_over_a_preset_naming_the_flag(runs):
    refused(["train", "--runs-dir", str(runs), "--preset", "tuned", "--hidden", "0"], "--hidden", runs)


# -- eval -----------------------------------------------------------------------------------------


def test_eval_refuses_a_negative_seed(runs):
    refused(["eval", str(only_run(runs)), "--seed", "-1"], "--seed must be >= 0, got -1", runs)


def test_eval_refuses_a_gif_under_a_file_and_creates_nothing(runs, tmp_path):
    (tmp_path / "a-file").write_text("x")
    gif = tmp_path / "a-file" / "dir" / "x.gif"
    refused(["eval", str(only_run(runs)), "--gif", str(gif)], "a part of it is a file", runs)
    assert (tmp_path / "a-file").read_text() == "x"


def test_eval_refuses_more_episodes_than_one_evaluation_plays(runs):
    refused(["eval", str(only_run(runs)), "--episodes", str(10**9)], "--episodes must be <= 100,000", runs)


# -- horizon --------------------------------------------------------------------------------------


def test_horizon_refuses_a_negative_seed(tmp_path):
    refused(["horizon", "--seed", "-1"], "--seed must be >= 0, got -1", tmp_path)


@pytest.mark.parametrize("weight", ["inf", "nan", "-inf"])
def test_horizon_refuses_a_non_finite_charge_weight_instead_of_iterating_forever(tmp_path, weight):
    refused(
        ["horizon", "--charge-weight", weight, "--charge-below", "6"], "--charge-weight must be", tmp_path
    )


def test_horizon_refuses_a_gamma_of_one_or_more(tmp_path):
    refused(["horizon", "--gamma", "1"], "--gamma must be in (0, 1), got 1.0", tmp_path)


def test_value_iteration_refuses_non_finite_inputs_and_gamma_too_close_to_one():
    from prefmorl_cli.envs.delivery import EnvConfig
    from prefmorl_cli.reference.horizon import solve

    for weight in (float("inf"), float("nan")):
        with pytest.raises(ValueError, match="charge_weight must be a finite number"):
            solve(EnvConfig(), 0.9, weight, 6)
    with pytest.raises(ValueError, match="needs up to .* value-iteration sweeps"):
        solve(EnvConfig(), 0.99999)


def test_value_iteration_stops_with_a_clear_error_at_its_iteration_cap(monkeypatch):
    from prefmorl_cli.envs.delivery import EnvConfig
    from prefmorl_cli.reference import horizon

    monkeypatch.setattr(horizon, "MAX_ITERATIONS", 3)
    with pytest.raises(ValueError, match="more than the 3 allowed"):
        horizon.solve(EnvConfig(size=3, battery_capacity=4, episode_length=10), 0.9)
    monkeypatch.setattr(horizon, "MAX_ITERATIONS", 200)
    monkeypatch.setattr(horizon._Game, "q_values", lambda self, values, rewards, discount: _growing(values))
    with pytest.raises(ValueError, match="did not converge in 200 sweeps"):
        horizon.solve(EnvConfig(size=3, battery_capacity=4, episode_length=10), 0.5)


def _growing(values):
    import numpy as np

    return np.stack([values + 1.0] * 4)


# -- sweep ----------------------------------------------------------------------------------------


def test_sweep_refuses_a_runs_dir_that_is_a_file(tmp_path):
    spec = sweep_file(tmp_path, "[base]\nseed = 0\n")
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    refused(["sweep", str(spec), "--runs-dir", str(blocker), "--dry-run"], "is not a folder", blocker)
    refused(["sweep", str(spec), "--runs-dir", str(blocker)], "is not a folder", blocker)


def test_sweep_refuses_a_runs_dir_that_is_a_symlink_loop(tmp_path):
    spec = sweep_file(tmp_path, "[base]\nseed = 0\n")
    loop = tmp_path / "loop"
    os.symlink(loop, loop)
    refused(["sweep", str(spec), "--runs-dir", str(loop)], "is a symlink loop", loop)


def test_sweep_refuses_zero_workers_instead_of_taking_every_core(runs, tmp_path):
    spec = sweep_file(tmp_path, "[base]\nseed = 0\n")
    refused(["sweep", str(spec), "--runs-dir", str(runs), "--workers", "0"], "--workers must be", runs)


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "no settings: give a [base] table and/or [[grid]] blocks"),
        ('name = "only a name"\n', "no settings: give a [base] table and/or [[grid]] blocks"),
        ('engine = "ray"\n', "unknown top-level key(s) engine; expected name, [base], [[grid]]"),
        ("[base]\ndqn.gamma = 1.5\n[[grid]]\nseed = 1\n", "[base]: dqn.gamma must be in (0, 1], got 1.5"),
        (
            "[[grid]]\nseed = 1\n[[grid]]\ndqn.batch_size = 0\n",
            "grid block 2: dqn.batch_size must be >= 1, got 0",
        ),
        ("[base]\nlearner.top_k = 500\n", "[base]: learner.top_k must be <= learner.buffer_capacity (300)"),
    ],
    ids=["zero-byte", "name-only", "unknown-key", "base-value", "block-value", "base-relation"],
)
def test_a_bad_sweep_file_is_refused_naming_the_file_the_block_and_the_setting(runs, tmp_path, text, message):
    spec = sweep_file(tmp_path, text)
    line = refused(["sweep", str(spec), "--runs-dir", str(runs)], message, runs)
    assert str(spec) in line


# -- plot, compare, runs --------------------------------------------------------------------------


def test_plot_refuses_an_out_that_is_a_folder(runs, tmp_path):
    refused(["plot", "fig3a", "--runs-dir", str(runs), "--out", str(tmp_path)], "is a folder", runs)


def test_plot_reports_the_file_it_wrote_when_out_has_no_suffix(runs, tmp_path):
    out = tmp_path / "figure"
    result = runner.invoke(app, ["plot", "fig3a", "--runs-dir", str(runs), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"wrote {out}.png" in " ".join(result.output.split()) and (tmp_path / "figure.png").is_file()
    assert not out.exists()


def test_plot_makes_the_missing_folders_of_its_out(runs, tmp_path):
    out = tmp_path / "missing" / "deeper" / "fig.png"
    result = runner.invoke(app, ["plot", "fig3a", "--runs-dir", str(runs), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.is_file() and [p.name for p in out.parent.iterdir()] == ["fig.png"]


def test_plot_refuses_an_out_whose_folder_is_a_file_and_creates_nothing(runs, tmp_path):
    (tmp_path / "taken").write_text("x")
    out = tmp_path / "taken" / "fig.png"
    refused(["plot", "fig3a", "--runs-dir", str(runs), "--out", str(out)], "is not a folder", runs)
    assert (tmp_path / "taken").read_text() == "x"


def test_plot_refuses_an_out_whose_folder_cannot_be_created(runs, tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == locked else real_access(p, mode))
    out = locked / "new" / "fig.png"
    refused(
        ["plot", "fig3a", "--runs-dir", str(runs), "--out", str(out)], f"cannot be created in {locked}", runs
    )
    assert list(locked.iterdir()) == []


def test_compare_refuses_a_baseline_that_matches_no_run(runs):
    refused(
        ["compare", "--runs-dir", str(runs), "--baseline", "method=nonexistent"],
        "--baseline method=nonexistent matches none of the runs; their method: pmorl",
        runs,
    )


def test_runs_refuses_a_missing_folder(tmp_path):
    refused(["runs", "--runs-dir", str(tmp_path / "missing")], "does not exist", tmp_path / "missing")


# -- readers verify what they read ----------------------------------------------------------------


def tamper_manifest(run: Path) -> None:
    """Give the run another valid config under the same id, as a hand edit would."""
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["config"]["dqn"]["gamma"] = 0.7
    manifest["config"]["seed"] = 9
    (run / "manifest.json").write_text(json.dumps(manifest))


def listed_health(runs_dir: Path) -> tuple[str, str]:
    (row,) = list_runs(runs_dir)
    return row.health, row.error or ""


@pytest.mark.parametrize("damage", ["tampered manifest", "zero-byte checkpoint", "garbage checkpoint"])
def test_a_damaged_run_is_corrupt_everywhere_and_overwrite_starts_it_over(runs, tmp_path, damage):
    run = only_run(runs)
    if damage == "tampered manifest":
        tamper_manifest(run)
        reason = "does not hash to the run's config_hash"
    else:
        (run / "checkpoint.pt").write_bytes(b"" if damage == "zero-byte checkpoint" else b"garbage" * 99)
        reason = "checkpoint.pt is corrupt"
    health, error = listed_health(runs)
    assert health == "corrupt" and reason in error
    listing = runner.invoke(app, ["runs", "--runs-dir", str(runs)], env={"COLUMNS": "300"})
    assert listing.exit_code == 0 and "corrupt" in listing.output
    refused(["eval", str(run)], reason, runs)
    refused(["compare", run.name, "--runs-dir", str(runs)], reason, runs)
    refused(
        ["plot", "fig3a", run.name, "--runs-dir", str(runs), "--out", str(tmp_path / "a.png")], reason, runs
    )
    # Not named: left out with a count, and nothing is left to compare.
    unnamed = runner.invoke(app, ["compare", "--runs-dir", str(runs)], env={"COLUMNS": "300"})
    assert unnamed.exit_code == 1 and "0 unfinished and 1 corrupt" in unnamed.output
    retrain = ["train", *TINY, "--runs-dir", str(runs)]
    line = refused(retrain, "--overwrite", runs)
    assert "already finished" not in line
    again = runner.invoke(app, [*retrain, "--overwrite"])
    assert again.exit_code == 0, again.output
    assert listed_health(runs) == ("ok", "")


def test_a_run_named_by_the_user_is_not_held_to_the_derived_id(tmp_path):
    runs_dir = tmp_path / "runs"
    result = runner.invoke(app, ["train", *TINY, "--runs-dir", str(runs_dir), "--name", "mine"])
    assert result.exit_code == 0, result.output
    assert listed_health(runs_dir) == ("ok", "")
