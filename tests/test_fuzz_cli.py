"""Hostile values for every command's options: either success, or one line and a non-zero exit.

Hypothesis draws values a hostile but fair user would type (negative, zero, huge, NaN, infinities,
the wrong type, paths that are files, missing folders, symlink loops) into each command, and the
contract is checked on every one: no traceback; a failure is exit != 0 with exactly one line; and no
file under the runs folder is new or changed, except the finished run of a successful `train`.
Heavy work the arguments only pass through (the exact horizon solve, the benchmarks) is replaced by
a stub that records the arguments it was given, so a refusal is seen without minutes of timing.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from cli_runs import TINY, snapshot
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from prefmorl_cli.cli.app import app
from prefmorl_cli.cli.options import flags
from prefmorl_cli.experiment.store import list_runs

runner = CliRunner()


#: Derandomized: the same examples on every run. A random draw can be a valid setting that costs
#: minutes (100,000 evaluation episodes, a 4096-wide network, 10^6 steps), which made a test run's
#: length a matter of luck (one drew such a train and ran for over 15 minutes). Set
#: PREFMORL_FUZZ_EXPLORE=1 to draw fresh examples (and allow for the time).
EXPLORE = bool(os.environ.get("PREFMORL_FUZZ_EXPLORE"))
FUZZ = settings(
    max_examples=15,
    deadline=None,
    derandomize=not EXPLORE,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

NUMBERS = st.one_of(
    st.sampled_from(["-1", "0", "-0", "1", "2", "0.5", "1.5", "-2.5", "1e308", "-1e308", "1e-320"]),
    st.sampled_from(["nan", "-nan", "inf", "-inf", "NaN", "Infinity"]),
    st.sampled_from([str(10**30), str(2**63), str(-(2**63) - 1), str(2**64), str(10**12)]),
    st.integers(min_value=-(10**40), max_value=10**40).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)
WORDS = st.sampled_from(["abc", "", " ", "none", "true", "1,2", "0,0", "1,nan,1", "-1,-1", "1;2", "[1]", "é"])
HOSTILE = st.one_of(NUMBERS, WORDS)


@pytest.fixture(scope="module")
def place(tmp_path_factory) -> dict[str, Path]:
    """A finished run, a file, a missing folder and a symlink loop to point options at."""
    root = tmp_path_factory.mktemp("fuzz")
    runs_dir = root / "runs"
    result = runner.invoke(app, ["train", *TINY, "--runs-dir", str(runs_dir)])
    assert result.exit_code == 0, result.output
    (root / "file").write_text("not a folder")
    os.symlink(root / "loop", root / "loop")
    return {
        "runs": runs_dir,
        "file": root / "file",
        "missing": root / "missing" / "deeper",
        "loop": root / "loop",
    }


def paths(place: dict[str, Path]) -> st.SearchStrategy[str]:
    return st.sampled_from([str(place[k]) for k in ("file", "missing", "loop")] + ["", "/", "/dev/null"])


#: Values for options whose valid values cost time (episodes played): hostile ones and a small one.
CHEAP = st.sampled_from(["-1", "0", "2", "1.5", "nan", "inf", "1e308", str(10**30), str(2**63), "abc", ""])


def run_contract(args: list[str], runs_dir: Path, may_train: bool = False) -> None:
    """Invoke `prefmorl *args` and check the contract of the module docstring."""
    before = snapshot(runs_dir)
    result = runner.invoke(app, args, env={"COLUMNS": "300"})
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        args,
        repr(result.exception),
    )
    if result.exit_code != 0:
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), (args, result.output)
    changed = {p for p, mtime in snapshot(runs_dir).items() if before.get(p) != mtime}
    if result.exit_code != 0 or not may_train:
        assert not changed, (args, sorted(changed))
        return
    # A successful train: only its own run folder and lock are new, and the run is finished and ok.
    touched = {Path(p).relative_to(runs_dir).parts[:2] for p in changed if Path(p) != runs_dir}
    names = {parts[0] for parts in touched if parts[0] != ".locks"}
    locks = {parts[1] for parts in touched if parts[0] == ".locks" and len(parts) > 1}
    # A train of settings an earlier example already trained (`0` and `-0`) skips the finished run:
    # it takes that run's lock and changes nothing else.
    finished = {f"{row.run_id}.lock" for row in list_runs(runs_dir) if row.status == "finished"}
    assert len(names) <= 1 and locks <= {f"{name}.lock" for name in names} | finished, (args, sorted(changed))
    for row in list_runs(runs_dir):
        if row.run_id in names:
            assert (row.status, row.health) == ("finished", "ok"), (args, row)


@pytest.fixture
def fresh_runs(place, tmp_path) -> Path:
    copy = tmp_path / "runs"
    shutil.copytree(place["runs"], copy)
    return copy


TRAIN_FLAGS = ["--" + flag.param.replace("_", "-") for flag in flags() if flag.hint is not bool]


@FUZZ
@given(data=st.data())
def test_train_with_hostile_settings_succeeds_or_refuses_in_one_line(fresh_runs, data):
    chosen = data.draw(st.lists(st.sampled_from(TRAIN_FLAGS), min_size=1, max_size=2, unique=True))
    given_flags = [part for flag in chosen for part in (flag, data.draw(HOSTILE, label=flag))]
    run_contract(["train", *TINY, "--runs-dir", str(fresh_runs), *given_flags], fresh_runs, may_train=True)


@FUZZ
@given(data=st.data())
def test_train_with_a_hostile_runs_folder_refuses_in_one_line(place, data):
    # Only folders no run can be written to: "" (the working folder) or "/" would be trained into.
    unusable = [
        place["file"],
        place["file"] / "runs",
        place["loop"],
        place["loop"] / "runs",
        Path("/dev/null"),
    ]
    target = str(data.draw(st.sampled_from(unusable)))
    run_contract(["train", *TINY, "--runs-dir", target], place["runs"])
    assert not (place["file"].is_dir() or place["loop"].exists())


@FUZZ
@given(data=st.data())
def test_eval_with_hostile_options_succeeds_or_refuses_in_one_line(place, data):
    run = next(p for p in place["runs"].iterdir() if not p.name.startswith("."))
    option = data.draw(
        st.sampled_from(["--seed", "--episodes", "--crash-before", "--gif", "--render", "RUN"])
    )
    if option == "--gif":
        value = data.draw(st.one_of(paths(place), st.just(str(place["missing"] / "x.gif"))))
    else:
        value = data.draw(HOSTILE if option in ("--seed", "--crash-before") else CHEAP)
    if option == "RUN":
        value = data.draw(st.one_of(paths(place), WORDS))
    if option == "RUN":
        args = ["eval", value, "--runs-dir", str(place["runs"])]
    else:
        args = ["eval", str(run), "--episodes", "2", option, value]
    run_contract(args, place["runs"])


@FUZZ
@given(data=st.data())
def test_horizon_with_hostile_options_succeeds_or_refuses_in_one_line(place, monkeypatch, data):
    from prefmorl_cli.reference import horizon
    from prefmorl_cli.training.evaluation import EvalSummary

    def solve(env, gamma, charge_weight=0.0, charge_below=0, tolerance=1e-6):
        assert gamma is None or 0 < gamma < 1, gamma
        return lambda obs: obs[:, 0].astype(int) * 0

    summary = EvalSummary(**{name: 1.0 for name in EvalSummary.__dataclass_fields__})
    monkeypatch.setattr(horizon, "solve", solve)
    monkeypatch.setattr(horizon, "play", lambda policy, env, episodes, seed: summary)
    option = data.draw(
        st.sampled_from(["--gamma", "--charge-weight", "--charge-below", "--episodes", "--seed"])
    )
    args = ["horizon", option, data.draw(HOSTILE if option != "--episodes" else CHEAP)]
    if option == "--charge-weight":
        args += ["--charge-below", "6"]
    elif option == "--charge-below":
        args += ["--charge-weight", "1"]
    run_contract(args, place["runs"])


@FUZZ
@given(data=st.data())
def test_bench_with_hostile_options_succeeds_or_refuses_in_one_line(place, monkeypatch, data):
    from prefmorl_cli import bench

    def never(**kwargs):
        raise ValueError(f"stub reached with {kwargs}")  # one line: the arguments got past the checks

    for name in ("bench_env", "bench_train", "bench_sb3"):
        monkeypatch.setattr(bench, name, never)
    command = data.draw(st.sampled_from(["env", "train", "sb3"]))
    options = {"env": ["--steps", "--seed"], "train": ["--steps", "--seed", "--members"]}
    option = data.draw(st.sampled_from(options.get(command, ["--steps", "--seed", "--episodes"])))
    run_contract(["bench", command, option, data.draw(HOSTILE)], place["runs"])


@FUZZ
@given(data=st.data())
def test_plot_compare_and_runs_with_hostile_options_succeed_or_refuse_in_one_line(place, tmp_path, data):
    runs_dir = str(place["runs"])
    command = data.draw(st.sampled_from(["plot", "compare", "runs"]))
    if command == "plot":
        figure = data.draw(st.sampled_from(["fig3a", "fig3b", "weights", "all", "fig9", ""]))
        # Outputs that must be refused (a folder, a loop, a missing folder, a wrong suffix): a figure
        # that is drawn is the business of the plot tests.
        outs = [
            tmp_path,
            place["loop"],
            place["missing"] / "x.png",
            tmp_path / "x.jpg",
            place["file"] / "x.png",
        ]
        out = str(data.draw(st.sampled_from(outs)))
        args = ["plot", figure, "--runs-dir", runs_dir, "--out", out]
    elif command == "compare":
        option = data.draw(st.sampled_from(["--baseline", "--group-by", "--format", "--runs-dir"]))
        value = data.draw(st.one_of(WORDS, st.sampled_from(["method=", "=dqn", "seed=1", "method=x"])))
        if option == "--runs-dir":
            value = data.draw(paths(place))
            args = ["compare", "--no-planner", "--runs-dir", value]
        else:
            args = ["compare", "--no-planner", "--runs-dir", runs_dir, option, value]
    else:
        args = ["runs", "--runs-dir", data.draw(paths(place))]
    run_contract(args, place["runs"])


@FUZZ
@given(data=st.data())
def test_sweep_with_hostile_options_and_files_refuses_in_one_line_or_plans(place, tmp_path, data):
    spec = tmp_path / "sweep.toml"
    setting = data.draw(
        st.sampled_from(["seed", "total_steps", "dqn.gamma", "dqn.hidden", "env.station", "x"])
    )
    value = data.draw(
        st.one_of(st.sampled_from(["-1", "0", "nan", "inf", "[]", "[0, 0]", "'a'", "1e400"]), NUMBERS)
    )
    table = data.draw(st.sampled_from(["[base]", "[[grid]]", "", "[other]"]))
    spec.write_text(f"{table}\n{setting} = {value}\n")
    option = data.draw(st.sampled_from(["--workers", "--runs-dir", "--engine", None]))
    args = ["sweep", str(spec), "--dry-run"]
    if option == "--runs-dir":
        args += [option, data.draw(paths(place))]
    else:
        args += ["--runs-dir", str(place["runs"])]
        if option is not None:
            args += [option, data.draw(HOSTILE)]
    run_contract(args, place["runs"])


#: The task surfaces: which task, its objectives and its env kwargs, hostile and fair.
TASKS = st.sampled_from(["efficient-delivery", "minigrid-doorkey", "gym", "nope", "", "mo-lunar-lander-v3"])
ENV_IDS = st.sampled_from(["mo-mountaincar-v0", "mo-lunar-lander-v3", "CartPole-v1", "nope-v0", "", "a:b"])
INDICES = st.sampled_from(["0", "1", "2", "3", "-1", "1024", "1,2", "1,1", "0,1", "", "none", "x", "1,nan"])
ENV_KWARGS = st.sampled_from(
    [
        "{}", '{"size": 5}', '{"size": 6}', '{"size": 1000000}', '{"size": -1}', '{"size": "5"}',
        '{"size": 5.0}', '{"size": true}', '{"max_steps": 0}', '{"max_steps": 30}', '{"max_steps": null}',
        '{"max_episode_steps": 50}', '{"episode_length": 20}', '{"station": [9, 9]}', '{"station": [99, 0]}',
        '{"x": 1}', "[1]", "null", "1", "{", '{"size": 1e400}',
    ]
)  # fmt: skip
TASK_FLAGS = {
    "--task": TASKS,
    "--env": ENV_IDS,
    "--primary": INDICES,
    "--helpers": INDICES,
    "--env-kwargs": ENV_KWARGS,
    "--objectives": st.sampled_from(["1", "2", "3", "4", "0", "x"]),
    "--env-size": st.sampled_from(["10", "5", "0", "1000000"]),
    "--n-step": st.sampled_from(["1", "2", "100", "101", "150", "250", "251", "1001"]),
    "--expert-weights": st.sampled_from(["1,0.5,0.5", "1,1", "0,1", "1", "1,nan", ""]),
    "--method": st.sampled_from(["pmorl", "dqn", "expert"]),
}


@FUZZ
@given(data=st.data())
def test_train_with_hostile_task_settings_succeeds_or_refuses_in_one_line(fresh_runs, data):
    chosen = data.draw(st.lists(st.sampled_from(sorted(TASK_FLAGS)), min_size=1, max_size=4, unique=True))
    given_flags = [part for flag in chosen for part in (flag, data.draw(TASK_FLAGS[flag], label=flag))]
    run_contract(["train", *TINY, "--runs-dir", str(fresh_runs), *given_flags], fresh_runs, may_train=True)


@FUZZ
@given(data=st.data())
def test_sweep_with_hostile_task_settings_refuses_in_one_line_or_plans(place, tmp_path, data):
    spec = tmp_path / "sweep.toml"
    settings = {
        "task": st.sampled_from(['"minigrid-doorkey"', '"efficient-delivery"', '"nope"', "1", '""']),
        "env.id": st.sampled_from(['"mo-mountaincar-v0"', '"CartPole-v1"', '"nope-v0"', "[]"]),
        "env.kwargs": st.sampled_from(
            ["{ size = 5 }", "{ size = 1000000 }", "{ max_steps = 0 }", "{ x = 1 }", "1"]
        ),
        "primary": st.sampled_from(["0", "1", "-1", "99", '"a"', "[0, 1]"]),
        "helpers": st.sampled_from(["[1]", "[1, 2]", "[[1], [2]]", "[7]", "[]", "1", '"1"']),
        "objectives": st.sampled_from(["3", "2", "[3, 2]", "5"]),
        "env.size": st.sampled_from(["10", "6", "2"]),
        "dqn.n_step": st.sampled_from(["150", "251", "1001"]),
    }  # fmt: skip
    chosen = data.draw(st.lists(st.sampled_from(sorted(settings)), min_size=1, max_size=3, unique=True))
    lines = [f"{key} = {data.draw(settings[key], label=key)}" for key in chosen]
    spec.write_text("[base]\ntotal_steps = 400\n" + "\n".join(lines) + "\n")
    run_contract(["sweep", str(spec), "--dry-run", "--runs-dir", str(place["runs"])], place["runs"])
