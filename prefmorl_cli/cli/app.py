"""The `prefmorl` command line: each command parses, builds a config, calls one library function, prints."""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text
from typer.core import TyperOption

from prefmorl_cli import __version__
from prefmorl_cli.arguments import check_arguments, check_folder, check_output_file
from prefmorl_cli.cli.errors import OneLineErrors
from prefmorl_cli.cli.options import with_config_options
from prefmorl_cli.config import EVALUATION_SEED, TrainConfig
from prefmorl_cli.experiment.sweeps import ENGINES


def _flag_type(option: TyperOption, ctx: Any) -> str | None:
    """A flag takes no value, so its help shows no type; any other option shows Typer's."""
    return None if option.is_flag and not option.count else _typer_type(option, ctx)


# Typer 0.29 prints a flag's type as if it took a value (`--overwrite <bool>`, `--help <bool>`).
_typer_type = TyperOption.display_type_rich
TyperOption.display_type_rich = _flag_type  # type: ignore[method-assign]

app = typer.Typer(
    cls=OneLineErrors,
    help="Preference multi-objective RL: learn state-dependent weights of helper objectives from "
    "trajectory preferences, and train a DQN on them.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(help="Benchmarks that print their figures.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
console = Console()
err_console = Console(stderr=True)
RUNS_DIR_HELP = "Folder that holds one sub-folder per run."

# Options with a fixed set of values are Literals: Typer lists the choices in --help and refuses any
# other value with a usage error before the command starts. The figure names are analysis.compare's
# FIGURES (a test holds them equal): importing that module here would slow every command's start.
Figure = Literal["fig3a", "fig3b", "weights", "ablations", "helpers", "all"]
TableFormat = Literal["table", "long", "csv", "markdown"]
BenchFormat = Literal["table", "markdown"]
BenchTask = Literal["efficient-delivery", "mo-lunar-lander-v3"]
Engine = Literal[ENGINES]  # type: ignore[valid-type]
# "" is the old spelling of "none", still accepted.
Render = Literal["none", "ansi", ""]


def _version(value: bool) -> None:
    if value:
        console.print(f"prefmorl {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """prefmorl: preference multi-objective RL on the Efficient Delivery benchmark."""


@contextmanager
def clear_errors() -> Iterator[None]:
    """Turn the library's expected errors into one line on stderr and exit code 1, never a traceback."""
    from prefmorl_cli.experiment.runner import RunFailed
    from prefmorl_cli.experiment.store import StoreError

    try:
        yield
    except (StoreError, RunFailed, ValueError, FileNotFoundError, PermissionError) as error:
        # No markup: a message may hold brackets ("[base]") that rich would take for tags.
        err_console.print(Text.assemble(("error:", "bold red"), f" {error}"), highlight=False, soft_wrap=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        err_console.print("[bold red]interrupted[/]")
        raise typer.Exit(130) from None


def _warn(message: str) -> None:
    err_console.print(f"[yellow]warning:[/] {message}", highlight=False, soft_wrap=True)


def _named_runs(runs: list[str] | None, sweeps: list[Path] | None) -> list[str]:
    """The runs named on the command line and those of the sweep files, in that order."""
    from prefmorl_cli.experiment.store import run_id_for
    from prefmorl_cli.experiment.sweeps import SweepError, load_sweep

    named = list(runs or [])
    for path in sweeps or []:
        try:
            named += [run_id_for(config) for config in load_sweep(path).configs]
        except SweepError as error:
            raise ValueError(str(error)) from None
    return named


def _note(message: str) -> None:
    err_console.print(message, highlight=False, soft_wrap=True)


def _set_threads() -> None:
    from prefmorl_cli.experiment.runner import training_process

    training_process()


def _param(name: str, annotation: Any, default: Any) -> inspect.Parameter:
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=annotation)


TRAIN_EXTRA = [
    _param("runs_dir", Path, typer.Option(Path("runs"), "--runs-dir", help=RUNS_DIR_HELP)),
    _param("name", str, typer.Option("", "--name", help="Run id (default: derived from the config).")),
    _param(
        "overwrite",
        bool,
        typer.Option(False, "--overwrite", help="Start the run over, replacing what is stored under its id."),
    ),
]


@app.command("train")
@with_config_options(TRAIN_EXTRA)
def train_command(config: TrainConfig, runs_dir: Path, name: str, overwrite: bool) -> None:
    """Train one agent and store its config, metrics and checkpoint under the runs folder.

    The same config run again does nothing if it finished, and resumes from its last checkpoint if
    it was interrupted (failed, killed or crashed).
    """
    from prefmorl_cli.experiment.runner import train_and_store
    from prefmorl_cli.tasks import check_task, resolve, task_of

    _set_threads()
    with clear_errors():
        config = resolve(config)
        check_task(config)  # an env that cannot be learnt on is refused before the progress bar
        say = lambda message: err_console.print(message, highlight=False)  # noqa: E731
        score = task_of(config).score_column
        with training_progress(config.total_steps, score) as progress:
            outcome = train_and_store(config, runs_dir, name or None, overwrite, progress, say)
    if outcome.action == "skipped":
        console.print(f"already finished: {outcome.run.path} (--overwrite trains it again)")
        return
    final = outcome.summary
    title = f"{config.method}, {len(config.objective_indices)} objective(s), gamma {config.dqn.gamma}"
    console.print(eval_table(f"{title}, after {final['env_step']:,} env steps", final))
    console.print(f"run folder: {outcome.run.path}", soft_wrap=True)  # a path stays one line


def eval_table(title: str, summary: dict, early_crash: tuple[int, float] | None = None) -> Table:
    """One row of evaluation means (the task's summary columns), as `train` ends and `eval` prints
    them; `early_crash` (step, rate) adds the share of episodes that crashed before that step."""
    table = Table(title=title)
    shown = {k: v for k, v in summary.items() if k not in ("env_step", "episodes")}
    columns = [column.replace("_", " ") for column in shown]
    cells = [
        (f"{v:.1f}" if k == "length" else f"{v:.2f}") if isinstance(v, float) else str(v)
        for k, v in shown.items()
    ]
    if early_crash is not None:
        at = columns.index("length") if "length" in columns else len(columns)
        columns.insert(at, f"crashed before t={early_crash[0]}")
        cells.insert(at, f"{early_crash[1]:.2f}")
    for column in columns:
        table.add_column(column, justify="right")
    table.add_row(*cells)
    return table


@contextmanager
def training_progress(total: int, score: str = "deliveries") -> Iterator[Callable[[int, dict], None]]:
    columns = (
        BarColumn(bar_width=16),
        TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
        TextColumn("{task.fields[rate]:,.0f}/s"),
        TextColumn(score.replace("_", " ") + " {task.fields[deliveries]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    # Drawn from the first step on, so that a run refused before it trains prints its one line only.
    bar = Progress(*columns, console=console, transient=False)
    try:
        task = bar.add_task("train", total=total, rate=0.0, deliveries="-")
        start = time.perf_counter()
        last = [0.0]
        first: list[int] = []  # the step a resumed run starts from, for an honest rate

        def update(env_steps: int, latest_eval: dict) -> None:
            now = time.perf_counter()
            if not first:
                bar.start()
                first.append(env_steps)
                bar.update(task, completed=env_steps)
            if now - last[0] < 0.2 and env_steps < total:  # rich redraws ~10x/s anyway
                return
            last[0] = now
            deliveries = f"{latest_eval[score]:.2f}" if latest_eval else "-"
            rate = (env_steps - first[0]) / max(now - start, 1e-9)
            bar.update(task, completed=env_steps, rate=rate, deliveries=deliveries)

        yield update
    finally:
        bar.stop()


@app.command("eval")
def eval_command(
    run: Path = typer.Argument(
        None, help="Run folder (or run id under --runs-dir); optional with --planner."
    ),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help=RUNS_DIR_HELP),
    episodes: int = typer.Option(100, min=1, help="Evaluation episodes."),
    seed: int = typer.Option(None, help="First episode seed (default: the run's evaluation seed)."),
    render: Render = typer.Option(
        "none", metavar="<none|ansi>", help="ansi: play one episode in the terminal."
    ),
    gif: Path = typer.Option(None, help="Write an animation of one episode to this GIF file."),
    planner: bool = typer.Option(
        False, "--planner", help="Evaluate the scripted planner instead of an agent."
    ),
    crash_before: int = typer.Option(
        90, min=1, help="Also report the share of episodes that crashed before this step."
    ),
) -> None:
    """Evaluate a stored agent (or the scripted planner) on fixed seeded episodes, by the run's protocol
    (greedy unless its task sets eval_epsilon)."""
    from prefmorl_cli.experiment.store import resolve_runs
    from prefmorl_cli.tasks import env_kwargs, load_entry_point, sees_helper_returns, task_label, task_of
    from prefmorl_cli.training.evaluation import (
        early_crash_rate,
        evaluation_policy,
        one_episode_policy,
        task_episodes,
    )

    _set_threads()
    with clear_errors():
        check_arguments(seed=seed, episodes=episodes, crash_before=crash_before)
        if gif is not None:
            check_output_file("--gif", gif, (".gif",))
        if run is None and not planner:
            raise ValueError("name a RUN to evaluate, or pass --planner")
        stored = resolve_runs(runs_dir, [str(run)])[0] if run is not None else None
        config = stored.config if stored is not None else TrainConfig()
        first_seed = config.eval_seed if seed is None else seed
        task, kwargs = task_of(config), env_kwargs(config)
        drawing = render == "ansi" or gif is not None
        # --planner and --render/--gif are the task's to offer (`Task.planner`, `Task.playback`).
        if planner and task.planner is None:
            raise ValueError(f"--planner: {task_label(config)} has no scripted planner")
        if drawing and task.playback is None:
            raise ValueError(f"--render and --gif: {task_label(config)} has no drawing of its episodes")
        if drawing and not planner and sees_helper_returns(config):
            raise ValueError(
                "--render and --gif: the run's agent also reads the episode's helper returns "
                "(learner.helper_returns_input), which a drawing does not feed it; use --planner or "
                "eval without a drawing"
            )
        if planner:
            name, policy = "planner", None
            frame, player = load_entry_point(task.planner)(kwargs, episodes, first_seed)
            protocol = "greedy"
        else:
            from prefmorl_cli.experiment.runner import load_agent

            agent, _ = load_agent(stored)
            name, policy, player = stored.run_id, evaluation_policy(agent, config, first_seed), None
            frame = task_episodes(policy, config, episodes, first_seed)
            epsilon = config.task.eval_epsilon
            protocol = "greedy" if epsilon == 0 else f"epsilon {epsilon:g}"
        if drawing:
            if policy is not None:  # the player shows the env's observations of one episode
                policy = one_episode_policy(policy, config)
            load_entry_point(task.playback)(
                policy, kwargs, first_seed, ansi=render == "ansi", gif=gif, console=console, planner=player
            )
    title = f"{name}: {protocol} evaluation, {episodes} episodes from seed {first_seed}"
    # The share that crashed early, for a task whose episodes record crashes.
    early = (crash_before, early_crash_rate(frame, crash_before)) if "crashed" in frame else None
    console.print(eval_table(title, task.summary(frame), early))


#: The columns of `prefmorl runs`; the first four are never cut. The table leaves out what the run id
#: says (objectives, gamma, seed: `pmorl-obj3-g0.9-s0-...`), so that it fits 80 columns.
#: The task too: a task's run ids start with it (unless its ids predate other tasks: `Task.id_prefix`),
#: and a listing of one task's runs has no task column. The last column is the task's score, headed
#: by the task's score column when every run is of one task.
RUNS_COLUMNS = ("run", "status", "method", "variant", "task", "objectives", "gamma", "seed", "steps", "score")
RUNS_IN_ID = frozenset(("task", "objectives", "gamma", "seed"))
RUNS_CSV = (
    "run_id", "task", "status", "health", "method", "variant", "objectives", "gamma", "seed", "steps",
    "env_step", "score", "error",
)  # fmt: skip


@app.command("runs")
def runs_command(
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help=RUNS_DIR_HELP),
    fmt: TableFormat = typer.Option(
        "table",
        "--format",
        help="table (one block per run if it does not fit the width), long, or csv or markdown.",
    ),
) -> None:
    """List the runs: status (running, finished, failed, killed, crashed, corrupt), variant, progress
    and final deliveries; the error of a run that failed or does not read."""
    from prefmorl_cli.cli.tables import Rows, show, to_csv
    from prefmorl_cli.experiment.store import list_runs
    from prefmorl_cli.tasks import find_task

    with clear_errors():
        check_folder("--runs-dir", runs_dir, must_exist=True)
        listed = list_runs(runs_dir)
        variants = [_variant_of(row) for row in listed]
    if fmt == "csv":
        records = [
            [row.run_id, row.task, row.status, row.health, row.method, variant, row.objectives, row.gamma,
             row.seed, row.steps, row.env_step, row.final_score, row.error]
            for row, variant in zip(listed, variants, strict=True)
        ]  # fmt: skip
        typer.echo(to_csv(RUNS_CSV, records), nl=False)
        return
    cells = []
    errors = any(row.error is not None for row in listed)
    for row, variant in zip(listed, variants, strict=True):
        if row.steps is None:
            steps = "-"
        elif row.env_step is not None and row.env_step < row.steps:
            steps = f"{row.env_step:,} / {row.steps:,}"  # spaced: it may wrap there
        else:
            steps = f"{row.steps:,}"
        # A finished run whose files do not read is not what "finished" promises.
        status = row.status
        if row.health == "corrupt" and status != "corrupt":
            status += ", corrupt"
        cell = [
            row.run_id,
            status,
            row.method or "-",
            variant,
            row.task or "-",
            "-" if row.objectives is None else str(row.objectives),
            "-" if row.gamma is None else f"{row.gamma:g}",
            "-" if row.seed is None else str(row.seed),
            steps,
            "-" if row.final_score is None else f"{row.final_score:.2f}",
        ]
        if errors:
            cell.append(row.error or "")
        cells.append(cell)
    columns = RUNS_COLUMNS[:-1] + ("score",) + (("error",) if errors else ())
    tasks = {row.task for row in listed if row.task is not None}
    if len(tasks) <= 1:
        # Runs of one task: no task column, and the score headed by the task's score column.
        task = columns.index("task")
        known = find_task(next(iter(tasks))) if tasks else None
        score = known.score_column if known is not None else "score"
        columns = tuple(score if c == "score" else c for c in columns if c != "task")
        cells = [cell[:task] + cell[task + 1 :] for cell in cells]
    rows = Rows(
        f"runs in {runs_dir}",
        columns,
        cells,
        keys=frozenset(RUNS_COLUMNS[:4]),
        left=frozenset(("run", "status", "method", "variant", "error")) & set(columns),
        not_in_table=RUNS_IN_ID & set(columns),
    )
    show(rows, console, fmt)


def _variant_of(row: Any) -> str:
    """The run's variant (how its config differs from the defaults), "-" when its config is unreadable."""
    from prefmorl_cli.analysis.compare import variant
    from prefmorl_cli.experiment.store import StoreError, open_run

    if row.health == "corrupt":
        return "-"
    try:
        return variant(open_run(row.path).config)
    except (StoreError, ValueError):
        return "-"


@app.command("sweep")
def sweep_command(
    spec: Path = typer.Argument(..., help="Sweep file (TOML): the grid of settings, see sweeps/fig3.toml."),
    engine: Engine = typer.Option("local", help="local: a subprocess per run; ray: Ray tasks."),
    workers: int = typer.Option(None, help="Runs at once (default: the number of cores)."),
    address: str = typer.Option(None, help="Ray cluster address ('auto' for the one this machine is in)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help=RUNS_DIR_HELP),
    dry_run: bool = typer.Option(
        False, "--dry-run", help="List the runs and whether each is done; train none."
    ),
) -> None:
    """Run every config of a sweep file that has not finished: skip finished runs, resume interrupted ones."""
    from prefmorl_cli.experiment.sweeps import SweepError, load_sweep, run_sweep

    with clear_errors():
        check_folder("--runs-dir", runs_dir)
        check_arguments(workers=workers)
        try:
            sweep = load_sweep(spec)
            if any(config.tensorboard for config in sweep.configs):
                from prefmorl_cli.experiment.tensorboard import require_tensorboard

                require_tensorboard()
            if dry_run:
                from prefmorl_cli.cli.tables import show

                show(sweep_plan(sweep.configs, runs_dir), console)
                return
            with sweep_progress(sweep.name, len(sweep.configs)) as report:
                state = run_sweep(sweep.configs, runs_dir, engine, workers, address, report)
        except SweepError as error:
            raise ValueError(str(error)) from None
    console.print(sweep_summary(state))
    if state.count("failed") or state.count("killed"):
        raise typer.Exit(1)


@app.command("tensorboard")
def tensorboard_command(
    runs: list[str] = typer.Argument(None, help="Run ids or folders (default: every run of --runs-dir)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help=RUNS_DIR_HELP),
    sweeps: list[Path] = typer.Option(
        None, "--sweep", help="Take the runs of this sweep file (repeatable), as if named one by one."
    ),
) -> None:
    """Print the `tensorboard` command that shows the named runs' events (runs trained with
    --tensorboard, or `tensorboard = true` in a sweep file), each under its run id."""
    from prefmorl_cli.experiment.store import resolve_runs
    from prefmorl_cli.experiment.tensorboard import FOLDER, logdir_spec

    with clear_errors():
        check_folder("--runs-dir", runs_dir, must_exist=True)
        names = _named_runs(runs, sweeps)
        if not names:
            typer.echo(f"tensorboard --logdir {runs_dir}")
            return
        # A run named on the command line must exist; a sweep's runs may not have started yet.
        swept = [n for n in names[len(runs or []) :] if (runs_dir / n / "manifest.json").is_file()]
        named = resolve_runs(runs_dir, [*(runs or []), *swept])
        written = {r.run_id: r.path for r in named if (r.path / FOLDER).is_dir()}
        if not written:
            raise ValueError("none of the named runs has TensorBoard events: train them with --tensorboard")
        if len(written) < len(names):
            _note(f"{len(names) - len(written)} of the {len(names)} runs have no TensorBoard events "
                  "(not trained yet, or trained without --tensorboard)")  # fmt: skip
    typer.echo(f"tensorboard --logdir_spec {logdir_spec(written)}")


def sweep_plan(configs: list, runs_dir: Path) -> Any:
    """The runs of a sweep and whether each is done, as `tables.Rows` whose run ids are never cut."""
    from prefmorl_cli.cli.tables import Rows
    from prefmorl_cli.experiment.runner import finished_run
    from prefmorl_cli.experiment.store import run_id_for

    cells = [
        [run_id_for(c), c.method, str(len(c.objective_indices)), f"{c.dqn.gamma:g}", str(c.seed),
         f"{c.total_steps:,}", "yes" if finished_run(c, runs_dir) is not None else "no"]
        for c in configs
    ]  # fmt: skip
    columns = ("run", "method", "objectives", "gamma", "seed", "steps", "done")
    keys = frozenset(("run", "method"))
    return Rows(
        f"{len(configs)} runs",
        columns,
        cells,
        keys=keys,
        left=keys | {"done"},
        not_in_table=RUNS_IN_ID & set(columns),
    )


def sweep_summary(state: Any) -> Table:
    """Counts per outcome, and a line for every run that did not end well."""
    table = Table(title=f"sweep: {state.done} of {state.total} runs")
    table.add_column("outcome")
    table.add_column("runs", justify="right")
    for status in ("trained", "skipped", "elsewhere", "failed", "killed"):
        if state.count(status):
            label = "running in another process" if status == "elsewhere" else status
            table.add_row(label, str(state.count(status)))
    for outcome in state.outcomes:
        if outcome["status"] in ("failed", "killed"):
            err_console.print(
                f"{outcome['status']}: {outcome['run_id']}: {outcome['message']}", highlight=False
            )
    return table


@contextmanager
def sweep_progress(name: str, total: int) -> Iterator[Callable[[Any], None]]:
    columns = (
        TextColumn("{task.description}"),
        BarColumn(bar_width=20),
        TextColumn("{task.completed}/{task.total} runs"),
        TextColumn("{task.fields[counts]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(f"sweep {name}", total=total, counts="")
        skipped_at_start: list[int] = []

        def update(state: Any) -> None:
            if not skipped_at_start:  # runs finished before this sweep must not speed up the ETA
                skipped_at_start.append(state.done)
                bar.reset(task, total=total - state.done, counts="")
            counts = (
                f"{state.running} running, {state.count('failed')} failed"
                + (f", {state.count('killed')} killed" if state.count("killed") else "")
                + (f", {skipped_at_start[0]} already done" if skipped_at_start[0] else "")
            )
            bar.update(task, completed=state.done - skipped_at_start[0], counts=counts)

        yield update


@app.command("compare")
def compare_command(
    runs: list[str] = typer.Argument(None, help="Run ids or folders (default: every finished run)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help=RUNS_DIR_HELP),
    sweeps: list[Path] = typer.Option(
        None, "--sweep", help="Take the runs of this sweep file (repeatable), as if named one by one."
    ),
    group_by: str = typer.Option("method,objectives,gamma,variant", help="Comma-separated grouping keys."),
    fmt: TableFormat = typer.Option(
        "table",
        "--format",
        help="table (one block per group if it does not fit the width), long, or csv or markdown.",
    ),
    planner: bool = typer.Option(True, "--planner/--no-planner", help="Add the mean as % of the planner's."),
    skip_bad: bool = typer.Option(
        False, "--skip-bad", help="Leave out named runs that are unfinished or corrupt."
    ),
    baseline: str = typer.Option(
        "",
        help="KEY=VALUE: the runs every group is compared with, e.g. variant=paper (default: method=dqn, "
        "or no differences if there is no dqn run).",
        show_default=False,
    ),
    best_fixed: bool = typer.Option(
        True,
        "--best-fixed/--no-best-fixed",
        help="Fold the expert runs evaluated on validation episodes into one row, the weighting they "
        "choose, scored on the evaluation episodes; --no-best-fixed lists them with their validation scores.",
    ),
    metric: str = typer.Option(
        "",
        help="Compare this column of the final evaluation instead of the task's score (e.g. success_rate, "
        "return_shaping), or 'return': the objectives' returns summed as the env's own reward does.",
    ),
) -> None:
    """Final evaluation deliveries per group: the mean with its 95% t interval, the IQM, the
    difference to the dqn baseline with Welch's interval, the probability that a run beats a baseline
    run with its interval, and the mean as % of the scripted planner's. A row marked with a dagger
    holds runs on the seeds its preset or fixed weighting was chosen on; best-fixed is reported on
    the chosen weighting's runs on other seeds when the store has some."""
    from prefmorl_cli.analysis.compare import TITLE, compare_runs, legend, table_cells
    from prefmorl_cli.cli.tables import Rows, show

    with clear_errors():
        keys = [k.strip() for k in group_by.split(",") if k.strip()]
        key, sep, value = baseline.partition("=")
        if baseline and (not sep or not key.strip() or not value.strip()):
            raise ValueError(f"--baseline takes KEY=VALUE, e.g. method=dqn, got {baseline!r}")
        frame = compare_runs(
            runs_dir,
            names=_named_runs(runs, sweeps),
            group_by=keys,
            planner=planner,
            skip_bad=skip_bad,
            best_fixed=best_fixed,
            baseline=(key.strip(), value.strip()) if baseline else None,
            metric=metric.strip() or None,
            say=_note,
        )
    if fmt == "csv":
        typer.echo(frame.to_csv(index=False), nl=False)
        return
    columns, cells = table_cells(frame)
    # The keys that name a group stay whole; the other keys and the estimates may wrap.
    names = frozenset(keys) & {"method", "variant", "run_id"}
    # The runs' own score: "deliveries per episode" for the benchmark, the task's label otherwise.
    title = TITLE.replace("deliveries per episode", frame.attrs.get("score_label", "deliveries per episode"))
    title = title.replace("greedy", frame.attrs.get("protocol", "greedy"))
    show(Rows(title, columns, cells, keys=names, left=names, notes=tuple(legend(frame))), console, fmt)


@app.command("plot")
def plot_command(
    figure: Figure = typer.Argument(
        ...,
        help="The figure to draw (helpers: W's weight of each helper and how often it was done); "
        "all: fig3a, fig3b and weights into runs/figures/.",
    ),
    runs: list[str] = typer.Argument(None, help="Run ids or folders (default: every finished run)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help=RUNS_DIR_HELP),
    sweeps: list[Path] = typer.Option(
        None, "--sweep", help="Take the runs of this sweep file (repeatable), as if named one by one."
    ),
    out: Path = typer.Option(None, help="Output file; the suffix picks the format (.png, .pdf, .svg)."),
    run: str = typer.Option("", help="For `weights`: the run to draw (default: the first pmorl run)."),
    skip_bad: bool = typer.Option(
        False, "--skip-bad", help="Leave out named runs that are unfinished or corrupt."
    ),
) -> None:
    """Draw a figure from the stored runs."""
    from prefmorl_cli.analysis.compare import FIGURE_3, make_figure

    _set_threads()
    with clear_errors():
        if figure == "all" and out is not None:
            raise ValueError("--out names one file: draw one figure, or leave --out out with 'all'")
        for name in FIGURE_3 if figure == "all" else (figure,):
            path = make_figure(
                name,
                runs_dir,
                out=out,
                run_name=run or None,
                names=_named_runs(runs, sweeps),
                skip_bad=skip_bad,
                say=_warn,
            )
            console.print(f"wrote {path}", soft_wrap=True)  # a path stays one line


@app.command("horizon")
def horizon_command(
    gamma: list[float] = typer.Option(
        [0.9], "--gamma", help="Discount of the solved objective (repeatable)."
    ),
    charge_weight: list[float] = typer.Option(
        [0.0],
        "--charge-weight",
        help="Reward of an arrival at the station (repeatable; pairs with --charge-below).",
    ),
    charge_below: list[int] = typer.Option(
        [0], "--charge-below", help="An arrival counts only with at most this much battery (before the step)."
    ),
    episodes: int = typer.Option(1_000, min=1, help="Evaluation episodes each policy plays."),
    seed: int = typer.Option(EVALUATION_SEED, help="First env seed of the evaluation episodes."),
) -> None:
    """Exact optimal play of the game without the accelerator: each gamma and charge weighting against
    the undiscounted optimum, to bound what a learner with that discount and reward can reach."""
    from prefmorl_cli.reference.horizon import play, solve

    with clear_errors():
        check_arguments(
            gamma=gamma, charge_weight=charge_weight, charge_below=charge_below, episodes=episodes, seed=seed
        )
        if len(charge_weight) != len(charge_below):
            raise ValueError("give --charge-weight and --charge-below the same number of times")
        from prefmorl_cli.envs.delivery import EnvConfig

        env = EnvConfig()
        best = play(solve(env, None), env, episodes, seed)
        table = Table(title=f"Efficient Delivery without the accelerator, {episodes} evaluation episodes")
        for column in ("objective", "deliveries", "% of optimum", "crash rate", "charges"):
            table.add_column(column, justify="left" if column == "objective" else "right")
        rows = [("optimum (undiscounted)", best)]
        for g in gamma:
            for weight, below in zip(charge_weight, charge_below, strict=True):
                name = f"gamma {g}, " + (
                    f"charge {weight:g} at battery <= {below}" if weight else "deliveries"
                )
                rows.append((name, play(solve(env, g, weight, below), env, episodes, seed)))
        for name, r in rows:
            share = f"{100 * r.deliveries / best.deliveries:.0f}%"
            table.add_row(name, f"{r.deliveries:.2f}", share, f"{r.crash_rate:.2f}", f"{r.charges:.2f}")
    console.print(table)


BENCH_FORMAT = typer.Option(
    "table", "--format", help="table, or markdown (a pipe table that no terminal width wraps)."
)


def print_bench(title: str, columns: list[str], rows: list[list[str]], fmt: str) -> None:
    """A benchmark's figures as a rich table, or as a markdown pipe table with its title above."""
    if fmt == "markdown":
        lines = [title, "", "| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
        typer.echo("\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows]))
        return
    table = Table(title=title)
    for i, column in enumerate(columns):
        table.add_column(column, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    console.print(table)


@bench_app.command("env")
def bench_env_command(
    steps: int = typer.Option(200_000, min=1_000, help="Env steps per configuration."),
    seed: int = typer.Option(0, help="Seed of the random actions and env spawns."),
    fmt: BenchFormat = BENCH_FORMAT,
) -> None:
    """Env steps per second with random actions: single env (made, unwrapped) and the batched env."""
    from prefmorl_cli.bench import bench_env

    with clear_errors():
        check_arguments(steps=steps, seed=seed)
        results = bench_env(steps=steps, seed=seed)
        baseline = results[0].steps_per_second
        rows = [
            [
                r.name,
                str(r.num_envs),
                f"{r.steps:,}",
                f"{r.seconds:.3f}",
                f"{r.steps_per_second:,.0f}",
                f"{r.steps_per_second / baseline:.1f}",
            ]
            for r in results
        ]
        columns = ["env", "N", "steps", "seconds", "steps/s", "x gymnasium.make"]
        print_bench("Efficient Delivery, random actions", columns, rows, fmt)


@bench_app.command("sb3")
def bench_sb3_command(
    steps: int = typer.Option(50_000, min=1_000, help="Env steps each trainer gets (each seed)."),
    seed: int = typer.Option(0, help="Seed of both trainers."),
    episodes: int = typer.Option(100, min=1, help="Greedy evaluation episodes (the same seeds for both)."),
    task: BenchTask = typer.Option(
        "efficient-delivery",
        help="efficient-delivery: both DQNs on the delivery reward, scored; mo-lunar-lander-v3: env "
        "steps/s per core at the RL Baselines3 Zoo's LunarLander settings, not scored.",
    ),
    members: int = typer.Option(5, min=1, max=64, help="Seeds trained together (mo-lunar-lander-v3)."),
    fmt: BenchFormat = BENCH_FORMAT,
) -> None:
    """Stable-Baselines3's DQN against prefmorl's dqn method on the same budget and evaluation episodes."""
    from prefmorl_cli.bench import bench_lunar_lander, bench_sb3

    with clear_errors():
        check_arguments(steps=steps, seed=seed, episodes=episodes)
        if task == "mo-lunar-lander-v3":
            try:
                speeds = bench_lunar_lander(steps=steps, members=members, seed=seed)
            except ImportError:
                raise ValueError("bench sb3 needs Stable-Baselines3: pip install 'prefmorl[sb3]'") from None
            rows = [
                [
                    r.name,
                    str(r.seeds),
                    f"{r.seconds:.1f}",
                    f"{r.steps_per_second:,.0f}",
                    f"{r.cpu_seconds:.1f}",
                    f"{r.steps_per_cpu_second:,.0f}",
                ]
                for r in speeds
            ]
            columns = ["trainer", "seeds", "seconds", "env steps/s", "CPU s", "env steps/s per core"]
            print_bench(
                f"Lunar Lander at the Zoo's DQN settings, {steps:,} env steps per seed", columns, rows, fmt
            )
            return
        try:
            results = bench_sb3(steps=steps, seed=seed, eval_episodes=episodes)
        except ImportError:
            raise ValueError("bench sb3 needs Stable-Baselines3: pip install 'prefmorl[sb3]'") from None
        rows = [
            [
                r.name,
                f"{r.seconds:.1f}",
                f"{r.steps_per_second:,.0f}",
                f"{r.evaluation.deliveries:.2f}",
                f"{r.evaluation.crash_rate:.2f}",
            ]
            for r in results
        ]
        columns = ["trainer", "seconds", "env steps/s", "deliveries", "crash rate"]
        print_bench(f"DQN on the delivery reward, {steps:,} env steps, seed {seed}", columns, rows, fmt)


@bench_app.command("train")
def bench_train_command(
    steps: int = typer.Option(50_000, min=1_000, help="Env steps per run."),
    seed: int = typer.Option(0, help="Seed of the (first) run."),
    members: int = typer.Option(
        5, min=1, help="Seeds trained together in the last case, as make reproduce does."
    ),
    fmt: BenchFormat = BENCH_FORMAT,
) -> None:
    """Training speed: env steps/s per core, wall time, peak memory, and where the time goes."""
    from prefmorl_cli.bench import PHASES, bench_train, reproduce_job

    with clear_errors():
        check_arguments(steps=steps, seed=seed, members=members)
        try:
            results = bench_train(steps=steps, seed=seed, members=members)
        except RuntimeError as error:
            raise ValueError(str(error)) from None
        rows = [
            [r.name, f"{r.steps_per_second:,.0f}", f"{r.seconds:.1f}", f"{r.peak_rss_mb:.0f}"]
            + [f"{100 * r.shares[p]:.0f}%" for p in PHASES]
            + [f"{r.ceiling:,.0f}", f"{100 * r.product_seconds / r.seconds:.0f}%"]
            for r in results
        ]
        title = f"training, {steps:,} env steps per run, one process (one core) per row"
        columns = ["job", "env steps/s/core", "seconds", "peak RSS MB", *PHASES, "products-only", "products"]
        print_bench(title, columns, rows, fmt)
        typer.echo(
            "products-only: the env steps/s the job would reach if its matrix products, each timed alone"
            " on the faster of NumPy and torch, were all it did; products: their share of the wall time."
        )
        job = next(r for r in results if r.name == reproduce_job(members))
        per_step = 1e6 / (job.members * job.steps)
        rows = [
            [
                p.name,
                f"{p.stack} x ({p.m}, {p.k}) x ({p.k}, {p.n})"
                if p.stack > 1
                else f"({p.m}, {p.k}) x ({p.k}, {p.n})",
                f"{p.calls:,.0f}",
                f"{1e6 * p.numpy_seconds:.1f}",
                f"{1e6 * p.torch_seconds:.1f}",
                f"{per_step * p.seconds:.2f}",
            ]
            for p in job.products
        ]
        rows.append(["all", "", "", "", "", f"{per_step * job.product_seconds:.2f}"])
        columns = ["product", "shape", "calls", "numpy us", "torch us", "us per env step"]
        print_bench(f"matrix products of {job.name!r}, each timed alone", columns, rows, fmt)
