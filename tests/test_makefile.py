"""Every Makefile target the README tells a user to run works: each runs through its real commands,
on the real sweep files cut to a tiny budget (the same grids, fewer seeds and weightings) and a
throw-away runs folder, so that a change which breaks a target fails the suite."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Settings that make a run train in about a second; none of them is set by the sweep files. W keeps
#: the paper's settings, since the ablation figure draws the runs that differ from them in one.
TINY_BASE = """total_steps = 400
num_envs = 4
eval_every = 400
eval_episodes = 2
checkpoint_every = 400
dqn.learning_starts = 64
dqn.batch_size = 32
dqn.buffer_size = 1_000
dqn.hidden = [8]
"""

pytestmark = [pytest.mark.long, pytest.mark.skipif(shutil.which("make") is None, reason="needs make")]


def tiny_sweep(name: str, folder: Path, weightings: int = 2) -> Path:
    """sweeps/<name>.toml at the tiny budget: the same grid, seed 0 alone, its first `weightings`
    fixed weightings."""
    text = (ROOT / "sweeps" / f"{name}.toml").read_text(encoding="utf-8")
    for key in re.findall(r"^([\w.]+) =", TINY_BASE, flags=re.M):
        assert not re.search(rf"^{re.escape(key)} =", text, flags=re.M), f"{name}.toml sets {key}"
    text = re.sub(r"^seed = \[[^\]]*\]", "seed = [0]", text, flags=re.M)
    text = re.sub(
        r"^expert_weights = \[\n((?:\s+\[[^\]]*\],?\n)+)\]",
        lambda m: "expert_weights = [\n" + "".join(m.group(1).splitlines(True)[:weightings]) + "]",
        text,
        flags=re.M,
    )
    if "[base]" in text:
        text = text.replace("[base]\n", "[base]\n" + TINY_BASE, 1)
    else:
        text = text.replace("\n[[grid]]", "\n[base]\n" + TINY_BASE + "\n[[grid]]", 1)
    path = folder / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def make(target: str, **variables: object) -> subprocess.CompletedProcess:
    """`make TARGET` in the repository with this interpreter's environment, never reinstalling it."""
    bin_dir = Path(sys.executable).parent
    args = [f"{key}={value}" for key, value in {"BIN": bin_dir, "JOBS": 1, **variables}.items()]
    done = subprocess.run(
        [
            "make",
            "--no-print-directory",
            "-o",
            ".venv/.installed",
            "-o",
            "install",
            "-C",
            str(ROOT),
            target,
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, f"make {target} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def test_make_demo_trains_both_runs_compares_them_and_writes_figure_3a(tmp_path):
    demo = tmp_path / "runs" / "demo"  # a folder that does not exist yet, as on a fresh clone
    done = make("demo", DEMO=demo, DEMO_SWEEP=tiny_sweep("demo", tmp_path))
    assert (demo / "figures" / "fig3a.png").stat().st_size > 0
    assert "pmorl" in done.stdout and "dqn" in done.stdout
    assert len([p for p in demo.iterdir() if (p / "manifest.json").is_file()]) == 2


def test_make_reproduce_then_baselines_write_the_tables_and_every_figure(tmp_path):
    runs = tmp_path / "runs"
    sweeps = {
        "FIG3_SWEEP": tiny_sweep("fig3", tmp_path),
        "BEST_FIXED_SWEEP": tiny_sweep("best-fixed", tmp_path),
        "ABLATIONS_SWEEP": tiny_sweep("ablations", tmp_path),
    }
    make("reproduce", RUNS=runs, **sweeps)
    figures = runs / "figures"
    assert "| pmorl |" in (figures / "compare.md").read_text()
    assert {"fig3a.png", "fig3b.png", "weights.png"} <= {p.name for p in figures.iterdir()}
    make("baselines", RUNS=runs, **sweeps)
    table = (figures / "baselines.md").read_text()
    assert "| best-fixed |" in table and "| pmorl |" in table
    assert (figures / "ablations.png").stat().st_size > 0
    assert not [p.name for p in figures.iterdir() if p.name.startswith(".")]  # no temp file left behind


def test_make_bench_prints_its_figures_and_make_lint_passes():
    done = make("bench", BENCH_STEPS=1_000, BOUND_STEPS=6_000)
    assert "steps/s" in done.stdout and "products" in done.stdout
    make("lint")
