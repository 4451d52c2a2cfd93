"""The `prefmorl` command line: each command parses, builds a config, calls one library function, prints."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

from prefmorl_cli import __version__

app = typer.Typer(
    help="Preference multi-objective RL: learn state-dependent weights of helper objectives from "
    "trajectory preferences, and train a DQN on them.",
    no_args_is_help=True,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks that print their figures.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
console = Console()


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


@bench_app.command("env")
def bench_env_command(
    steps: int = typer.Option(200_000, min=1_000, help="Env steps per configuration."),
    seed: int = typer.Option(0, help="Seed of the random actions and env spawns."),
) -> None:
    """Env steps per second with random actions: single env (made, unwrapped) and the batched env."""
    from prefmorl_cli.bench import bench_env

    results = bench_env(steps=steps, seed=seed)
    baseline = results[0].steps_per_second
    table = Table(title="Efficient Delivery, random actions")
    for column in ("env", "N", "steps", "seconds", "steps/s", "x gymnasium.make"):
        table.add_column(column, justify="left" if column == "env" else "right")
    for r in results:
        table.add_row(
            r.name,
            str(r.num_envs),
            f"{r.steps:,}",
            f"{r.seconds:.3f}",
            f"{r.steps_per_second:,.0f}",
            f"{r.steps_per_second / baseline:.1f}",
        )
    console.print(table)
