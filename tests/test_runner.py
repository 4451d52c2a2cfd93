"""A run survives whatever stops its process: resume is bit-exact, kills are marked, locks hold."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from prefmorl_cli.config import DQNConfig, LearnerConfig, TaskConfig, TrainConfig, to_dict
from prefmorl_cli.experiment import runner
from prefmorl_cli.experiment.runner import Terminated, load_agent, train_and_store
from prefmorl_cli.experiment.store import RunLock, RunLocked, create_run, list_runs, open_run, run_id_for
from prefmorl_cli.tasks import resolve
from prefmorl_cli.training.loop import train

TABLES = ("episodes", "weights", "evals")


def tiny(**overrides) -> TrainConfig:
    settings = dict(
        method="pmorl",
        total_steps=6_000,
        num_envs=4,
        eval_every=2_000,
        eval_episodes=6,
        checkpoint_every=1_000,
        dqn=DQNConfig(hidden=(32, 32), learning_starts=500, buffer_size=4_000, batch_size=32),
        learner=LearnerConfig(
            hidden=(16, 16), episodes_per_round=4, updates_per_round=3, buffer_capacity=30, top_k=10
        ),
    )
    settings.update(overrides)
    return TrainConfig(**settings)


def tiny_lander(method: str = "expert") -> TrainConfig:
    """A short Lunar Lander run (one env, the sweep's DQN semantics) with a checkpoint every 1,000 steps."""
    return resolve(
        tiny(
            method=method,
            total_steps=3_000,
            num_envs=1,
            eval_every=1_500,
            eval_episodes=2,
            expert_weights=(1.0, 1.0, 0.3, 0.03),
            task=TaskConfig(name="gym", env_id="mo-lunar-lander-v3"),
            dqn=DQNConfig(
                gamma=0.99,
                hidden=(32, 32),
                learning_starts=200,
                buffer_size=2_000,
                batch_size=32,
                train_freq=1,
                double_dqn=False,
                bootstrap_on_truncation=True,
            ),
        )
    )


def assert_same_run(a: Path, b: Path) -> None:
    """Same metrics in every table and the same agent parameters, bit for bit."""
    ra, rb = open_run(a), open_run(b)
    for name in TABLES:
        pd.testing.assert_frame_equal(ra.read_table(name), rb.read_table(name), check_exact=True)
    (qa, wa), (qb, wb) = load_agent(ra), load_agent(rb)
    for x, y in zip(qa.online.parameters(), qb.online.parameters(), strict=True):
        assert torch.equal(x, y)
    assert (wa is None) == (wb is None)
    if wa is not None:
        for x, y in zip(wa.network.parameters(), wb.network.parameters(), strict=True):
            assert torch.equal(x, y)


def worker(config: TrainConfig, runs_dir: Path) -> subprocess.Popen:
    """The sweep's worker process on one run, as the local engine starts it."""
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "prefmorl_cli.experiment.sweeps",
            str(runs_dir),
            str(runs_dir / "outcome.json"),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    process.stdin.write(json.dumps(to_dict(config)).encode())
    process.stdin.close()
    return process


def wait_for_checkpoint(run_dir: Path, step: int, process: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        steps = [int(p.stem.split("-")[1]) for p in (run_dir / "checkpoints").glob("step-*.pt")]
        if steps and max(steps) >= step:
            return
        assert process.poll() is None, process.stderr.read().decode()
        time.sleep(0.05)
    raise AssertionError(f"no checkpoint at {step} within {timeout} s")


def test_resuming_in_process_from_a_checkpoint_ends_as_the_uninterrupted_run(tmp_path):
    config = tiny()
    states = {}
    full = train(config, checkpoint=lambda step, session: states.setdefault(step, session.state_dict()))
    assert sorted(states) == [1_000, 2_000, 3_000, 4_000, 5_000]
    resumed = train(config, resume=states[3_000])
    for name, frame in full.frames().items():
        pd.testing.assert_frame_equal(frame, resumed.frames()[name], check_exact=True)
    for x, y in zip(full.agent.online.parameters(), resumed.agent.online.parameters(), strict=True):
        assert torch.equal(x, y)


@pytest.mark.parametrize("method", ["expert", "pmorl"])
def test_a_lunar_lander_run_resumed_in_process_ends_as_the_uninterrupted_run(method):
    config = tiny_lander(method)
    states = {}
    full = train(config, checkpoint=lambda step, session: states.setdefault(step, session.state_dict()))
    assert sorted(states) == [1_000, 2_000]  # Gymnasium's envs are rebuilt from resets and actions
    resumed = train(config, resume=states[2_000])
    assert full.digest() == resumed.digest()
    assert train(config).digest() == full.digest()  # saving the envs' state changes nothing


@pytest.mark.parametrize(
    ("task", "budget"),
    [("efficient-delivery", False), ("mo-lunar-lander-v3", False), ("efficient-delivery", True)],
)
def test_a_run_that_sees_its_helper_returns_resumes_in_process_as_the_uninterrupted_run(task, budget):
    base = tiny() if task == "efficient-delivery" else tiny_lander("pmorl")
    learner = dataclasses.replace(base.learner, helper_returns_input=True, helper_budget=budget)
    config = dataclasses.replace(base, learner=learner)
    states = {}
    full = train(config, checkpoint=lambda step, session: states.setdefault(step, session.state_dict()))
    middle = sorted(states)[len(states) // 2]
    assert np.any(states[middle]["envs"]["helper_returns"] != 0)  # mid-episode: the returns are saved
    if budget:  # a trajectory beat the worst by then: the budget is finite and saved
        assert np.all(np.isfinite(states[middle]["helper_budget"]))
    in_features = next(full.agent.online.parameters()).shape[1]
    assert in_features == (12 if task == "efficient-delivery" else 11)  # the helpers, one input each
    resumed = train(config, resume=states[middle])
    assert full.digest() == resumed.digest()


@pytest.mark.long
@pytest.mark.parametrize("method", ["expert", "pmorl"])
def test_a_sigkilled_lunar_lander_run_resumes_to_exactly_the_uninterrupted_result(tmp_path, method):
    config = tiny_lander(method)
    train_and_store(config, tmp_path / "straight")
    runs = tmp_path / "killed"
    process = worker(config, runs)
    run_dir = runs / run_id_for(config)
    wait_for_checkpoint(run_dir, 2_000, process)
    process.kill()
    process.wait()
    assert [row.status for row in list_runs(runs)] == ["crashed"]
    assert worker(config, runs).wait() == 0
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["status"] == "finished" and manifest["attempts"] == 2
    assert_same_run(tmp_path / "straight" / run_id_for(config), run_dir)
    straight = open_run(tmp_path / "straight" / run_id_for(config)).load_checkpoint()
    resumed = open_run(run_dir).load_checkpoint()
    for key in ("online", "target"):
        for name, value in straight["dqn"][key].items():
            assert torch.equal(value, resumed["dqn"][key][name])


@pytest.mark.long
@pytest.mark.parametrize("method", ["pmorl", "dqn"])
def test_a_run_killed_with_sigkill_resumes_to_exactly_the_uninterrupted_result(tmp_path, method):
    config = tiny(method=method)
    train_and_store(config, tmp_path / "straight")
    runs = tmp_path / "killed"
    process = worker(config, runs)
    run_dir = runs / run_id_for(config)
    wait_for_checkpoint(run_dir, 3_000, process)
    process.kill()  # SIGKILL: no handler runs, the manifest still says "running"
    process.wait()
    assert json.loads((run_dir / "manifest.json").read_text())["status"] == "running"
    assert [row.status for row in list_runs(runs)] == ["crashed"]
    assert worker(config, runs).wait() == 0
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["status"] == "finished" and manifest["attempts"] == 2
    assert not (run_dir / "checkpoints").exists()
    assert_same_run(tmp_path / "straight" / run_id_for(config), run_dir)


@pytest.mark.long
def test_sigterm_marks_the_run_killed_and_its_checkpoint_resumes(tmp_path):
    config = tiny()
    train_and_store(config, tmp_path / "straight")
    runs = tmp_path / "terminated"
    process = worker(config, runs)
    run_dir = runs / run_id_for(config)
    wait_for_checkpoint(run_dir, 2_000, process)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 1
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["status"] == "killed" and "SIGTERM" in manifest["error"]
    assert list_runs(runs)[0].health == "incomplete"
    assert json.loads((runs / "outcome.json").read_text())["status"] == "killed"
    outcome = train_and_store(config, runs)
    assert outcome.action == "trained" and outcome.resumed_from >= 2_000
    assert_same_run(tmp_path / "straight" / run_id_for(config), run_dir)


def sigterm(*args, **kwargs):
    """What a SIGTERM raises where it arrives (`runner.sigterm_as_interrupt`)."""
    raise Terminated()


def test_an_interrupt_after_a_run_is_written_and_before_it_trains_marks_it_killed(tmp_path, monkeypatch):
    """SIGTERM between the manifest's writing and the start of training leaves the run killed,
    not "running" with its process gone (listed as crashed); it then trains from step 0."""
    config = tiny(method="dqn", total_steps=2_000)
    monkeypatch.setattr(runner, "_resume_point", sigterm)
    with pytest.raises(Terminated):
        train_and_store(config, tmp_path / "one")
    with pytest.raises(Terminated):
        runner.train_and_store_many(
            [config, tiny(method="dqn", total_steps=2_000, seed=1)], tmp_path / "many"
        )
    for runs in (tmp_path / "one", tmp_path / "many"):
        manifest = json.loads((runs / run_id_for(config) / "manifest.json").read_text())
        assert manifest["status"] == "killed" and "SIGTERM" in manifest["error"]
        assert manifest["attempts"] == 0
    assert [row.status for row in list_runs(tmp_path / "many")] == ["killed"]  # the second was never written
    monkeypatch.undo()
    outcome = train_and_store(config, tmp_path / "one")
    assert outcome.action == "trained" and outcome.resumed_from == 0
    assert outcome.run.manifest["attempts"] == 1


def test_an_interrupt_leaves_a_refused_run_of_another_config_as_it_was(tmp_path, monkeypatch):
    """A run folder holding another config is refused, not worked on: an interrupt while the
    worker prepares its next run marks that run killed and leaves the refused one untouched."""
    mine, next_one = tiny(method="dqn", total_steps=2_000), tiny(method="dqn", total_steps=2_000, seed=1)
    create_run(tmp_path, tiny(method="dqn", total_steps=3_000), run_id=run_id_for(mine))
    manifest = tmp_path / run_id_for(mine) / "manifest.json"
    before = manifest.read_bytes()
    monkeypatch.setattr(runner, "_resume_point", sigterm)
    with pytest.raises(Terminated):
        runner.train_and_store_many([mine, next_one], tmp_path)
    assert manifest.read_bytes() == before
    assert json.loads((tmp_path / run_id_for(next_one) / "manifest.json").read_text())["status"] == "killed"


def test_a_sweep_workers_runs_waiting_behind_an_interrupted_group_are_marked_killed(tmp_path, monkeypatch):
    """A worker prepares all its runs, then trains them group by group: a SIGTERM during the first
    group marks the runs of the groups still waiting killed too, and a second call trains them all."""
    first, waiting = tiny(method="dqn", total_steps=2_000), tiny(method="dqn", total_steps=3_000)
    monkeypatch.setattr(runner, "train_together", sigterm)
    with pytest.raises(Terminated):
        runner.train_and_store_many([first, waiting], tmp_path)
    statuses = {row.run_id: row.status for row in list_runs(tmp_path)}
    assert statuses == {run_id_for(first): "killed", run_id_for(waiting): "killed"}
    waiting_manifest = json.loads((tmp_path / run_id_for(waiting) / "manifest.json").read_text())
    assert waiting_manifest["attempts"] == 0 and "SIGTERM" in waiting_manifest["error"]
    monkeypatch.undo()
    outcomes = runner.train_and_store_many([first, waiting], tmp_path)
    assert [o.action for o in outcomes] == ["trained", "trained"]
    assert {row.status for row in list_runs(tmp_path)} == {"finished"}


@pytest.mark.long
def test_a_corrupt_newest_checkpoint_is_reported_and_the_older_one_used(tmp_path):
    config = tiny(method="dqn")
    run_dir = tmp_path / run_id_for(config)
    process = worker(config, tmp_path)
    wait_for_checkpoint(run_dir, 4_000, process)
    # A checkpoint is written before the oldest is removed: kill only once the removal has happened,
    # not in the moment between the two (where three are on disk).
    deadline = time.monotonic() + 30.0
    while len(list((run_dir / "checkpoints").glob("step-*.pt"))) > 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    process.kill()
    process.wait()
    points = sorted((run_dir / "checkpoints").glob("step-*.pt"))
    assert len(points) == 2  # only the two newest are kept
    points[-1].write_bytes(b"not a checkpoint")
    said: list[str] = []
    outcome = train_and_store(config, tmp_path, say=said.append)
    older = int(points[0].stem.split("-")[1])
    assert outcome.resumed_from == older
    assert any("corrupt" in line and points[-1].name in line for line in said)
    straight = train_and_store(config, tmp_path / "straight")
    assert_same_run(straight.run.path, run_dir)


def test_a_locked_run_is_refused_without_touching_it(tmp_path):
    config = tiny(method="dqn", total_steps=2_000)
    with RunLock(tmp_path, run_id_for(config)):
        with pytest.raises(RunLocked, match="another process"):
            train_and_store(config, tmp_path)
        # another process too: flock is per open file, so this checks the real cross-process case
        process = worker(config, tmp_path)
        assert process.wait(timeout=60) == 0
        assert json.loads((tmp_path / "outcome.json").read_text())["status"] == "elsewhere"
    assert not (tmp_path / run_id_for(config)).exists()
    assert train_and_store(config, tmp_path).action == "trained"


def test_a_finished_run_is_skipped_and_an_unfinished_one_counts_its_attempts(tmp_path):
    config = tiny(method="dqn", total_steps=2_000)
    first = train_and_store(config, tmp_path)
    assert first.action == "trained" and first.resumed_from == 0
    again = train_and_store(config, tmp_path)
    assert again.action == "skipped" and again.summary["deliveries"] == first.summary["deliveries"]
    assert first.run.manifest["attempts"] == 1


def test_a_run_whose_process_died_is_listed_as_crashed(tmp_path):
    config = tiny(method="dqn", total_steps=2_000)
    train_and_store(config, tmp_path)
    run = open_run(tmp_path / run_id_for(config))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    run._update_manifest(status="running", pid=dead.pid)
    assert [row.status for row in list_runs(tmp_path)] == ["crashed"]
    run._update_manifest(pid=os.getpid(), heartbeat=run.manifest["heartbeat"])
    assert [row.status for row in list_runs(tmp_path)] == ["running"]


def test_a_training_process_stores_and_resumes_runs_without_importing_torchs_compiler(tmp_path):
    """`training_process` keeps torch._dynamo (seconds of import) out of a run's process, and the
    optimisers it no longer routes through it still save and load their state."""
    script = f"""
import sys
from prefmorl_cli.experiment.runner import training_process, train_and_store, load_agent
from prefmorl_cli.config import DQNConfig, LearnerConfig, TrainConfig
training_process()
config = TrainConfig(total_steps=1_200, num_envs=4, eval_every=1_200, eval_episodes=2,
    checkpoint_every=400, dqn=DQNConfig(hidden=(8,), learning_starts=200, buffer_size=1_000, batch_size=16),
    learner=LearnerConfig(hidden=(8,), episodes_per_round=1, updates_per_round=2, buffer_capacity=10,
        top_k=2))
from pathlib import Path
run = train_and_store(config, Path({str(tmp_path)!r}))
agent, learner = load_agent(run.run)
agent.optimizer.load_state_dict(agent.optimizer.state_dict())
learner.load_state_dict(learner.state_dict())
print("torch._dynamo" in sys.modules)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "False"
