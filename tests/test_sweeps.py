"""Sweep files expand to the runs they name; the engines run each once, skip, resume and agree."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from prefmorl_cli.cli.app import app
from prefmorl_cli.config import TrainConfig
from prefmorl_cli.experiment.store import list_runs, open_run, run_id_for
from prefmorl_cli.experiment.sweeps import SweepError, expand, load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
TINY = """
name = "tiny"
[base]
total_steps = 1_500
num_envs = 4
eval_every = 1_500
eval_episodes = 4
checkpoint_every = 500
seed = [0, 1]
dqn.hidden = [16, 16]
dqn.learning_starts = 400
dqn.buffer_size = 2_000
dqn.batch_size = 16
learner.hidden = [8, 8]
learner.episodes_per_round = 4
learner.updates_per_round = 2
learner.buffer_capacity = 20
learner.top_k = 5

[[grid]]
method = "pmorl"

[[grid]]
method = "dqn"
"""


def write(tmp_path: Path, text: str = TINY) -> Path:
    spec = tmp_path / "sweep.toml"
    spec.write_text(text)
    return spec


def test_each_block_is_the_product_of_its_lists_and_the_sweep_their_union():
    configs = expand(
        {
            "base": {"seed": [0, 1], "total_steps": 1000},
            "grid": [
                {"method": "pmorl", "objectives": [2, 3], "dqn": {"gamma": 0.8}},
                {"method": "dqn", "dqn": {"gamma": [0.7, 0.9]}},
            ],
        }
    )
    got = [(c.method, len(c.objective_indices), c.dqn.gamma, c.seed, c.total_steps) for c in configs]
    # Axes vary in the order the keys are written, [base] first: here all of seed 0, then seed 1.
    assert got == [
        ("pmorl", 2, 0.8, 0, 1000),
        ("pmorl", 3, 0.8, 0, 1000),
        ("pmorl", 2, 0.8, 1, 1000),
        ("pmorl", 3, 0.8, 1, 1000),
        ("dqn", 1, 0.7, 0, 1000),
        ("dqn", 1, 0.9, 0, 1000),
        ("dqn", 1, 0.7, 1, 1000),
        ("dqn", 1, 0.9, 1, 1000),
    ]


def test_a_sequence_field_takes_a_list_as_one_value_and_a_list_of_lists_as_an_axis():
    one = expand({"grid": [{"method": "expert", "expert_weights": [1.0, 0.25, 0.0]}]})
    assert [c.expert_weights for c in one] == [(1.0, 0.25, 0.0)]
    axis = expand({"grid": [{"dqn": {"hidden": [[32], [64, 64]]}}]})
    assert [c.dqn.hidden for c in axis] == [(32,), (64, 64)]


def test_the_same_run_named_twice_is_run_once():
    configs = expand({"grid": [{"seed": [0, 1]}, {"seed": [1, 2]}]})
    assert [c.seed for c in configs] == [0, 1, 2]


@pytest.mark.parametrize(
    "text, message",
    [
        ("[base]\ndqn.gama = 0.9\n", "unknown setting 'dqn.gama'"),
        ("[[grid]]\nmethod = 'sarsa'\n", "method must be one of"),
        ("[[grid]]\nseed = 'zero'\n", "grid block 1: seed must be an integer, got 'zero'"),
        ("[[grid]]\ndqn.gamma = 1.5\n", "gamma must be in"),
        ("[[grid]]\nseed = []\n", "no runs"),
        ("[grid]\nseed = 1\n", "array of tables"),
        ("engine = 'ray'\n", "unknown top-level key"),
        ("[base\n", "not valid TOML"),
    ],
)
def test_a_bad_sweep_file_is_one_clear_error_naming_the_file(tmp_path, text, message):
    spec = write(tmp_path, text)
    with pytest.raises(SweepError, match=message.replace("(", r"\(")) as error:
        load_sweep(spec)
    assert str(spec) in str(error.value) and "\n" not in str(error.value)


def test_the_committed_figure_3_sweep_is_8_settings_by_5_seeds_at_the_default_budget():
    sweep = load_sweep(ROOT / "sweeps" / "fig3.toml")
    settings = {(c.method, len(c.objective_indices), c.dqn.gamma) for c in sweep.configs}
    assert settings == {
        ("pmorl", 3, 0.9),
        ("pmorl", 2, 0.9),
        ("dqn", 1, 0.9),
        ("expert", 3, 0.9),
        ("pmorl", 3, 0.8),
        ("pmorl", 3, 0.7),
        ("dqn", 1, 0.8),
        ("dqn", 1, 0.7),
    }
    assert len(sweep.configs) == 40 and {c.seed for c in sweep.configs} == set(range(5))
    assert {c.total_steps for c in sweep.configs} == {TrainConfig().total_steps}


def test_the_local_engine_runs_every_config_then_skips_them_all(tmp_path):
    configs = load_sweep(write(tmp_path)).configs
    state = run_sweep(configs, tmp_path / "runs", workers=2)
    assert sorted(o["status"] for o in state.outcomes) == ["trained"] * 4
    rows = list_runs(tmp_path / "runs")
    assert [r.run_id for r in rows] == sorted(run_id_for(c) for c in configs)
    assert {(r.status, r.health) for r in rows} == {("finished", "ok")}
    start = time.monotonic()
    again = run_sweep(configs, tmp_path / "runs", workers=2)
    assert [o["status"] for o in again.outcomes] == ["skipped"] * 4
    assert time.monotonic() - start < 5.0  # no worker started: nothing but manifests read


def test_one_failing_run_costs_only_itself(tmp_path):
    configs = load_sweep(write(tmp_path)).configs
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / run_id_for(configs[0])).write_text("a file where the run folder should be")
    state = run_sweep(configs, runs, workers=2)
    by_run = {o["run_id"]: o for o in state.outcomes}
    assert by_run[run_id_for(configs[0])]["status"] == "failed"
    assert by_run[run_id_for(configs[0])]["message"]
    assert sorted(o["status"] for o in state.outcomes) == ["failed", "trained", "trained", "trained"]


@pytest.mark.long
def test_four_sweeps_started_at_once_train_each_run_exactly_once(tmp_path):
    spec, runs = write(tmp_path), tmp_path / "runs"
    command = [sys.executable, "-m", "prefmorl_cli", "sweep", str(spec), "--runs-dir", str(runs)]
    processes = [
        subprocess.Popen([*command, "--workers", "1"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for _ in range(4)
    ]
    outputs = [p.communicate(timeout=300)[0].decode() for p in processes]
    assert [p.returncode for p in processes] == [0] * 4, outputs
    rows = list_runs(runs)
    assert len(rows) == 4 and {r.status for r in rows} == {"finished"}
    for row in rows:
        assert json.loads((row.path / "manifest.json").read_text())["attempts"] == 1, row.run_id


@pytest.mark.long
def test_the_sweep_command_reports_its_outcomes_and_a_second_call_does_nothing(tmp_path):
    runner = CliRunner()
    spec, runs = write(tmp_path), tmp_path / "runs"
    first = runner.invoke(app, ["sweep", str(spec), "--runs-dir", str(runs), "--workers", "2"])
    assert first.exit_code == 0, first.output
    assert "trained" in first.output and "4" in first.output
    second = runner.invoke(app, ["sweep", str(spec), "--runs-dir", str(runs)])
    assert second.exit_code == 0 and "skipped" in second.output and "trained" not in second.output
    dry = runner.invoke(app, ["sweep", str(spec), "--runs-dir", str(runs), "--dry-run"])
    assert dry.exit_code == 0 and "yes" in dry.output


def test_a_bad_engine_or_sweep_file_is_a_one_line_error(tmp_path):
    runner = CliRunner()
    missing = runner.invoke(app, ["sweep", str(tmp_path / "nope.toml")])
    assert missing.exit_code == 1 and "no such sweep file" in missing.output
    engine = runner.invoke(app, ["sweep", str(write(tmp_path)), "--engine", "spark"], env={"COLUMNS": "200"})
    assert engine.exit_code == 2 and "'spark' is not one of 'local', 'ray'" in engine.output
    assert "Traceback" not in missing.output + engine.output


@pytest.mark.long
@pytest.mark.xdist_group("ray")
def test_the_ray_engine_gives_exactly_the_local_engine_results(tmp_path):
    pytest.importorskip("ray")
    configs = load_sweep(write(tmp_path)).configs
    local = run_sweep(configs, tmp_path / "local", workers=2)
    ray = run_sweep(configs, tmp_path / "ray", engine="ray", workers=2)
    assert sorted(o["status"] for o in local.outcomes) == sorted(o["status"] for o in ray.outcomes)
    assert {o["status"] for o in ray.outcomes} == {"trained"}
    for config in configs:
        a = open_run(tmp_path / "local" / run_id_for(config))
        b = open_run(tmp_path / "ray" / run_id_for(config))
        for table in ("episodes", "weights", "evals"):
            pd.testing.assert_frame_equal(a.read_table(table), b.read_table(table), check_exact=True)
        assert a.manifest["summary"] == b.manifest["summary"]


@pytest.mark.xdist_group("ray")
def test_ray_address_auto_without_a_cluster_is_a_clear_error(tmp_path):
    pytest.importorskip("ray")
    result = CliRunner().invoke(
        app,
        ["sweep", str(write(tmp_path)), "--engine", "ray", "--address", "auto", "--runs-dir", str(tmp_path)],
    )
    assert result.exit_code == 1 and "cannot connect to a Ray cluster" in result.output
    assert "Traceback" not in result.output


@pytest.mark.long
def test_sigterm_to_a_sweep_marks_its_running_runs_killed_and_the_next_sweep_resumes_them(tmp_path):
    text = TINY.replace("total_steps = 1_500", "total_steps = 8_000").replace("seed = [0, 1]", "seed = [0]")
    spec, runs = write(tmp_path, text), tmp_path / "runs"
    sweep = subprocess.Popen(
        [sys.executable, "-m", "prefmorl_cli", "sweep", str(spec), "--runs-dir", str(runs), "--workers", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    # Every run training (started: its attempt counted) and one checkpointed, so that every run is
    # stopped mid-training and the attempts below are known. (A worker can reach a checkpoint before
    # the other has begun its run; a run stopped before it starts is marked killed with no attempt
    # counted, which tests/test_runner.py checks.)
    count = len(load_sweep(spec).configs)

    def attempts() -> list[int]:
        found = []
        for path in runs.glob("*/manifest.json"):
            try:
                found.append(int(json.loads(path.read_text()).get("attempts", 0)))
            except (OSError, ValueError):
                found.append(0)
        return found

    while not list(runs.glob("*/checkpoints/step-*.pt")) or len(a := attempts()) < count or min(a) < 1:
        assert sweep.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    sweep.terminate()
    assert sweep.wait(timeout=60) != 0
    killed = {r.run_id for r in list_runs(runs) if r.status == "killed"}
    assert killed and {r.status for r in list_runs(runs)} <= {"killed", "finished"}
    state = run_sweep(load_sweep(spec).configs, runs, workers=2)
    assert {o["run_id"] for o in state.outcomes if o["status"] == "trained"} == killed
    for row in list_runs(runs):
        manifest = json.loads((row.path / "manifest.json").read_text())
        assert row.status == "finished" and manifest["attempts"] == (2 if row.run_id in killed else 1)


def test_the_ray_engine_refuses_a_runs_folder_a_node_cannot_see(tmp_path):
    pytest.importorskip("ray")
    from prefmorl_cli.experiment.sweeps import check_shared_storage

    class Remote:
        def options(self, **kwargs):
            return self

        def remote(self, probe, token):
            return (False, None)  # what a node without the shared folder answers

    class FakeRay:
        def nodes(self):
            return [{"NodeID": "f00dfeed" * 7, "Alive": True}]

        def remote(self, **kwargs):
            return lambda fn: Remote()

        def get(self, refs):
            return refs

    with pytest.raises(SweepError, match="cannot share the runs folder"):
        check_shared_storage(FakeRay(), tmp_path / "runs")
    assert not list((tmp_path / "runs").glob(".probe-*"))  # the probe is cleaned up


def test_a_preset_is_an_axis_whose_settings_the_blocks_own_settings_override(monkeypatch):
    from prefmorl_cli import config

    monkeypatch.setitem(config.PRESETS, "fast", {"dqn.n_step": 3, "dqn.learning_rate": 1e-3})
    configs = expand(
        {
            "base": {"seed": 0},
            "grid": [{"preset": ["paper", "fast"]}, {"preset": "fast", "dqn": {"learning_rate": 2e-4}}],
        }
    )
    got = [(c.dqn.n_step, c.dqn.learning_rate) for c in configs]
    assert got == [(1, 5e-4), (3, 1e-3), (3, 2e-4)]
    with pytest.raises(ValueError, match="unknown preset 'nope'; choose one of unfarmable, paper"):
        expand({"grid": [{"preset": "nope"}]})
