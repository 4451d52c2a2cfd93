"""From stored runs to what a researcher reads: the compare table and the figures."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from prefmorl_cli.arguments import check_output_file
from prefmorl_cli.config import (
    DEFAULT_PRESET,
    EVALUATION_SEED,
    PAPER_LEARNER,
    PRESET_SELECTION,
    PRESETS,
    VALIDATION_SEED,
    Selection,
    TrainConfig,
    with_settings,
)
from prefmorl_cli.experiment.store import Run, StoreError, list_runs, open_run, resolve_runs, run_row
from prefmorl_cli.tasks import (
    env_kwargs,
    extra_inputs,
    find_task,
    identity,
    load_entry_point,
    resolve,
    task_label,
    task_of,
)

FIGURES = ("fig3a", "fig3b", "weights", "ablations", "helpers")
#: What `prefmorl plot all` (and so `make reproduce`) draws: Figure 3 and the learned weights.
FIGURE_3 = ("fig3a", "fig3b", "weights")
#: The learner settings an ablation varies, with how a variant that differs there is labelled.
ABLATION_LABELS: dict[str, dict[object, str]] = {
    "weight_inputs": {"state": "W(s): no action input", "constant": "W: one learned constant vector"},
    "retention": {"fifo": "trajectory buffer: plain FIFO"},
    "incomparable_label": {0.5: "incomparable pairs labelled 1/2"},
    "comparison": {"primary": "labels from the primary return only"},
    "tie_break": {"above-worst": "no Pareto tie-break among the worst"},
    "weight_output": {"clipped": "W's output clipped to reach 0"},
    "helper_returns_input": {True: "W and Q see the episode's helper returns"},
    "helper_budget": {True: "helpers paid up to the best trajectory's"},
    "helper_budget_fit": {False: "W fitted on the helpers as collected"},
    "repeat_input": {True: "W and Q see whether the episode was at the state before"},
    "helper_repeats": {
        "unpaid": "a helper earned again where the episode was pays nothing",
        "unpaid-to-q": "a helper earned again where the episode was pays Q nothing",
    },
}
PAPER_GAMMA = 0.9


#: `--metric` value that sums the objectives' returns by the task's `scalar_weights` (the lunar
#: lander: Gymnasium's own LunarLander return), else with every weight 1.
TOTAL_RETURN = "return"


def summary_metric(summary: Mapping[str, Any], config: TrainConfig, metric: str | None = None) -> float:
    """The value of `metric` in a final evaluation summary (default: the task's score); `return`
    is the objectives' returns summed by the task's `scalar_weights` (else all 1). NaN when the
    summary lacks it."""
    task = task_of(config)
    if metric == TOTAL_RETURN and TOTAL_RETURN not in summary:
        parts = [summary.get(f"return_{name}") for name in task.objective_names]
        weights = task.scalar_weights or (1.0,) * len(parts)
        if any(p is None for p in parts):
            return math.nan
        return float(sum(w * p for w, p in zip(weights, parts, strict=True)))
    value = summary.get(metric or task.score_column, math.nan)
    return math.nan if value is None else float(value)


def metric_label(config: TrainConfig, metric: str | None = None) -> str:
    """How `metric` reads in a table's title: the task's score label when it is the score."""
    task = task_of(config)
    if metric is None or metric == task.score_column:
        return task.score_label
    if metric == TOTAL_RETURN:
        weights = task_of(config).scalar_weights
        return "return" if weights else "return (every objective weighted 1)"
    return metric.replace("_", " ")


def run_facts(run: Run, metric: str | None = None) -> dict:
    """The grouping keys of a run (task, method, objectives seen, gamma, ...) and its final score
    (`score`: the task's, e.g. deliveries per episode, or `metric` of its final evaluation;
    `deliveries` too for Efficient Delivery)."""
    config = run.config
    summary = run.manifest.get("summary") or {}
    score = summary_metric(summary, config, metric)
    # What a baseline (which has no W) is matched on: the run's variant under the paper's W.
    name, paper_w = variant(config), with_settings(config, PAPER_LEARNER)
    return {
        **_config_fields(config),
        "run_id": run.run_id,
        "method": config.method,
        "objectives": len(config.objective_indices),  # what the learner sees: dqn has 1
        "gamma": config.dqn.gamma,
        "seed": config.seed,
        "steps": config.total_steps,
        "variant": name,
        "baseline_variant": name if paper_w == config else variant(paper_w),
        "selected_on": selected_on(config),
        "task": task_label(config),
        "deliveries": summary.get("deliveries", math.nan),
        "score": math.nan if score is None else score,
    }


#: Settings a variant is not named by: they are compare's own keys, or choose what is measured.
_NOT_A_VARIANT = {"method", "objectives", "seed", "dqn.gamma"}


def variant(config: TrainConfig) -> str:
    """How the config differs from the paper's settings beyond method, objectives, gamma and seed:
    "paper" for none, a preset's name when it is exactly that preset, `preset + path=value, ...` when
    it adds settings to the largest preset it contains, else `path=value, ...`. The defaults' W
    (`DEFAULT_PRESET`) is named first when the config has it: `unfarmable + dqn.n_step=3`."""
    changes = _setting_changes(config)
    if not changes:
        return "paper"
    # The preset is applied to a config of the run's own method, so that a baseline trained with a
    # preset is named by it even where the preset's W settings do not apply (the first match wins).
    start = dataclasses.replace(_paper(), method=config.method)
    presets = {name: _setting_changes(with_settings(start, settings)) for name, settings in PRESETS.items()}
    presets = {name: own for name, own in presets.items() if own}  # "paper" is the empty name
    names: list[str] = []
    w = presets.pop(DEFAULT_PRESET, None)
    if w and all(path in changes and changes[path] == value for path, value in w.items()):
        # A preset that sets no W of its own runs with the defaults' W: `unfarmable + tiny`.
        names.append(DEFAULT_PRESET)
        changes = {path: value for path, value in changes.items() if path not in w}
        if not changes:
            return DEFAULT_PRESET
    for name, own in presets.items():
        if own == changes:
            return " + ".join([*names, name])
    contained = [
        (name, own)
        for name, own in presets.items()
        if all(path in changes and changes[path] == value for path, value in own.items())
    ]
    base, own = max(contained, key=lambda item: len(item[1]), default=("", {}))
    extra = ", ".join(f"{path}={_shown(value)}" for path, value in changes.items() if path not in own)
    return " + ".join([*names, *([base] if base else []), *([extra] if extra else [])])


def _paper() -> TrainConfig:
    """The defaults with the paper's W (`PAPER_LEARNER`): what every variant is named against, so a
    run keeps its name whatever the defaults are."""
    return with_settings(TrainConfig(), PAPER_LEARNER)


def _setting_changes(config: TrainConfig) -> dict[str, object]:
    """The settings, by dotted path, in which `config` differs from the paper's (variants only)."""
    changes = _changes(identity(config), identity(_paper()))
    # The task is a grouping key of its own. A task's expert weights are a variant where the task says
    # they are a setting (`Task.expert_weights_variant`); elsewhere only weights other than the task's
    # own are (a fixed weighting of a best-fixed grid), never the task's own weighting.
    known = find_task(config.task.name)
    weights_vary = known is not None and (
        known.expert_weights_variant
        or (config.method == "expert" and config.expert_weights != known.expert_weights)
    )
    skip = set() if weights_vary else {"expert_weights"}
    return {
        path: value
        for path, value in changes.items()
        if path not in _NOT_A_VARIANT and path not in skip and not path.startswith("task.")
    }


def selected_on(config: TrainConfig) -> str:
    """The preset in `config` that was chosen on this run's own seed, or "" (see `PRESET_SELECTION`).

    A preset chosen on some seeds' scores (`PRESET_SELECTION`) flatters a run of it on those seeds,
    on the episodes the choice looked at: the choice kept what did well there. Of several, the one
    with the most settings.
    """
    start = dataclasses.replace(_paper(), method=config.method)
    changes = _setting_changes(config)
    chosen = []
    for name, selection in PRESET_SELECTION.items():
        if (
            config.method not in selection.methods
            or config.seed not in selection.seeds
            or config.eval_seed not in selection.eval_seeds
        ):
            continue
        own = _setting_changes(with_settings(start, PRESETS[name]))
        if all(path in changes and changes[path] == value for path, value in own.items()):
            chosen.append((len(own), name))
    return max(chosen, default=(0, ""))[1]


def _changes(data: dict, default: dict, prefix: str = "") -> dict[str, object]:
    """Dotted paths whose value in `data` differs from `default` (a field missing there counts)."""
    out: dict[str, object] = {}
    for key, value in data.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_changes(value, default.get(key, {}), f"{path}."))
        elif key not in default or default[key] != value:
            out[path] = value
    return out


def _shown(value: object) -> str:
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _config_fields(config: TrainConfig) -> dict:
    """Every scalar config field by name, so that any of them can be a grouping key."""
    fields = {}
    for section in (config, config.dqn, config.learner):
        for f in dataclasses.fields(section):
            value = getattr(section, f.name)
            if not dataclasses.is_dataclass(value):
                fields.setdefault(f.name, str(value) if isinstance(value, tuple) else value)
    for name, value in config.task.env_kwargs.items():  # the env kwargs given
        fields.setdefault(name, str(value) if isinstance(value, list | tuple) else value)
    return fields


Say = Callable[[str], None]


def select_runs(
    runs_dir: Path, names: Sequence[str], *, skip_bad: bool = False, say: Say | None = None
) -> list[Run]:
    """The named runs, each of which must be finished and readable; or every such run under `runs_dir`.

    A named run that is unfinished or corrupt is an error, unless `skip_bad`, which leaves it out
    with a line through `say`. Without names, runs that are not OK are left out and counted.
    """
    say = say or (lambda message: None)
    if not names:
        rows = list_runs(runs_dir)
        bad = [row for row in rows if row.health != "ok"]
        if bad:
            corrupt = sum(row.health == "corrupt" for row in bad)
            say(f"left out {len(bad) - corrupt} unfinished and {corrupt} corrupt run(s) of {runs_dir}")
        return [open_run(row.path) for row in rows if row.health == "ok"]
    runs = []
    for name in dict.fromkeys(str(n) for n in names):
        try:
            (run,) = resolve_runs(runs_dir, [name])
            row = run_row(run.path)
            if row.health != "ok":
                detail = f"{row.status}, not finished" if row.health == "incomplete" else row.error
                raise StoreError(f"run {run.run_id} is {detail}" if row.health == "incomplete" else detail)
        except StoreError as exc:
            if not skip_bad:
                raise StoreError(f"{exc}; pass --skip-bad to leave it out") from None
            say(f"left out: {exc}")
            continue
        runs.append(run)
    return runs


#: What `compare_runs` groups by unless told otherwise.
GROUP_BY: tuple[str, ...] = ("method", "objectives", "gamma", "variant")


def compare_runs(
    runs_dir: Path,
    *,
    names: Sequence[str] = (),
    group_by: Sequence[str] = GROUP_BY,
    planner: bool = True,
    skip_bad: bool = False,
    best_fixed: bool = True,
    baseline: tuple[str, str] | None = None,
    metric: str | None = None,
    say: Say | None = None,
) -> pd.DataFrame:
    """The compare table of the named runs (default: every finished run under `runs_dir`).

    The value compared is each run's final score (`metric`: another column of its final evaluation,
    or `return`, the sum of every objective's return; best-fixed still chooses by the score).

    Groups by `group_by`; each group's difference is to the runs whose `baseline` (key, value)
    holds. A `baseline` given that matches no run is an error; without one it is `DEFAULT_BASELINE`
    (the primary-only dqn), and where the runs hold none the table has no difference columns (`say`
    is told why). With `planner`, the mean as % of the scripted
    planner's. With `best_fixed`, the expert runs evaluated on the validation episodes are one row,
    `best-fixed`: the weighting they choose (`choose_best_fixed`), scored on the evaluation
    episodes; without it they are rows of their own, scored on the validation episodes. Runs of
    other methods on the validation episodes (a choice among presets) are rows scored there. A named run
    that is unfinished or corrupt is an error unless `skip_bad`. `say` gets one line for each run
    left out and for each weighting chosen. Column `selected_on` names, per row, the presets chosen
    on the seeds of some of its runs (`selected_on`).
    """
    from prefmorl_cli.analysis.statistics import compare_table

    say = say or (lambda message: None)
    runs = select_runs(runs_dir, names, skip_bad=skip_bad, say=say)
    if not runs:
        raise StoreError(f"no finished runs in {runs_dir}")

    def candidate(run: Run) -> bool:  # best-fixed's candidates; any other run is a row
        return best_fixed and is_validation(run.config) and run.config.method == "expert"

    shown = [run for run in runs if not candidate(run)]
    rows = [run_facts(run, metric) for run in shown]
    if metric is not None and all(math.isnan(row["score"]) for row in rows):
        known = ", ".join(sorted({k for run in runs for k in (run.manifest.get("summary") or {})}))
        raise ValueError(
            f"--metric {metric!r} is in no run's final evaluation; they have: {known}, or {TOTAL_RETURN}"
        )
    reference = {run.run_id: planner_reference(run.config) for run in runs} if planner else {}
    labels = {metric_label(run.config, metric) for run in runs}
    epsilons = sorted({run.config.task.eval_epsilon for run in runs})
    chosen_on: dict[str, Selection] = {}
    if best_fixed:
        pool = [run for run in runs if candidate(run)]
        for choice in choose_best_fixed(pool, metric):
            weights = ", ".join(f"{w:g}" for w in choice.weights)
            where = f"gamma {choice.gamma:g}, {_grid_variant(choice.runs[0])}"
            say(
                f"best-fixed: ({weights}) chosen among {choice.candidates} weightings by mean validation "
                f"{task_of(choice.runs[0].config).score_label} {choice.validation:.2f} over "
                f"{len(choice.runs)} seeds ({where})"
            )
            # The row is the method "best-fixed", scored where every row is: its variant is what
            # the grid shares (the chosen weights are said above, the validation seed is undone).
            fresh = fresh_best_fixed(choice, shown)
            if fresh:
                seeds = sorted(shown[i].config.seed for i in fresh)
                say(f"best-fixed: reported on the weighting's {len(fresh)} runs on {_seeds(seeds)}, "
                    "which its choice did not see")  # fmt: skip
                for i in fresh:
                    rows[i].update(method="best-fixed", variant=_grid_variant(choice.runs[0]))
                continue
            for run, score in zip(choice.runs, choice.reported, strict=True):
                delivered = score if task_of(run.config).score_column == "deliveries" else math.nan
                rows.append({**run_facts(run), "method": "best-fixed", "deliveries": delivered,
                             "score": score, "eval_seed": EVALUATION_SEED,
                             "variant": _grid_variant(run), "selected_on": BEST_FIXED})  # fmt: skip
                if planner:
                    reference[run.run_id] = planner_reference(reported(run.config))
            seeds = tuple(sorted(run.config.seed for run in choice.runs))
            chosen_on[BEST_FIXED] = Selection(seeds, eval_seeds=(VALIDATION_SEED,), methods=("expert",))
    if not rows:
        raise StoreError(f"no finished runs to compare in {runs_dir}")
    facts = pd.DataFrame(rows)
    if facts["task"].nunique() > 1 and "task" not in group_by:
        group_by = ["task", *group_by]  # scores of different tasks never pool, nor meet a baseline
    unknown = [key for key in group_by if key not in facts.columns]
    if unknown:
        raise ValueError(
            f"cannot group by {', '.join(unknown)}; use run keys such as method, objectives, gamma"
        )
    key, value = baseline or DEFAULT_BASELINE  # compare_table refuses a key that is not a grouping key
    unmatched = key in facts.columns and not (facts[key].astype(str) == str(value)).any()
    if unmatched and baseline is not None:
        present = ", ".join(sorted(set(facts[key].astype(str))))
        raise ValueError(f"--baseline {key}={value} matches none of the runs; their {key}: {present}")
    # A baseline method has no W: a pmorl row meets the baseline runs of its variant but its W.
    match = {"variant": "baseline_variant"} if key == "method" and "variant" in group_by else None
    table = compare_table(
        facts, group_by=list(group_by), baseline=value, baseline_key=key, value="score", match=match
    )
    if unmatched:  # the default baseline, absent: no difference to show rather than a column of "-"
        say(f"no {key}={value} run among these runs, so no differences are shown; "
            "--baseline KEY=VALUE compares with other runs, e.g. --baseline method=expert")  # fmt: skip
        table = table.drop(columns=[c for c in table.columns if c.startswith(DIFFERENCE_COLUMNS)])
    chosen = facts.groupby(list(group_by))["selected_on"].agg(
        lambda names: ", ".join(sorted(set(names) - {""}))
    )
    table = table.merge(chosen.reset_index(), on=list(group_by), how="left")
    if planner and facts["run_id"].map(reference).notna().any():
        facts["planner"] = facts["run_id"].map(reference)
        means = facts.groupby(list(group_by))["planner"].mean().rename("planner_mean").reset_index()
        table = table.merge(means, on=list(group_by), how="left")
        table["pct_of_planner"] = 100.0 * table["mean"] / table.pop("planner_mean")
    table.attrs["score_label"] = " / ".join(sorted(labels))
    # How the final evaluations played: the title says it (DoorKey's evaluate at epsilon 0.05).
    table.attrs["protocol"] = "greedy" if epsilons == [0.0] else "/".join(f"epsilon-{e:g}" for e in epsilons)
    table.attrs["chosen_on"] = chosen_on  # the best-fixed choice's `Selection`, for `legend`
    return table


#: The runs every group is compared with when `compare_runs` is given no baseline: the primary-only dqn.
DEFAULT_BASELINE = ("method", "dqn")
#: The columns of the difference to the baseline (mean difference and probability of improvement).
DIFFERENCE_COLUMNS = ("diff_vs_", "diff_low", "diff_high", "p_gt_", "p_low", "p_high")


def _grid_variant(run: Run) -> str:
    """The variant a best-fixed grid shares: its runs' settings but the weights and validation seed."""
    return variant(dataclasses.replace(reported(run.config), expert_weights=TrainConfig().expert_weights))


#: The method name of the best-fixed row, and the name its choice is marked by in `selected_on`.
BEST_FIXED = "best-fixed"


def fresh_best_fixed(choice: BestFixed, runs: Sequence[Run]) -> list[int]:
    """Indices in `runs` of the chosen weighting's runs on seeds its choice did not see: expert runs
    of the same setting and weights, evaluated on the evaluation episodes."""
    setting = identity(dataclasses.replace(reported(choice.runs[0].config), seed=0))
    seen = {run.config.seed for run in choice.runs}
    return [
        i
        for i, run in enumerate(runs)
        if run.config.method == "expert"
        and run.config.seed not in seen
        and identity(dataclasses.replace(run.config, seed=0)) == setting
    ]


def is_validation(config: TrainConfig) -> bool:
    """Whether the run was evaluated on the validation episodes: a candidate to choose among."""
    return config.eval_seed == VALIDATION_SEED


def reported(config: TrainConfig) -> TrainConfig:
    """The config with the evaluation episodes every reported number is measured on."""
    return dataclasses.replace(config, eval_seed=EVALUATION_SEED)


@dataclasses.dataclass(frozen=True)
class BestFixed:
    """The fixed weighting chosen on validation episodes, and its runs scored on evaluation episodes."""

    gamma: float
    weights: tuple[float, ...]
    validation: float
    """Mean over its seeds of the final validation score (the task's): what it was chosen by."""
    candidates: int
    runs: tuple[Run, ...]
    scores: tuple[float, ...]
    """Each run's final agent, greedy on the evaluation episodes, scored by the task's score."""
    reported: tuple[float, ...]
    """The same evaluations' value of the metric asked for (the score unless told otherwise)."""


def best_fixed_candidates(pool: Sequence[Run]) -> pd.DataFrame:
    """Mean final validation score per fixed weighting of the expert runs in `pool`, best first.

    Runs are grouped by their whole config but the seed: a setting (gamma, budget, ...) holds
    the weightings to choose among. A weighting with fewer finished seeds than the most any
    weighting of its setting has is not eligible, so that a lucky lone seed cannot win.
    """
    rows = []
    for run in pool:
        if run.config.method != "expert":
            continue
        key = identity(dataclasses.replace(run.config, seed=0, expert_weights=()))
        summary = run.manifest.get("summary") or {}
        rows.append({"setting": repr(sorted(key.items())), "gamma": run.config.dqn.gamma,
                     "weights": tuple(run.config.expert_weights), "seed": run.config.seed,
                     "validation": summary.get(task_of(run.config).score_column, math.nan),
                     "run": run})  # fmt: skip
    columns = ["setting", "gamma", "weights", "seeds", "validation", "eligible", "runs"]
    if not rows:
        return pd.DataFrame(columns=columns)
    frame = pd.DataFrame(rows).sort_values(["setting", "weights", "seed"], kind="stable")
    table = (
        frame.groupby(["setting", "weights"], sort=False)
        .agg(
            gamma=("gamma", "first"),
            seeds=("seed", "size"),
            validation=("validation", "mean"),
            runs=("run", tuple),
        )  # fmt: skip
        .reset_index()
    )
    table["eligible"] = table["seeds"] == table.groupby("setting")["seeds"].transform("max")
    table = table.sort_values(
        ["setting", "eligible", "validation"], ascending=[True, False, False], kind="stable"
    )
    return table[columns].reset_index(drop=True)


def choose_best_fixed(pool: Sequence[Run], metric: str | None = None) -> list[BestFixed]:
    """Per setting, the eligible weighting with the best mean validation score (ties: the first
    in sorted order), its runs re-evaluated on the evaluation episodes by their task's protocol
    (greedy, or at its `eval_epsilon`; `reported`: their `metric`, see `summary_metric`)."""
    from prefmorl_cli.experiment.runner import load_agent
    from prefmorl_cli.training.evaluation import evaluate_task, evaluation_policy

    table = best_fixed_candidates(pool)
    choices = []
    for _, candidates in table.groupby("setting", sort=True):
        best = candidates.iloc[0]  # sorted eligible first, then by validation score
        scores, values = [], []
        for run in best["runs"]:
            agent, _ = load_agent(run)
            config = reported(run.config)
            policy = evaluation_policy(agent, config, config.eval_seed)
            summary = evaluate_task(policy, config, config.eval_episodes, config.eval_seed)
            scores.append(summary_metric(summary, config))
            values.append(summary_metric(summary, config, metric))
        choices.append(
            BestFixed(
                gamma=float(best["gamma"]),
                weights=tuple(best["weights"]),
                validation=float(best["validation"]),
                candidates=int(candidates["eligible"].sum()),
                runs=tuple(best["runs"]),
                scores=tuple(scores),
                reported=tuple(values),
            )
        )
    return choices


def planner_reference(config: TrainConfig) -> float:
    """The task's reference player's mean score on the run's own evaluation episodes (Efficient
    Delivery: the scripted planner's deliveries); NaN for a task without one."""
    task = task_of(config)
    if task.reference is None:
        return math.nan
    return float(load_entry_point(task.reference)(env_kwargs(config), config.eval_episodes, config.eval_seed))


def _reference_line(config: TrainConfig) -> float | None:
    """The reference a figure draws for the run's task, or None when the task has none."""
    value = planner_reference(config)
    return None if math.isnan(value) else value


#: Marks a row holding runs of a preset chosen on those runs' own seeds.
SELECTED_MARK = "\N{DAGGER}"


def readable(frame: pd.DataFrame) -> pd.DataFrame:
    """The compare table with each estimate and its interval in one cell: `5.31 [5.16, 5.47]`; the
    probability of improvement as `P(>baseline)`; `SELECTED_MARK` beside the seeds of a row with
    runs of a preset chosen on them (see `legend`)."""
    out = frame.drop(columns=[c for c in frame.columns if c.endswith(("_low", "_high"))])
    for name, low, high in _estimates(frame):
        out[name] = [
            _interval(v, lo, hi) for v, lo, hi in zip(frame[name], frame[low], frame[high], strict=True)
        ]
    if "iqm" in out:
        out["iqm"] = [_interval(v, math.nan, math.nan) for v in frame["iqm"]]
    if "selected_on" in out:
        marks = [f" {SELECTED_MARK}" if names else "" for names in out.pop("selected_on").fillna("")]
        out["seeds"] = [f"{seeds}{mark}" for seeds, mark in zip(out["seeds"], marks, strict=True)]
    out = out.rename(columns={c: f"P(>{c.removeprefix('p_gt_')})" for c in out if c.startswith("p_gt_")})
    if "pct_of_planner" in out:
        out["% of planner"] = ["-" if math.isnan(v) else f"{v:.0f}%" for v in out.pop("pct_of_planner")]
    return out


def legend(frame: pd.DataFrame) -> list[str]:
    """What the intervals of the compare table are, and a footnote on every preset that the rows
    marked `SELECTED_MARK` were chosen on."""
    diff = next((c for c in frame.columns if c.startswith("diff_vs_")), None)
    iqm_note = "iqm: no interval (at 3-10 seeds none has honest coverage)."
    if diff is None:
        lines = [f"95% intervals over seeds: mean: Student-t; {iqm_note}"]
    else:
        baseline = diff.removeprefix("diff_vs_")
        lines = [
            f"95% intervals over seeds: mean: Student-t; {diff}: Welch; P(>{baseline}): the chance that a "
            f"run beats a {baseline} run (Mann-Whitney U / n m), Wilson interval on its largest possible "
            f"variance, none below 3 seeds a side; {iqm_note}",
        ]
    cells = frame["selected_on"].fillna("") if "selected_on" in frame else []
    names = sorted({name for cell in cells for name in cell.split(", ") if name})
    where = {**PRESET_SELECTION, **frame.attrs.get("chosen_on", {})}
    if names:
        chosen = "; ".join(
            f"{name} on {_seeds(where[name].seeds)} and eval_seed "
            + " and ".join(map(str, where[name].eval_seeds))
            for name in names
        )
        lines.append(
            f"{SELECTED_MARK} has runs on the seeds its preset or weighting was chosen on, so its numbers "
            f"are optimistic: {chosen}. Report a choice on seeds it did not see."
        )
    return lines


def _seeds(seeds: Sequence[int]) -> str:
    run = list(seeds) == list(range(seeds[0], seeds[0] + len(seeds)))
    return (
        f"seeds {seeds[0]}-{seeds[-1]}" if run and len(seeds) > 1 else "seeds " + ", ".join(map(str, seeds))
    )


def _estimates(frame: pd.DataFrame) -> list[tuple[str, str, str]]:
    diff = next((c for c in frame.columns if c.startswith("diff_vs_")), None)
    improvement = next((c for c in frame.columns if c.startswith("p_gt_")), None)
    estimates = [("mean", "mean_low", "mean_high")]
    if diff is not None:  # a table without a baseline has no differences
        estimates += [(diff, "diff_low", "diff_high"), (improvement, "p_low", "p_high")]
    return estimates


def _interval(value: float, low: float, high: float) -> str:
    if math.isnan(value):
        return "-"
    if math.isnan(low):
        return f"{value:.2f}"
    return f"{value:.2f} [{low:.2f}, {high:.2f}]"


#: The title the compare table is printed under (`legend` says what its intervals are).
TITLE = "final greedy-evaluation deliveries per episode"  # "greedy" and the score: the runs' own


def table_cells(frame: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    """The compare table as text: its column names and each row's cells, as `readable` shows them."""
    shown = readable(frame)
    return [str(c) for c in shown.columns], [[_cell(v) for v in row] for row in shown.itertuples(index=False)]


def _cell(value: object) -> str:
    if isinstance(value, float | np.floating):
        return "-" if math.isnan(value) else f"{value:g}"
    return str(value)


def label(
    method: str, objectives: int, expert_weights: Sequence[float] = (), primary: str = "delivery"
) -> str:
    if method == "pmorl":
        return f"pmorl ({objectives} objectives)"
    if method == "dqn":
        return f"dqn ({primary} only)"
    return "expert (" + ", ".join(f"{w:g}" for w in expert_weights) + ")"


def _is_designers(config: TrainConfig, task: Any) -> bool:
    """Whether an expert run's weighting is its task's own (the designer's reward)."""
    weights = tuple(float(w) for w in config.expert_weights)
    return weights == task.expert_weights and tuple(config.objective_indices) == task.expert_objectives()


def curve_labels(runs: Sequence[Run]) -> list[str]:
    """Each run's line label: its method, objectives (or the expert's weights) and, when the runs
    drawn together differ in other settings, the settings in which it differs (beyond method,
    objectives, gamma, seed and the expert's weights); settings all of them share are not named."""
    # The expert's weights are in the base label already.
    changes = [_setting_changes(run.config) for run in runs]
    changes = [{p: v for p, v in change.items() if p != "expert_weights"} for change in changes]
    paths = {path for change in changes for path in change}
    varying = [p for p in sorted(paths) if len({_shown(c.get(p, "default")) for c in changes}) > 1]
    labels = []
    for run, change in zip(runs, changes, strict=True):
        config = resolve(run.config)  # a stored run's is already; what a config leaves open is the task's
        task = task_of(config)
        primary = task.objective_names[config.objective_indices[0]]
        name = label(config.method, len(config.objective_indices), config.expert_weights, primary)
        if config.method == "expert" and task.expert_label and _is_designers(config, task):
            name = f"expert ({task.expert_label})"  # the designer's weighting, named by what it is
        own = [f"{path}={_shown(change[path])}" for path in varying if path in change]
        labels.append(", ".join([name, *own]))
    return labels


def curves(runs: Sequence[Run]) -> pd.DataFrame:
    """Evaluation curves of many runs: label (`curve_labels`), method, objectives, gamma, seed,
    env_step, deliveries (the task's score, under the name the figures read it by)."""
    from prefmorl_cli.experiment.runner import read_evals

    frames = []
    for run, name in zip(runs, curve_labels(runs), strict=True):
        config = run.config
        task = task_of(config)
        evals = read_evals(run)[["env_step", task.score_column]].rename(
            columns={task.score_column: "deliveries"}
        )
        frames.append(
            evals.assign(
                label=name,
                method=config.method,
                objectives=len(config.objective_indices),
                gamma=config.dqn.gamma,
                seed=config.seed,
            )
        )
    return pd.concat(frames, ignore_index=True)


def make_figure(
    name: str,
    runs_dir: Path,
    *,
    out: Path | None = None,
    run_name: str | None = None,
    names: Sequence[str] = (),
    skip_bad: bool = False,
    say: Say | None = None,
) -> Path:
    """Draw figure `name` from the named runs (default: every finished one) into `out` (default:
    `runs_dir/figures/<name>.png`); `run_name` is the run `weights` draws (default: the first pmorl
    run). A named run that is unfinished or corrupt is an error unless `skip_bad`; `say` gets the
    runs left out."""
    from prefmorl_cli.analysis import figures as plots

    if name not in FIGURES:
        raise ValueError(f"unknown figure {name!r}; choose one of {', '.join(FIGURES)}")
    if out is not None:  # checked before any run is read: the file written is the one reported
        path = check_output_file("--out", out, tuple(plots.SAVE_FORMATS), ".png")
    else:
        path = runs_dir / "figures" / f"{name}.png"
    score = "deliveries per episode"
    if name == "weights":
        figure = _weights_figure(runs_dir, run_name, names, skip_bad=skip_bad, say=say)
    elif name == "ablations":
        runs = select_runs(runs_dir, names, skip_bad=skip_bad, say=say)
        final = ablation_table(runs)
        if final["variant"].nunique() < 2:
            raise StoreError(
                f"ablations needs finished pmorl runs (3 objectives, gamma {PAPER_GAMMA}) of at least two "
                f"learner variants in {runs_dir}: run `prefmorl sweep sweeps/ablations.toml`"
            )
        reference = next(r for r in runs if r.run_id in set(final["run_id"]))
        figure = plots.ablations(final, planner=planner_reference(reference.config))
    else:
        # Validation runs are scored on other episodes than the rest: their curves do not compare.
        runs = [
            r for r in select_runs(runs_dir, names, skip_bad=skip_bad, say=say) if not is_validation(r.config)
        ]
        if not runs:
            raise StoreError(f"no finished runs in {runs_dir}")
        tasks = sorted({task_label(r.config) for r in runs})
        if len(tasks) > 1:
            raise StoreError(
                f"{name} draws the runs of one task, got {', '.join(tasks)}: name the runs to draw"
            )
        score = task_of(runs[0].config).score_label
        epsilons = {r.config.task.eval_epsilon for r in runs}
        protocol = "greedy" if epsilons == {0.0} else "/".join(f"epsilon-{e:g}" for e in sorted(epsilons))
        if name == "helpers":
            weights, events = helper_curves(runs)
            if events.empty:
                raise StoreError(f"helpers needs finished runs with helper objectives in {runs_dir}")
            figure = plots.helpers_figure(weights, events, task=tasks[0])
            path.parent.mkdir(parents=True, exist_ok=True)
            return plots.save_figure(figure, path)
        data = curves(runs)
        if name == "fig3a":
            gamma = fig3a_gamma(runs)
            data = data[np.isclose(data["gamma"], gamma)]
            if data.empty:
                raise StoreError(f"fig3a needs finished runs at gamma {gamma:g} in {runs_dir}")
            reference = next(r for r in runs if math.isclose(r.config.dqn.gamma, gamma))
            figure = plots.fig3a(
                data, planner=_reference_line(reference.config), score=score, protocol=protocol
            )
        else:
            data = data[(data["method"] == "dqn") | ((data["method"] == "pmorl") & (data["objectives"] == 3))]
            if data.empty:
                raise StoreError(f"fig3b needs finished pmorl (3 objectives) or dqn runs in {runs_dir}")
            figure = plots.fig3b(data, score=score, protocol=protocol)
    path.parent.mkdir(parents=True, exist_ok=True)
    return plots.save_figure(figure, path)


def fig3a_gamma(runs: Sequence[Run]) -> float:
    """The discount Figure 3(a) draws: the paper's 0.9 on Efficient Delivery, elsewhere the one the
    runs share (a task's gamma is its own choice); ValueError naming them if they do not share one."""
    own = {task_of(r.config).figure_gamma for r in runs}
    if len(own) == 1 and None not in own:
        return own.pop()  # type: ignore[return-value]
    gammas = sorted({r.config.dqn.gamma for r in runs})
    if len(gammas) > 1:
        shown = ", ".join(f"{g:g}" for g in gammas)
        raise ValueError(f"fig3a draws one discount; the runs have gamma {shown}: name the runs to draw")
    return gammas[0]


def _binned(values: pd.Series, steps: pd.Series, stretch: int, bins: int, **keys: Any) -> pd.DataFrame:
    """The mean of `values` in each of `bins` stretches of `stretch` env steps, at the stretch's
    middle: seeds reach their W rounds and episode ends at different steps, so that they pool."""
    middle = (steps // stretch).clip(upper=bins - 1) * stretch + stretch // 2
    mean = values.groupby(middle).mean()
    return pd.DataFrame({"env_step": mean.index, "value": mean.to_numpy(), **keys})


def helper_curves(runs: Sequence[Run], bins: int = 20) -> tuple[pd.DataFrame, pd.DataFrame]:
    """What W paid each helper, and how often each method's agents made the helper's event.

    `weights`: label, seed, env_step, helper, value: for the pmorl runs, W's mean weight on the
    steps where the helper fired (`w_<name>` of weights.parquet), averaged over the W updates in
    each of `bins` equal stretches of the budget. `events`: the same keys,
    the mean count of the helper's events per training episode in each of `bins` equal stretches
    of the budget (a door opened three times in an episode counts 3), for every run. The helpers
    are the pmorl runs' (else every objective but the primary) of the runs' task.
    """
    task = task_of(runs[0].config)
    learned = [r for r in runs if r.config.method == "pmorl"]
    indices = sorted({i for r in learned for i in r.config.objective_indices[1:]}) or [
        i for i in range(len(task.objective_names)) if i != task.primary
    ]
    labels = {r.run_id: name for r, name in zip(runs, curve_labels(runs), strict=True)}
    weight_rows, event_rows = [], []
    for run in runs:
        stretch = max(run.config.total_steps // bins, 1)
        keys = {"label": labels[run.run_id], "seed": run.config.seed}
        if run.config.method == "pmorl":
            table = run.read_table("weights")
            for i in indices:
                part = table[table["metric"] == f"w_{task.objective_names[i]}"]
                weight_rows.append(
                    _binned(
                        part["value"], part["env_step"], stretch, bins, helper=task.objective_names[i], **keys
                    )
                )
        episodes = run.read_table("episodes")
        for i in indices:
            column = task.objective_column(i)
            if column in episodes:
                event_rows.append(
                    _binned(
                        episodes[column],
                        episodes["env_step"],
                        stretch,
                        bins,
                        helper=task.objective_names[i],
                        **keys,
                    )  # fmt: skip
                )
    columns = ["label", "seed", "env_step", "helper", "value"]

    def frame(rows: list[pd.DataFrame]) -> pd.DataFrame:
        return pd.concat(rows, ignore_index=True)[columns] if rows else pd.DataFrame(columns=columns)

    return frame(weight_rows), frame(event_rows)


def ablation_table(runs: Sequence[Run]) -> pd.DataFrame:
    """Final deliveries of the paper-setting pmorl runs, labelled by the learner variant each is.

    A run that differs from the paper's learner in one ablated setting gets that setting's label,
    the paper's own "pmorl (paper)"; runs that differ in anything else (or in two settings) are left
    out, so every row compares one change against the method as published.
    """
    paper = _paper().learner
    rows = []
    for run in runs:
        config = resolve(run.config)
        if (
            config.method != "pmorl"
            or len(config.objective_indices) != 3
            or not math.isclose(config.dqn.gamma, PAPER_GAMMA)
        ):
            continue
        changed = [f for f in ABLATION_LABELS if getattr(config.learner, f) != getattr(paper, f)]
        rest = dataclasses.replace(config.learner, **{f: getattr(paper, f) for f in changed})
        if rest != paper or len(changed) > 1:
            continue
        variant = "pmorl (paper)"
        if changed:
            value = getattr(config.learner, changed[0])
            variant = ABLATION_LABELS[changed[0]].get(value, f"{changed[0]} = {value}")
        summary = run.manifest.get("summary") or {}
        rows.append({"variant": variant, "seed": config.seed, "run_id": run.run_id,
                     "deliveries": summary.get("deliveries", math.nan)})  # fmt: skip
    frame = pd.DataFrame(rows, columns=["variant", "seed", "run_id", "deliveries"])
    order = ["pmorl (paper)"] + [label for labels in ABLATION_LABELS.values() for label in labels.values()]
    rank = {label: i for i, label in enumerate(order)}
    return frame.sort_values("variant", key=lambda v: v.map(lambda x: rank.get(x, len(order))), kind="stable")


def _weights_figure(
    runs_dir: Path, run_name: str | None, names: Sequence[str], *, skip_bad: bool, say: Say | None
):
    from prefmorl_cli.analysis import figures as plots
    from prefmorl_cli.experiment.runner import load_agent

    if run_name:
        (run,) = select_runs(runs_dir, [run_name])  # the one run asked for: never skipped
    else:
        learned = [
            r for r in select_runs(runs_dir, names, skip_bad=skip_bad, say=say) if r.config.method == "pmorl"
        ]
        if not learned:
            raise StoreError(f"no finished pmorl run in {runs_dir} to draw weights from")
        # The paper's main setting first: all objectives, gamma 0.9, the lowest seed.
        run = min(
            learned,
            key=lambda r: (
                -len(r.config.objective_indices),
                r.config.dqn.gamma != PAPER_GAMMA,
                r.config.seed,
            ),
        )
    task = task_of(run.config)
    if task.weight_map is None:
        raise StoreError(f"{run.path}: task {task_label(run.config)} has no weight map to draw")
    agent, learner = load_agent(run)
    if learner is None:
        raise StoreError(f"{run.path}: method {run.config.method} learns no weights")
    names = [task.objective_names[i] for i in run.config.objective_indices]
    weight_fn, policy_fn = learner.weights, agent.greedy
    if extra_inputs(run.config):
        # The map's states are the env's; W and Q also read the episode's helper returns (and the
        # repeat flag): drawn at 0, a first visit before any helper reward.
        extra = extra_inputs(run.config)

        def padded(obs: np.ndarray) -> np.ndarray:
            return np.concatenate([obs, np.zeros((len(obs), extra), dtype=np.float32)], axis=1)

        weight_fn = lambda obs, actions: learner.weights(padded(obs), actions)  # noqa: E731
        policy_fn = lambda obs: agent.greedy(padded(obs))  # noqa: E731
    maps = load_entry_point(task.weight_map)(weight_fn, policy_fn, env_kwargs(run.config), names)
    return plots.weights_figure(maps)
