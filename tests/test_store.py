"""The run store: manifest first, explicit Parquet schemas, atomic writes, clear errors on bad folders."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch

from prefmorl_cli.config import DQNConfig, LearnerConfig, TaskConfig, TrainConfig, from_dict, with_settings
from prefmorl_cli.experiment import store
from prefmorl_cli.experiment.provenance import compute_kernels
from prefmorl_cli.experiment.store import (
    ID_COLUMNS,
    SCHEMAS,
    StoreError,
    create_run,
    list_runs,
    open_run,
    resolve_runs,
    run_id_for,
    tables_from_frames,
    to_long,
    to_wide,
)
from prefmorl_cli.tasks import resolve

CONFIG = resolve(
    TrainConfig(
        method="pmorl",
        seed=7,
        total_steps=1_234,
        expert_weights=(1.0, 0.25),
        task=TaskConfig(helpers=(1,), env_kwargs={"station": [2, 3]}),
        dqn=DQNConfig(gamma=0.95, hidden=(16, 8)),
        learner=LearnerConfig(hidden=(4,), incomparable_label=0.5),
    )
)  # as a run stores it: what the config leaves open filled in by its task


def episodes_frame() -> pd.DataFrame:
    """Episode records in the column order train() produces them."""
    return pd.DataFrame(
        {
            "env_step": [4, 8, 8],
            "epsilon": [1.0, 0.9, 0.9],
            "episode": [0, 1, 2],
            "env": [1, 0, 3],
            "deliveries": [0.0, 2.0, 1.0],
            "charges": [1.0, 0.0, 2.0],
            "pickups": [0.0, 1.0, 0.0],
            "crashed": [True, False, False],
            "length": [4, 8, 8],
        }
    )


def weight_updates_frame() -> pd.DataFrame:
    """W update records as train() makes them: ints, floats and a NaN accuracy."""
    return pd.DataFrame(
        {
            "env_step": [10, 10, 20],
            "loss": [0.7, 0.6, 0.5],
            "holdout_accuracy": [np.nan, 0.5, 1.0],
            "holdout_pairs": [2, 2, 3],
            "train_pairs": [6, 6, 9],
            "w_delivery": [0.5, 0.51, 0.52],
            "w_charging": [0.5, 0.49, 0.48],
        }
    )


def evals_frame() -> pd.DataFrame:
    return pd.DataFrame(
        {
            "env_step": [600, 1200],
            "episodes": [4, 4],
            "deliveries": [0.0, 1.5],
            "crash_rate": [0.75, 0.25],
        }
    )


@pytest.fixture
def run(tmp_path: Path) -> store.Run:
    return create_run(tmp_path / "runs", CONFIG)


def visible_and_hidden(folder: Path) -> tuple[list[str], list[str]]:
    names = sorted(p.name for p in folder.iterdir())
    return [n for n in names if not n.startswith(".")], [n for n in names if n.startswith(".")]


# -- manifest and run ids --------------------------------------------------------------------------


def test_manifest_is_written_first_and_round_trips_the_config_exactly(tmp_path):
    runs_dir = tmp_path / "runs"
    run = create_run(runs_dir, CONFIG)

    assert visible_and_hidden(run.path) == (["manifest.json"], [])
    assert visible_and_hidden(runs_dir) == ([run.run_id], [])
    manifest = json.loads((run.path / "manifest.json").read_text())
    assert from_dict(TrainConfig, manifest["config"]) == CONFIG
    assert run.config == CONFIG
    assert manifest["run_id"] == run.run_id == run_id_for(CONFIG)
    assert manifest["seed"] == 7
    assert manifest["status"] == run.status == "running"
    assert manifest["started"] is manifest["ended"] is manifest["error"] is manifest["summary"] is None
    assert set(manifest["versions"]) == {"prefmorl", "python", "numpy", "torch", "gymnasium", "pandas"}
    assert manifest["versions"]["numpy"] == np.__version__
    assert manifest["kernels"] == compute_kernels()
    assert manifest["kernels"]["torch_cpu"] == torch.backends.cpu.get_cpu_capability()
    assert datetime.fromisoformat(manifest["created"]).utcoffset().total_seconds() == 0
    commit = manifest["git_commit"]
    assert commit is None or (len(commit) == 40 and int(commit, 16) >= 0)


def test_run_id_is_readable_deterministic_and_differs_between_configs():
    run_id = run_id_for(CONFIG)
    assert run_id.startswith("pmorl-obj2-g0.95-s7-")
    assert len(run_id.rsplit("-", 1)[1]) == 8
    assert run_id_for(TrainConfig(**vars(CONFIG))) == run_id
    assert run_id_for(TrainConfig(method="dqn")).startswith("dqn-obj1-g0.9-s0-")
    # A setting that does not show in the readable part still changes the hash.
    other = TrainConfig(**{**vars(CONFIG), "learner": LearnerConfig(hidden=(5,))})
    assert run_id_for(other) != run_id
    assert run_id_for(other).rsplit("-", 1)[0] == run_id.rsplit("-", 1)[0]


def test_switches_added_later_rename_no_run_at_their_old_behaviour_and_count_once_changed():
    import dataclasses
    from functools import partial

    from prefmorl_cli import config as cfg
    from prefmorl_cli.config import LATER_FIELDS, DQNConfig, TaskConfig

    learner_config, train_config = cfg.LearnerConfig, cfg.TrainConfig

    # The paper's W: the defaults' since the first run was stored, until the tie-break changed.
    LearnerConfig = partial(learner_config, tie_break="everywhere")  # noqa: N806
    TrainConfig = partial(train_config, learner=LearnerConfig())  # noqa: N806
    # The id of the paper's pmorl run since before these switches existed (the Figure 3 runs keep it).
    assert run_id_for(TrainConfig(seed=0)) == "pmorl-obj3-g0.9-s0-d6920150"
    changed = {
        ("dqn", "n_step"): TrainConfig(dqn=DQNConfig(n_step=3)),
        ("task", "eval_epsilon"): TrainConfig(task=TaskConfig(eval_epsilon=0.05)),
        ("dqn", "prioritized_replay"): TrainConfig(dqn=DQNConfig(prioritized_replay=True)),
        ("dqn", "priority_alpha"): TrainConfig(dqn=DQNConfig(prioritized_replay=True, priority_alpha=0.5)),
        ("dqn", "priority_beta"): TrainConfig(dqn=DQNConfig(prioritized_replay=True, priority_beta=0.6)),
        ("learner", "weight_decay"): TrainConfig(learner=LearnerConfig(weight_decay=1e-4)),
        ("learner", "label_smoothing"): TrainConfig(learner=LearnerConfig(label_smoothing=0.1)),
        ("learner", "helper_weight_max"): TrainConfig(learner=LearnerConfig(helper_weight_max=2.0)),
        ("learner", "backend"): TrainConfig(learner=LearnerConfig(backend="numpy")),
        ("learner", "return_scale"): TrainConfig(learner=LearnerConfig(return_scale=0.5)),
        ("learner", "segment_length"): TrainConfig(learner=LearnerConfig(segment_length=10)),
        ("learner", "weight_output"): TrainConfig(learner=LearnerConfig(weight_output="clipped")),
        ("learner", "tie_break"): TrainConfig(learner=learner_config()),  # the defaults' W
        ("learner", "helper_returns_input"): TrainConfig(learner=LearnerConfig(helper_returns_input=True)),
        ("learner", "helper_budget"): TrainConfig(
            learner=LearnerConfig(helper_returns_input=True, helper_budget=True)
        ),
        ("learner", "helper_budget_fit"): TrainConfig(
            learner=LearnerConfig(helper_returns_input=True, helper_budget=True, helper_budget_fit=False)
        ),
        ("learner", "helper_repeats"): TrainConfig(learner=LearnerConfig(helper_repeats="unpaid")),
        ("learner", "repeat_input"): TrainConfig(learner=LearnerConfig(repeat_input=True)),
    }
    assert set(changed) == set(LATER_FIELDS)
    for config in changed.values():
        assert run_id_for(config) != run_id_for(TrainConfig())
    prioritized = TrainConfig(dqn=DQNConfig(prioritized_replay=True))
    assert run_id_for(changed[("dqn", "priority_alpha")]) != run_id_for(prioritized)
    # Uniform replay never reads the priority exponents: they do not rename its runs.
    assert run_id_for(TrainConfig(dqn=DQNConfig(priority_alpha=0.1))) == run_id_for(TrainConfig())
    section = dataclasses.replace(TrainConfig().dqn, n_step=1)
    assert run_id_for(TrainConfig(dqn=section)) == run_id_for(TrainConfig())


def test_the_w_switches_rename_pmorl_runs_only_since_baselines_never_fit_w():
    switches = {
        "backend": "numpy",
        "helper_weight_max": 4.0,
        "return_scale": 0.5,
        "weight_decay": 1e-3,
        "segment_length": 10,
        "helper_repeats": "unpaid",
        "repeat_input": True,
    }
    for method in ("dqn", "expert"):
        for name, value in switches.items():
            changed = TrainConfig(method=method, learner=LearnerConfig(**{name: value}))
            assert run_id_for(changed) == run_id_for(TrainConfig(method=method)), name
        # The paper's W settings still count: they were part of every baseline's id from the start.
        assert run_id_for(TrainConfig(method=method, learner=LearnerConfig(top_k=50))) != run_id_for(
            TrainConfig(method=method)
        )
    for name, value in switches.items():
        assert run_id_for(TrainConfig(learner=LearnerConfig(**{name: value}))) != run_id_for(TrainConfig()), (
            name
        )


@pytest.mark.parametrize("bad", ["", ".hidden", "../escape", "a/b", "has space", "x" * 300])
def test_unsafe_run_ids_are_refused(tmp_path, bad):
    with pytest.raises(StoreError, match="invalid run id"):
        create_run(tmp_path / "runs", CONFIG, run_id=bad)
    assert not (tmp_path / "escape").exists()


def test_an_invalid_config_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(StoreError, match=r"invalid config: dqn.gamma must be in \(0, 1\], got 2.0"):
        create_run(tmp_path / "runs", TrainConfig(dqn=DQNConfig(gamma=2.0)), run_id="bad")
    assert not (tmp_path / "runs" / "bad").exists()


# -- tables ----------------------------------------------------------------------------------------


def test_episodes_table_round_trips_with_exact_dtypes(run):
    frame = episodes_frame()
    run.write_table("episodes", frame)

    read = run.read_table("episodes")
    assert list(read.columns) == SCHEMAS["episodes"].names
    pd.testing.assert_frame_equal(read, frame[SCHEMAS["episodes"].names], check_dtype=True)
    assert read["crashed"].dtype == np.bool_
    assert read["env_step"].dtype == np.int64


def test_long_tables_round_trip_to_wide_with_exact_dtypes(run):
    frames = {"episodes": episodes_frame(), "weight_updates": weight_updates_frame(), "evals": evals_frame()}
    tables = tables_from_frames(frames)
    for name, table in tables.items():
        run.write_table(name, table)

    weights = run.read_table("weights")
    assert list(weights.columns) == ["env_step", "update", "metric", "value"]
    assert len(weights) == 3 * 6  # one row per metric per W update
    pd.testing.assert_frame_equal(weights, tables["weights"], check_dtype=True)
    wide = to_wide(weights, ID_COLUMNS["weights"])
    expected = weight_updates_frame().astype(float).astype({"env_step": np.int64})
    expected.insert(1, "update", np.arange(3, dtype=np.int64))
    pd.testing.assert_frame_equal(wide, expected, check_dtype=True)

    evals = to_wide(run.read_table("evals"), ID_COLUMNS["evals"])
    pd.testing.assert_frame_equal(evals, evals_frame().astype({"episodes": float}), check_dtype=True)


def test_to_wide_sorts_by_env_step_then_update():
    long = pd.DataFrame(
        {
            "env_step": [20, 10, 10, 20],
            "update": [2, 1, 0, 2],
            "metric": ["loss", "loss", "loss", "train_pairs"],
            "value": [0.3, 0.2, 0.1, 9.0],
        }
    )
    wide = to_wide(long, ("env_step", "update"))
    assert wide[["env_step", "update"]].values.tolist() == [[10, 0], [10, 1], [20, 2]]
    assert wide["loss"].tolist() == [0.1, 0.2, 0.3]
    assert np.isnan(wide["train_pairs"][0]) and wide["train_pairs"][2] == 9.0


def test_long_helpers_refuse_bad_input():
    with pytest.raises(StoreError, match="no id column update"):
        to_long(evals_frame(), ("env_step", "update"))
    with pytest.raises(StoreError, match="not numeric"):
        to_long(evals_frame().assign(note="x"), ("env_step",))
    with pytest.raises(StoreError, match="non-integers"):
        to_long(evals_frame().assign(env_step=[1.5, np.nan]), ("env_step",))
    duplicated = pd.DataFrame({"env_step": [1, 1], "metric": ["a", "a"], "value": [1.0, 2.0]})
    with pytest.raises(StoreError, match="cannot make a wide table"):
        to_wide(duplicated, ("env_step",))


def test_a_method_without_w_still_gets_every_table_with_its_schema(run):
    frames = {"episodes": pd.DataFrame([]), "weight_updates": pd.DataFrame([]), "evals": evals_frame()}
    for name, table in tables_from_frames(frames).items():
        run.write_table(name, table)
    assert run.read_table("weights").empty
    expected_dtypes = episodes_frame()[SCHEMAS["episodes"].names].dtypes.to_dict()
    assert run.read_table("episodes").dtypes.to_dict() == expected_dtypes
    assert list(to_wide(run.read_table("weights"), ID_COLUMNS["weights"]).columns) == ["env_step", "update"]


def test_a_new_metric_is_new_rows_not_a_new_column(run):
    run.write_table("evals", to_long(evals_frame().assign(new_metric=[1.0, 2.0]), ("env_step",)))
    stored = pq.read_schema(run.path / "evals.parquet")
    assert stored.names == ["env_step", "metric", "value"]
    assert "new_metric" in set(run.read_table("evals")["metric"])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f: f.drop(columns="epsilon"), "missing column.*epsilon"),
        (lambda f: f.assign(extra=1), "unexpected column.*extra"),
        (lambda f: f.assign(length=["a", "b", "c"]), "cannot write episodes"),
        (lambda f: f.assign(length=[1.5, 2.0, 3.0]), "cannot write episodes"),
    ],
)
def test_a_frame_that_does_not_match_the_schema_is_refused(run, change, message):
    with pytest.raises(StoreError, match=message):
        run.write_table("episodes", change(episodes_frame()))
    assert not (run.path / "episodes.parquet").exists()


def test_an_unknown_table_name_is_refused(run):
    with pytest.raises(StoreError, match="unknown table 'weight_updates'"):
        run.write_table("weight_updates", weight_updates_frame())


def test_an_atomic_write_leaves_no_temp_files(run):
    run.write_table("episodes", episodes_frame())
    run.write_table("episodes", episodes_frame())
    run.save_checkpoint({"x": torch.ones(2)})
    run.mark_started()
    assert visible_and_hidden(run.path) == (["checkpoint.pt", "episodes.parquet", "manifest.json"], [])


def test_a_crash_mid_write_keeps_the_previous_file_intact(run, monkeypatch):
    run.write_table("episodes", episodes_frame())
    before = (run.path / "episodes.parquet").read_bytes()

    def crash(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(StoreError, match="cannot write episodes.parquet .disk full"):
        run.write_table("episodes", episodes_frame().iloc[:1])
    with pytest.raises(StoreError, match="cannot write manifest.json"):
        run.mark_failed("boom")
    monkeypatch.undo()

    assert (run.path / "episodes.parquet").read_bytes() == before
    assert len(run.read_table("episodes")) == 3
    assert run.status == "running"
    assert visible_and_hidden(run.path)[1] == []


def test_a_sigterm_during_a_checkpoint_write_stops_the_run_after_the_file_is_whole(run, monkeypatch):
    import signal

    from prefmorl_cli.experiment.runner import Terminated, sigterm_as_interrupt

    real_save = torch.save

    def save_interrupted(obj, handle):  # SIGTERM lands while torch's zip writer is mid-file
        os.kill(os.getpid(), signal.SIGTERM)
        real_save(obj, handle)

    monkeypatch.setattr(torch, "save", save_interrupted)
    state = {"x": torch.arange(50_000.0)}
    with sigterm_as_interrupt(), pytest.raises(Terminated):
        run.save_resume_point(1_000, state)
    monkeypatch.undo()
    # It stopped as SIGTERM stops a run (not torch's "unexpected pos" RuntimeError), after the write.
    (point,) = run.path.glob("checkpoints/step-*.pt")
    assert torch.equal(torch.load(point, weights_only=True)["x"], state["x"])
    assert visible_and_hidden(run.path / "checkpoints")[1] == []
    assert signal.getsignal(signal.SIGTERM) is not None


@pytest.mark.parametrize(
    "spoil",
    [
        lambda data: data[: len(data) // 2],  # truncated, as a half-written file would be
        lambda data: b"not parquet at all" * 10,
        lambda data: b"",
    ],
)
def test_a_corrupt_parquet_gives_a_store_error(run, spoil):
    run.write_table("evals", to_long(evals_frame(), ("env_step",)))
    path = run.path / "evals.parquet"
    path.write_bytes(spoil(path.read_bytes()))
    with pytest.raises(StoreError, match=r"evals\.parquet is corrupt \(") as info:
        run.read_table("evals")
    assert str(info.value).startswith(f"{run.path}: ")
    assert "\n" not in str(info.value)


def test_a_missing_table_or_one_with_another_schema_gives_a_store_error(run):
    with pytest.raises(StoreError, match="weights.parquet is missing"):
        run.read_table("weights")
    pq.write_table(SCHEMAS["evals"].empty_table(), run.path / "weights.parquet")
    with pytest.raises(StoreError, match="not the schema"):
        run.read_table("weights")


# -- manifest errors -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "manifest.json is not valid JSON"),
        ("[1, 2]", "manifest.json is not a JSON object"),
        ('{"run_id": "x"}', "manifest.json lacks config"),
        (None, "has an invalid config"),
    ],
)
def test_a_corrupt_manifest_gives_a_store_error(run, content, message):
    path = run.path / "manifest.json"
    if content is None:
        manifest = json.loads(path.read_text())
        manifest["config"]["learning_rat"] = 0.1
        content = json.dumps(manifest)
    path.write_text(content)
    with pytest.raises(StoreError, match=message):
        open_run(run.path)
    with pytest.raises(StoreError, match=message):
        run.config  # noqa: B018


def test_open_run_refuses_what_is_not_a_run_folder(tmp_path):
    with pytest.raises(StoreError, match="is not a run folder .no manifest.json"):
        open_run(tmp_path)
    with pytest.raises(StoreError, match="does not exist"):
        open_run(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="is not a directory"):
        open_run(tmp_path / "file")


# -- creating runs ---------------------------------------------------------------------------------


def test_an_existing_run_is_refused_without_overwrite_and_replaced_with_it(tmp_path):
    runs_dir = tmp_path / "runs"
    old = create_run(runs_dir, CONFIG, run_id="same")
    old.write_table("episodes", episodes_frame())

    with pytest.raises(StoreError, match=f"run same already exists in {runs_dir}; pass --overwrite"):
        create_run(runs_dir, TrainConfig(), run_id="same")
    assert old.config == CONFIG and (old.path / "episodes.parquet").exists()

    new = create_run(runs_dir, TrainConfig(), run_id="same", overwrite=True)
    assert new.path == old.path
    assert new.config == resolve(TrainConfig())
    assert visible_and_hidden(new.path) == (["manifest.json"], [])
    assert visible_and_hidden(runs_dir) == (["same"], [])


def test_a_failed_overwrite_keeps_the_old_run(tmp_path, monkeypatch):
    runs_dir = tmp_path / "runs"
    create_run(runs_dir, CONFIG, run_id="same").write_table("episodes", episodes_frame())
    rename = os.rename

    def fail_moving_the_new_run_in(src, dst):
        if Path(src).name.startswith(".same.tmp"):
            raise OSError("interrupted")
        rename(src, dst)

    monkeypatch.setattr(os, "rename", fail_moving_the_new_run_in)
    with pytest.raises(StoreError, match="cannot write to .*interrupted"):
        create_run(runs_dir, TrainConfig(), run_id="same", overwrite=True)
    monkeypatch.undo()

    kept = open_run(runs_dir / "same")
    assert kept.config == CONFIG
    assert len(kept.read_table("episodes")) == 3
    assert visible_and_hidden(runs_dir) == (["same"], [])


def test_an_unwritable_runs_folder_gives_a_store_error(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(StoreError, match=f"cannot write to {blocker / 'runs'}: "):
        create_run(blocker / "runs", CONFIG)
    with pytest.raises(StoreError, match=f"cannot write to {blocker}: "):
        create_run(blocker, CONFIG)


# -- checkpoints -----------------------------------------------------------------------------------


def test_a_checkpoint_round_trips_tensors_with_weights_only(run):
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    # The shape of an optimiser state dict (int keys, tuples, bools, None), without building an optimiser.
    optim = {
        "state": {0: {"step": torch.tensor(1.0), "exp_avg": torch.randn(2, 3)}},
        "param_groups": [{"lr": 1e-3, "betas": (0.9, 0.999), "amsgrad": False, "fused": None, "params": [0]}],
    }
    run.save_checkpoint({"dqn": net.state_dict(), "optim": optim, "weights": None, "step": 5})

    loaded = run.load_checkpoint()
    assert loaded["weights"] is None and loaded["step"] == 5
    for key, tensor in net.state_dict().items():
        assert torch.equal(loaded["dqn"][key], tensor)
    assert torch.equal(loaded["optim"]["state"][0]["exp_avg"], optim["state"][0]["exp_avg"])
    assert loaded["optim"]["param_groups"] == optim["param_groups"]
    direct = torch.load(run.path / "checkpoint.pt", weights_only=True)
    assert torch.equal(direct["dqn"]["weight"], net.weight.detach())
    restored = torch.nn.Linear(3, 2)
    restored.load_state_dict(loaded["dqn"])
    assert torch.equal(restored.weight, net.weight)


def test_a_checkpoint_of_objects_or_a_corrupt_one_gives_a_store_error(run):
    with pytest.raises(StoreError, match=r"state\.dqn is a Linear"):
        run.save_checkpoint({"dqn": torch.nn.Linear(2, 2)})
    with pytest.raises(StoreError, match="checkpoint.pt is missing"):
        run.load_checkpoint()
    (run.path / "checkpoint.pt").write_bytes(b"garbage")
    with pytest.raises(StoreError, match=r"checkpoint\.pt is corrupt \("):
        run.load_checkpoint()


# -- status ----------------------------------------------------------------------------------------


def test_mark_failed_records_the_error_and_the_end_time(run):
    run.mark_started()
    started = run.manifest["started"]
    run.mark_failed("RuntimeError: the env exploded")

    manifest = open_run(run.path).manifest
    assert manifest["status"] == run.status == "failed"
    assert manifest["error"] == "RuntimeError: the env exploded"
    assert datetime.fromisoformat(manifest["ended"]) >= datetime.fromisoformat(started)
    assert manifest["config"] == json.loads(json.dumps(store.to_dict(CONFIG)))


def test_mark_finished_stores_the_summary_as_plain_json(run):
    run.mark_started()
    run.mark_finished({"deliveries": np.float64(2.5), "episodes": np.int64(4), "accuracy": float("nan")})
    manifest = json.loads((run.path / "manifest.json").read_text())  # strict JSON: no NaN tokens
    assert manifest["status"] == "finished" and manifest["error"] is None
    assert manifest["summary"] == {"deliveries": 2.5, "episodes": 4, "accuracy": None}
    assert manifest["ended"] is not None


# -- listing and resolving -------------------------------------------------------------------------


def test_list_runs_shows_a_corrupt_run_while_listing_the_good_ones_and_skips_non_runs(tmp_path):
    runs_dir = tmp_path / "runs"
    good = create_run(runs_dir, CONFIG, run_id="b-good")
    good.mark_finished({"deliveries": 3.0})
    create_run(runs_dir, TrainConfig(method="dqn"), run_id="d-running")
    (runs_dir / "a-broken").mkdir()
    (runs_dir / "a-broken" / "manifest.json").write_text("{truncated")
    (runs_dir / "c-empty").mkdir()  # no manifest: not a run (a figures folder, say)
    (runs_dir / ".d-running.tmp-1").mkdir()
    (runs_dir / "README.md").write_text("not a run")

    rows = list_runs(runs_dir)
    assert [row.run_id for row in rows] == ["a-broken", "b-good", "d-running"]
    broken, finished, running = rows
    assert broken.status == "corrupt" and "manifest.json is not valid JSON" in broken.error
    assert (finished.status, finished.method, finished.objectives) == ("finished", "pmorl", 2)
    assert finished.gamma == 0.95
    assert (finished.seed, finished.steps, finished.final_deliveries) == (7, 1_234, 3.0)
    assert (running.status, running.objectives, running.final_deliveries) == ("running", 1, None)


def test_list_runs_of_a_missing_folder_is_empty(tmp_path):
    assert list_runs(tmp_path / "nowhere") == []


def test_resolve_runs_takes_ids_and_paths_and_names_the_unknown_ones(tmp_path):
    runs_dir = tmp_path / "runs"
    a = create_run(runs_dir, CONFIG, run_id="a")
    b = create_run(tmp_path / "elsewhere", CONFIG, run_id="b")

    assert resolve_runs(runs_dir, ["a", str(b.path), "a"]) == [a, b]
    with pytest.raises(StoreError, match="unknown run.* nope, x/y"):
        resolve_runs(runs_dir, ["a", "nope", "x/y"])
    with pytest.raises(StoreError, match="not a run folder"):
        resolve_runs(runs_dir, [str(tmp_path)])


@pytest.mark.parametrize("failure", [subprocess.TimeoutExpired("git", 2.0), FileNotFoundError("git")])
def test_git_commit_never_fails(monkeypatch, failure):
    def run(*args, **kwargs):
        raise failure

    monkeypatch.setattr(subprocess, "run", run)
    assert store.git_commit() is None


@pytest.mark.skipif(platform.machine() != "x86_64", reason="OpenBLAS's x86-64 core types")
@pytest.mark.parametrize("coretype", ["Haswell", "Sandybridge"])
def test_the_manifest_names_the_openblas_kernel_the_process_runs(tmp_path, coretype):
    # OPENBLAS_CORETYPE is read when OpenBLAS loads, so each kernel is checked in a process of its own.
    script = (
        "import json, sys; from prefmorl_cli.experiment.store import create_run; "
        "from prefmorl_cli.config import TrainConfig; "
        "run = create_run(__import__('pathlib').Path(sys.argv[1]), TrainConfig(seed=3)); "
        "print(json.dumps(json.loads((run.path / 'manifest.json').read_text())['kernels']))"
    )
    env = {**os.environ, "OPENBLAS_CORETYPE": coretype}
    done = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path)], env=env, capture_output=True, text=True, check=True
    )
    kernels = json.loads(done.stdout.strip().splitlines()[-1])
    assert kernels == {"openblas": coretype, "torch_cpu": torch.backends.cpu.get_cpu_capability()}


# -- durability ------------------------------------------------------------------------------------


def test_resume_points_keep_the_two_newest_and_load_with_weights_only(tmp_path):
    run = create_run(tmp_path, CONFIG)
    generator = np.random.default_rng(1)
    for step in (100, 200, 300):
        state = {"step": step, "array": np.arange(step, dtype=np.int64), "rng": generator.bit_generator.state}
        run.save_resume_point(step, state)
    assert [step for step, _ in run.resume_points()] == [300, 200]
    step, state, problems = run.load_resume_point()
    assert step == 300 and problems == []
    assert isinstance(state["array"], torch.Tensor) and state["array"].dtype == torch.int64
    assert state["array"].numpy().tolist() == list(range(300))
    restored = np.random.default_rng(0)
    restored.bit_generator.state = state["rng"]
    assert restored.random() == generator.random()  # generator states round-trip exactly
    torch.load(run.resume_points()[0][1], weights_only=True)  # what a resume does: no pickled objects
    run.clear_resume_points()
    assert run.resume_points() == [] and run.load_resume_point() is None


def test_a_corrupt_newest_resume_point_is_reported_and_the_older_one_loaded(tmp_path):
    run = create_run(tmp_path, CONFIG)
    run.save_resume_point(10, {"step": 10})
    run.save_resume_point(20, {"step": 20})
    run.resume_points()[0][1].write_bytes(b"\x00" * 10)
    step, state, problems = run.load_resume_point()
    assert step == 10 and state == {"step": 10}
    assert len(problems) == 1 and "step-000000000020.pt is corrupt" in problems[0]


def test_statuses_go_running_to_finished_failed_or_killed_and_count_attempts(tmp_path):
    run = create_run(tmp_path, CONFIG)
    run.mark_started()
    assert run.status == "running" and run.manifest["attempts"] == 1 and run.manifest["pid"] == os.getpid()
    run.mark_killed("terminated (SIGTERM)")
    assert run.status == "killed" and run.manifest["error"] == "terminated (SIGTERM)"
    run.mark_started()
    assert run.status == "running" and run.manifest["attempts"] == 2 and run.manifest["error"] is None
    run.beat(1_000)
    assert run.manifest["env_step"] == 1_000
    assert [row.env_step for row in list_runs(tmp_path)] == [1_000]


def test_a_running_run_is_stale_once_its_heartbeat_is_old_or_its_process_gone():
    now = datetime.fromisoformat("2026-01-01T00:10:00+00:00")
    beat = {"heartbeat": "2026-01-01T00:09:30+00:00", "host": "elsewhere", "pid": 1}
    assert not store.is_stale(beat, now)
    assert store.is_stale({**beat, "heartbeat": "2026-01-01T00:08:00+00:00"}, now)
    dead = subprocess.Popen(["true"])
    dead.wait()
    here = {**beat, "host": store.socket.gethostname(), "pid": dead.pid}
    assert store.is_stale(here, now)


def test_a_manifest_written_before_durability_fields_existed_still_reads(tmp_path):
    run = create_run(tmp_path, CONFIG)
    manifest = run.manifest
    for key in ("heartbeat", "env_step", "attempts", "pid", "host"):
        manifest.pop(key)
    manifest["status"] = "finished"
    (run.path / "manifest.json").write_text(json.dumps(manifest))
    assert open_run(run.path).config == CONFIG
    assert list_runs(tmp_path)[0].status == "finished"


def test_a_finished_run_with_a_torn_table_is_listed_corrupt(tmp_path):
    run = create_run(tmp_path, CONFIG)
    for name, frame in tables_from_frames(
        {"episodes": episodes_frame(), "weight_updates": pd.DataFrame(), "evals": pd.DataFrame()}
    ).items():
        run.write_table(name, frame)
    run.save_checkpoint({"dqn": {}})
    run.mark_finished({"deliveries": 1.0})
    assert list_runs(tmp_path)[0].health == "ok"
    path = run.table_path("episodes")
    path.write_bytes(path.read_bytes()[:-20])
    row = list_runs(tmp_path)[0]
    assert row.health == "corrupt" and "episodes.parquet is corrupt" in row.error


#: Manifests' configs as older code stored them, each with the id that code gave it.
OLD_MANIFESTS = json.loads((Path(__file__).parent / "data" / "old_manifests.json").read_text())


#: Old layouts whose spelling of a run today's layout does not tell apart from another's.
#: Each with the settings of today's run of that training.
SPELLINGS = {
    "efficient-delivery expert, 2 weights at 3 objectives": {"method": "expert", "expert_weights": (1, 0.25)},
    "efficient-delivery dqn, --objectives 2, 8x8": {"method": "dqn", "task.env_kwargs": {"size": 8}},
}


def write_manifest(folder: Path, run_id: str, config: dict, **extra: object) -> None:
    folder.mkdir(parents=True)
    manifest = {
        "run_id": run_id, "config": config, "seed": config["seed"], "versions": {}, "git_commit": None,
        "created": "2026-01-01T00:00:00+00:00", "started": None, "ended": None, "status": "killed",
        "error": None, "summary": None, **extra,
    }  # fmt: skip
    (folder / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize("layout", list(OLD_MANIFESTS))
def test_a_manifest_of_each_older_layout_reads_under_its_run_id_and_is_corrupt_once_edited(layout, tmp_path):
    old = OLD_MANIFESTS[layout]
    if "lunar" in layout:
        pytest.importorskip("Box2D")
    write_manifest(tmp_path / old["run_id"], old["run_id"], old["config"])
    config = open_run(tmp_path / old["run_id"]).config
    if layout in SPELLINGS:
        # The old layout gave two ids to one training (a dqn's unused --objectives, an expert's
        # objectives beside its weights); today's gives it one, of the same kind.
        assert run_id_for(config).rsplit("-", 1)[0] == old["run_id"].rsplit("-", 1)[0]
        assert run_id_for(config) == run_id_for(with_settings(TrainConfig(), SPELLINGS[layout]))
    else:
        # The same settings given today make the same run: a sweep finds it and skips or resumes it.
        assert run_id_for(config) == old["run_id"]
    edited = {**old["config"], "seed": 9}
    write_manifest(tmp_path / "edited" / old["run_id"], old["run_id"], edited)
    with pytest.raises(StoreError, match="holds a config whose run id is"):
        open_run(tmp_path / "edited" / old["run_id"])


def test_a_named_run_stores_its_config_hash_and_is_corrupt_once_its_config_is_edited(tmp_path):
    run = create_run(tmp_path, CONFIG, run_id="my-run")
    manifest = run.manifest
    assert manifest["config_hash"] == store.config_hash(CONFIG) and run.config == CONFIG
    manifest["config"]["seed"] = 9
    (run.path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(StoreError, match="does not hash to the run's config_hash"):
        open_run(run.path)
    # A run named before the hash was stored has nothing to be checked against, and reads.
    manifest.pop("config_hash")
    (run.path / "manifest.json").write_text(json.dumps(manifest))
    assert open_run(run.path).config.seed == 9
