"""The paper's figures, each built from a tidy frame into a `matplotlib.figure.Figure`.

Figures are made with Matplotlib's object API only (no pyplot, so no global state and no window) and
written with `save_figure`, which picks the format from the file suffix and replaces the file
atomically. Every band is the 95% Student-t interval of the mean over seeds
(`prefmorl_cli.analysis.statistics.curve_band`), which keeps its coverage at the few seeds a curve has.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib import rcParams
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from prefmorl_cli.analysis.statistics import curve_band
from prefmorl_cli.envs.delivery import MOVES, EnvConfig

__all__ = ["SAVE_FORMATS", "fig3a", "fig3b", "save_figure", "weight_maps", "weights_figure"]

#: File suffix -> Matplotlib format name accepted by `save_figure`.
SAVE_FORMATS: dict[str, str] = {".png": "png", ".pdf": "pdf", ".svg": "svg"}

_X_LABEL = "environment steps"
_Y_LABEL = "{} ({} evaluation)"
_BAND_ALPHA = 0.2


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 150) -> Path:
    """Write `fig` to `path` in the format of its suffix (.png, .pdf or .svg; none means .png).

    The figure goes to a dot-prefixed temporary file in the same folder first and then replaces
    `path`, so a reader never sees half a file. Returns the path written.
    """
    target = Path(path)
    if target.suffix == "":
        target = target.with_name(target.name + ".png")
    fmt = SAVE_FORMATS.get(target.suffix.lower())
    if fmt is None:
        choices = ", ".join(SAVE_FORMATS)
        raise ValueError(f"cannot save a figure as {target.suffix!r}; use one of {choices}")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            fig.savefig(handle, format=fmt, dpi=dpi)
        # mkstemp makes the file private (0600); give it the mode a plain open() would have.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def fig3a(
    curves: pd.DataFrame,
    planner: float | None = None,
    *,
    score: str = "deliveries per episode",
    reference: str = "planner",
    protocol: str = "greedy",
) -> Figure:
    """Learning curves per label: mean greedy-evaluation deliveries over seeds with 95% bands.

    `curves` has columns label, seed, env_step, deliveries. Labels keep their order of first
    appearance. `planner` draws a dashed horizontal reference at a planner's mean deliveries.
    `score` names what the `deliveries` column holds (the task's score), `reference` the line,
    `protocol` how the agents were evaluated ("greedy", "epsilon-0.05").
    """
    _require(curves, ("label", "seed", "env_step", "deliveries"), "fig3a")
    band = curve_band(curves, by=("label",))
    fig = Figure(figsize=(7.0, 5.0), layout="constrained")
    ax = fig.add_subplot()
    colours = _colours()
    for i, label in enumerate(pd.unique(curves["label"])):
        _draw_band(ax, band[band["label"] == label], colours[i % len(colours)], "-", _with_seeds(label, band))
    if planner is not None:
        ax.axhline(planner, color="0.35", linestyle="--", linewidth=1.2, label=f"{reference} ({planner:.2f})")
    _style_curve_axes(ax, score, protocol)
    ax.set_title(f"Figure 3(a): {_short(score)} during training, by objectives given")
    _legend_below(fig, ax, ncol=2)
    return fig


def fig3b(curves: pd.DataFrame, *, score: str = "deliveries per episode", protocol: str = "greedy") -> Figure:
    """pmorl (solid) and the dqn baseline (dashed, same colour) at each discount factor, with bands.

    `curves` has columns method, gamma, seed, env_step, deliveries; rows of other methods are ignored.
    Each gamma gets one colour; a method/gamma pair without data is skipped.
    """
    _require(curves, ("method", "gamma", "seed", "env_step", "deliveries"), "fig3b")
    shown = curves[curves["method"].isin(["pmorl", "dqn"])]
    band = curve_band(shown, by=("method", "gamma"))
    fig = Figure(figsize=(7.0, 5.0), layout="constrained")
    ax = fig.add_subplot()
    colours = _colours()
    for i, gamma in enumerate(sorted(pd.unique(shown["gamma"]))):
        colour = colours[i % len(colours)]
        for method, style in (("pmorl", "-"), ("dqn", "--")):
            part = band[(band["method"] == method) & (band["gamma"] == gamma)]
            if not part.empty:
                label = f"{method}, \N{GREEK SMALL LETTER GAMMA} = {gamma:g} ({_seed_text(part)})"
                _draw_band(ax, part, colour, style, label)
    _style_curve_axes(ax, score, protocol)
    ax.set_title(f"Figure 3(b): {_short(score)} during training, by discount factor")
    _legend_below(fig, ax, ncol=2)
    return fig


def helpers_figure(weights: pd.DataFrame, events: pd.DataFrame, *, task: str = "") -> Figure:
    """Per helper objective (a column each): above, the weight W gave it on the steps where it fired,
    per W update (pmorl lines only); below, its return per training episode (for an event that pays
    1, how often it happened), for every line.

    Both frames have columns label, seed, env_step, helper, value (`compare.helper_curves`); the
    lines are means over seeds with 95% Student-t bands. A weight that stays high while the events
    per episode climb past what the task needs is a helper being farmed.
    """
    for frame, name in ((weights, "weights"), (events, "events")):
        _require(frame, ("label", "seed", "env_step", "helper", "value"), f"helpers {name}")
    helpers = list(pd.unique(events["helper"]))
    fig = Figure(figsize=(4.2 * max(len(helpers), 1), 6.4), layout="constrained")
    axes = fig.subplots(2, max(len(helpers), 1), squeeze=False, sharex=True)
    colours = _colours()
    order = list(pd.unique(pd.concat([weights["label"], events["label"]])))
    colour = {name: colours[i % len(colours)] for i, name in enumerate(order)}
    for j, helper in enumerate(helpers):
        for row, frame in enumerate((weights, events)):
            ax = axes[row][j]
            part = frame[frame["helper"] == helper]
            band = curve_band(part, y="value", by=("label",))
            for name in [n for n in order if n in set(part["label"])]:
                line = band[band["label"] == name]
                _draw_band(ax, line, colour[name], "-", _with_seeds(name, band) if j == 0 else "_")
            ax.xaxis.set_major_formatter(FuncFormatter(_thousands))
            ax.grid(True, alpha=0.3)
            if row == 0 or ax.dataLim.ymin >= 0:  # a cost (the lunar lander's fuel) is a negative return
                ax.set_ylim(bottom=0)
        axes[0][j].set_title(helper)
        axes[1][j].set_xlabel(_X_LABEL)
    axes[0][0].set_ylabel("W's weight where the helper fired")
    axes[1][0].set_ylabel("helper's return per training episode")
    fig.suptitle(f"What W paid each helper, and how often it was done{f' ({task})' if task else ''}")
    handles = {}
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(name, handle)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=2,
               fontsize="small", frameon=False)  # fmt: skip
    return fig


def ablations(final: pd.DataFrame, planner: float | None = None) -> Figure:
    """Final deliveries per variant: each seed a tick, the mean with its 95% Student-t interval.

    `final` has columns variant, seed, deliveries; variants keep their order of first appearance.
    """
    from prefmorl_cli.analysis.statistics import mean_ci

    _require(final, ("variant", "seed", "deliveries"), "ablations")
    variants = list(pd.unique(final["variant"]))
    fig = Figure(figsize=(8.5, 0.6 * len(variants) + 1.8), layout="constrained")
    ax = fig.add_subplot()
    for row, variant in enumerate(variants):
        values = final.loc[final["variant"] == variant, "deliveries"].to_numpy(dtype=float)
        mean = float(values.mean())
        low, high = mean_ci(values)
        note = f"{mean:.2f} [{low:.2f}, {high:.2f}], {len(values)} seeds"
        if np.isnan(low):  # one seed: no interval
            low = high = mean
            note = f"{mean:.2f}, 1 seed"
        ax.errorbar(
            mean, row, xerr=[[mean - low], [high - mean]], fmt="o", color="C0", capsize=4, markersize=7
        )
        ax.plot(values, np.full(len(values), row + 0.18), "|", color="0.45", markersize=8)
        ax.annotate(note, (high, row), xytext=(6, -3), textcoords="offset points", fontsize="small")
    if planner is not None:
        ax.axvline(planner, color="0.35", linestyle="--", linewidth=1.2, label=f"planner ({planner:.2f})")
        ax.legend(loc="lower right", fontsize="small", frameon=False)
    ax.set_yticks(range(len(variants)), variants)
    ax.invert_yaxis()
    ax.set_xlim(left=0)
    ax.set_xlabel("final greedy deliveries per episode (mean, 95% interval; ticks: seeds)")
    ax.grid(True, axis="x", alpha=0.3)
    ax.set_title("Ablations of pmorl (3 objectives, \N{GREEK SMALL LETTER GAMMA} = 0.9)")
    return fig


def weight_maps(
    weight_fn: Callable[[np.ndarray, np.ndarray], Any],
    policy_fn: Callable[[np.ndarray], Any],
    env: EnvConfig | Mapping[str, Any],
    objectives: Sequence[str],
    battery_levels: Sequence[float] = (0.2, 0.5, 1.0),
    target: tuple[int, int] = (9, 9),
    accel: tuple[int, int] | None = (5, 5),
    t: int = 50,
) -> dict[str, Any]:
    """The weight of the greedy action at every UAV cell, for each battery level (`env`: the world, or
    a run's env kwargs).

    For each level (a share of the capacity, rounded to whole battery units) and every cell, the
    observation is built exactly as `EfficientDelivery` builds it, with the given delivery location,
    accelerator (None: absent), no boost and `t` steps taken. All observations go to `policy_fn`
    (obs (N, 10) -> actions (N,)) and then, with those actions, to `weight_fn` (-> (N, n_objectives)),
    in one batch ordered by level, then row, then column. The weight kept is that of the chosen
    action: heads of (objective, action) pairs the agent never takes are never trained, so averaging
    over actions would mix in untrained values.

    Returns a dict with `objectives`, `battery_levels`, `battery` (units), `weights`
    (levels, n_objectives, size, size), `actions` (levels, size, size), `station`, `target`, `accel`,
    `t`, `size` and `obs` (levels, size, size, 10).
    """
    if not isinstance(env, EnvConfig):
        env = EnvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in dict(env).items()})
    size = env.size
    names = [str(name) for name in objectives]
    if not names:
        raise ValueError("weight_maps needs at least one objective")
    for name, cell in (("target", target), ("accel", accel)):
        if cell is not None and not all(0 <= int(c) < size for c in cell):
            raise ValueError(f"{name} must be a (row, col) inside the {size}x{size} grid, got {tuple(cell)}")
    if not 0 <= t <= env.episode_length:
        raise ValueError(f"t must be in [0, {env.episode_length}], got {t}")
    levels = [float(level) for level in battery_levels]
    if not levels or not all(0.0 <= level <= 1.0 for level in levels):
        raise ValueError(f"battery levels must be shares of the capacity in [0, 1], got {levels}")
    units = [int(round(level * env.battery_capacity)) for level in levels]

    # Same arithmetic as EfficientDelivery._observation: float64 quotients, rounded once to float32.
    scale = float(max(size - 1, 1))
    rows, cols = np.divmod(np.arange(size * size), size)
    obs = np.empty((len(levels), size * size, 10), dtype=np.float64)
    obs[..., 0] = rows / scale
    obs[..., 1] = cols / scale
    obs[..., 2] = target[0] / scale
    obs[..., 3] = target[1] / scale
    obs[..., 4] = float(accel is not None)
    obs[..., 5] = (accel[0] if accel is not None else 0) / scale
    obs[..., 6] = (accel[1] if accel is not None else 0) / scale
    obs[..., 7] = (np.array(units, dtype=np.float64) / env.battery_capacity)[:, None]
    obs[..., 8] = 0 / max(env.boost_steps, 1)
    obs[..., 9] = (env.episode_length - t) / env.episode_length
    batch = obs.reshape(-1, 10).astype(np.float32)

    n = batch.shape[0]
    actions = np.asarray(policy_fn(batch)).reshape(-1)
    if actions.shape != (n,):
        raise ValueError(f"policy_fn returned {actions.size} actions for {n} observations")
    actions = actions.astype(np.int64)
    weights = np.asarray(weight_fn(batch, actions), dtype=float)
    if weights.shape != (n, len(names)):
        raise ValueError(f"weight_fn returned shape {weights.shape}, expected {(n, len(names))}")
    return {
        "objectives": names,
        "battery_levels": levels,
        "battery": units,
        "weights": weights.reshape(len(levels), size, size, len(names)).transpose(0, 3, 1, 2),
        "actions": actions.reshape(len(levels), size, size),
        "station": tuple(int(c) for c in env.station),
        "target": (int(target[0]), int(target[1])),
        "accel": None if accel is None else (int(accel[0]), int(accel[1])),
        "t": int(t),
        "size": size,
        "obs": batch.reshape(len(levels), size, size, 10),
    }


def weights_figure(maps: dict[str, Any], *, show_actions: bool = True) -> Figure:
    """Heat maps of `weight_maps` output: one row per battery level, one column per objective.

    Colours span [0, 1] in every panel (up to the largest weight when helpers may exceed 1) with one
    shared colourbar. The station (square), delivery
    location (star) and accelerator (triangle) are marked; with `show_actions`, a small arrow in each
    cell shows the greedy action whose weight is drawn.
    """
    weights = np.asarray(maps["weights"], dtype=float)
    top = max(1.0, float(np.nanmax(weights)))
    n_levels, n_objectives, size, _ = weights.shape
    names = list(maps["objectives"])
    levels = list(maps["battery_levels"])
    units = list(maps.get("battery", [None] * n_levels))
    actions = np.asarray(maps["actions"]) if show_actions and "actions" in maps else None
    fig = Figure(figsize=(2.6 * n_objectives + 1.4, 2.5 * n_levels + 0.9), layout="constrained")
    axes = fig.subplots(n_levels, n_objectives, squeeze=False, sharex=True, sharey=True)
    image = None
    for i in range(n_levels):
        for j in range(n_objectives):
            ax = axes[i, j]
            image = ax.imshow(weights[i, j], vmin=0.0, vmax=top, cmap="viridis", origin="upper")
            if actions is not None:
                moves = MOVES[actions[i]]
                cols, rows = np.meshgrid(np.arange(size), np.arange(size))
                ax.quiver(
                    cols,
                    rows,
                    moves[..., 1],
                    moves[..., 0],
                    angles="xy",
                    scale_units="xy",
                    scale=2.2,
                    pivot="middle",
                    color="white",
                    alpha=0.6,
                    width=0.008,
                    headwidth=4,
                )
            _mark_cells(ax, maps)
            ax.set_xticks(range(0, size, max(1, size // 5)))
            ax.set_yticks(range(0, size, max(1, size // 5)))
            if i == 0:
                ax.set_title(names[j])
            if i == n_levels - 1:
                ax.set_xlabel("column")
            if j == 0:
                battery = f"{levels[i]:.0%}" if units[i] is None else f"{levels[i]:.0%} ({units[i]} units)"
                ax.set_ylabel(f"battery {battery}\nrow")
    assert image is not None
    fig.colorbar(image, ax=axes, shrink=0.85, label="weight of the greedy action")
    t = maps.get("t")
    fig.suptitle("Learned objective weights by UAV position" + ("" if t is None else f" (t = {t}, no boost)"))
    handles = [
        Line2D([], [], linestyle="none", marker="s", ms=8, mec="0.3", mfc="tab:green"),
        Line2D([], [], linestyle="none", marker="*", ms=12, mec="0.3", mfc="tab:red"),
    ]
    labels = ["station", "delivery location"]
    if maps.get("accel") is not None:
        handles.append(Line2D([], [], linestyle="none", marker="^", ms=8, mec="black", mfc="gold"))
        labels.append("accelerator")
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), frameon=False, fontsize="small")
    return fig


def _mark_cells(ax: Axes, maps: dict[str, Any]) -> None:
    station, target, accel = maps["station"], maps["target"], maps.get("accel")
    style = {"linestyle": "none", "markeredgewidth": 1.0}
    ax.plot(station[1], station[0], marker="s", ms=9, mfc="tab:green", mec="white", **style)
    ax.plot(target[1], target[0], marker="*", ms=13, mfc="tab:red", mec="white", **style)
    if accel is not None:
        ax.plot(accel[1], accel[0], marker="^", ms=9, mfc="gold", mec="black", **style)


def _draw_band(ax: Axes, part: pd.DataFrame, colour: Any, style: str, label: str) -> None:
    x = part["env_step"].to_numpy(dtype=float)
    ax.plot(x, part["mean"].to_numpy(dtype=float), color=colour, linestyle=style, linewidth=1.8, label=label)
    ax.fill_between(
        x,
        part["low"].to_numpy(dtype=float),
        part["high"].to_numpy(dtype=float),
        color=colour,
        alpha=_BAND_ALPHA,
        linewidth=0,
    )


def _legend_below(fig: Figure, ax: Axes, ncol: int) -> None:
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol, fontsize="small", frameon=False)


def _short(score: str) -> str:
    """The score without "per episode": what a title says is shown during training."""
    return score.removesuffix(" per episode")


def _style_curve_axes(ax: Axes, score: str = "deliveries per episode", protocol: str = "greedy") -> None:
    ax.set_xlabel(_X_LABEL)
    ax.set_ylabel(_Y_LABEL.format(score, protocol))
    ax.xaxis.set_major_formatter(FuncFormatter(_thousands))
    if ax.dataLim.ymin >= 0:  # a score that can be negative (a return) keeps its own lower limit
        ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.margins(x=0.01)


def _thousands(value: float, _pos: int) -> str:
    if abs(value) >= 1000:
        return f"{value / 1000:g}k"
    return f"{value:g}"


def _with_seeds(label: Any, band: pd.DataFrame) -> str:
    return f"{label} ({_seed_text(band[band['label'] == label])})"


def _seed_text(part: pd.DataFrame) -> str:
    seeds = int(part["seeds"].max()) if not part.empty else 0
    return f"{seeds} seed" + ("" if seeds == 1 else "s")


def _colours() -> list[Any]:
    return list(rcParams["axes.prop_cycle"].by_key().get("color", ["C0"]))


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _require(frame: pd.DataFrame, columns: Sequence[str], name: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ValueError(f"{name}: missing columns {', '.join(missing)}")
