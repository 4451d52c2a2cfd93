"""Figures: their content on small synthetic frames, saving by suffix, and the weight-map observations."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from prefmorl_cli.analysis.figures import (
    fig3a,
    fig3b,
    helpers_figure,
    save_figure,
    weight_maps,
    weights_figure,
)
from prefmorl_cli.envs import EfficientDelivery
from prefmorl_cli.envs.delivery import EnvConfig

STEPS = (25_000, 50_000, 75_000, 100_000)
LABELS = ("pmorl (3 objectives)", "pmorl (2 objectives)", "dqn (delivery only)", "expert (1, 0.5, 0.5)")


def _label_curves(seeds: int = 3) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = [
        (label, seed, step, i + step / 25_000 + rng.normal(0, 0.3))
        for i, label in enumerate(LABELS)
        for seed in range(seeds)
        for step in STEPS
    ]
    return pd.DataFrame(rows, columns=["label", "seed", "env_step", "deliveries"])


def _gamma_curves(gammas=(0.8, 0.9, 0.99)) -> pd.DataFrame:
    rng = np.random.default_rng(1)
    rows = [
        (method, gamma, seed, step, (2.0 if method == "pmorl" else 1.0) * step / 25_000 + rng.normal(0, 0.3))
        for method in ("pmorl", "dqn", "expert")
        for gamma in gammas
        for seed in range(3)
        for step in STEPS
    ]
    return pd.DataFrame(rows, columns=["method", "gamma", "seed", "env_step", "deliveries"])


def _legend_texts(fig: Figure) -> list[str]:
    assert len(fig.legends) == 1
    return [t.get_text() for t in fig.legends[0].get_texts()]


def _bands(ax) -> list[PolyCollection]:
    return [c for c in ax.collections if isinstance(c, PolyCollection)]


def test_curve_axes_name_the_evaluation_protocol_the_runs_were_scored_by():
    assert fig3a(_label_curves()).axes[0].get_ylabel() == "deliveries per episode (greedy evaluation)"
    fig = fig3a(_label_curves(), score="success rate", protocol="epsilon-0.05")
    assert fig.axes[0].get_ylabel() == "success rate (epsilon-0.05 evaluation)"


def test_fig3a_draws_one_line_and_band_per_label_with_a_legend():
    fig = fig3a(_label_curves())
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    assert len(ax.get_lines()) == len(LABELS) and len(_bands(ax)) == len(LABELS)
    texts = _legend_texts(fig)
    assert len(texts) == len(LABELS)
    assert all(
        text.startswith(label) and "3 seeds" in text for text, label in zip(texts, LABELS, strict=True)
    )
    first = ax.get_lines()[0]
    assert list(first.get_xdata()) == list(STEPS)
    expected = _label_curves().query("label == @LABELS[0]").groupby("env_step")["deliveries"].mean()
    assert np.allclose(first.get_ydata(), expected.to_numpy())
    assert "3(a)" in ax.get_title() and ax.get_xlabel() and ax.get_ylabel()


def test_fig3a_bands_are_the_student_t_interval_of_the_mean_over_seeds():
    from scipy import stats

    curves = _label_curves()
    band = _bands(fig3a(curves).axes[0])[0]
    # The band's polygon: the lower edge left to right, then the upper edge back.
    edge = band.get_paths()[0].vertices
    first = curves[(curves["label"] == LABELS[0]) & (curves["env_step"] == STEPS[0])]["deliveries"]
    expected = stats.ttest_1samp(first.to_numpy(), 0.0).confidence_interval(0.95)
    at_first = edge[np.isclose(edge[:, 0], STEPS[0]), 1]
    assert min(at_first) == pytest.approx(expected.low) and max(at_first) == pytest.approx(expected.high)


def test_fig3a_adds_a_dashed_planner_reference():
    fig = fig3a(_label_curves(seeds=1), planner=6.5)
    ax = fig.axes[0]
    assert len(ax.get_lines()) == len(LABELS) + 1
    planner = ax.get_lines()[-1]
    assert planner.get_linestyle() == "--" and set(planner.get_ydata()) == {6.5}
    assert len(_legend_texts(fig)) == len(LABELS) + 1


def test_fig3b_draws_pmorl_solid_and_dqn_dashed_in_one_colour_per_gamma():
    gammas = (0.8, 0.9, 0.99)
    fig = fig3b(_gamma_curves(gammas))
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    lines = ax.get_lines()
    assert len(lines) == 2 * len(gammas) and len(_bands(ax)) == 2 * len(gammas)  # the expert rows are ignored
    assert len(_legend_texts(fig)) == 2 * len(gammas)
    for pmorl, dqn in zip(lines[::2], lines[1::2], strict=True):
        assert pmorl.get_linestyle() == "-" and dqn.get_linestyle() == "--"
        assert pmorl.get_color() == dqn.get_color()
        assert pmorl.get_label().startswith("pmorl") and dqn.get_label().startswith("dqn")
    assert len({line.get_color() for line in lines}) == len(gammas)


def test_figures_refuse_frames_without_their_columns():
    with pytest.raises(ValueError, match="label"):
        fig3a(_gamma_curves())
    with pytest.raises(ValueError, match="gamma"):
        fig3b(_label_curves())


@pytest.mark.parametrize(
    ("suffix", "magic"), [(".png", b"\x89PNG\r\n\x1a\n"), (".pdf", b"%PDF-"), (".svg", b"<?xml")]
)
def test_save_figure_writes_the_format_of_the_suffix_and_leaves_no_temp_file(tmp_path, suffix, magic):
    fig = fig3a(_label_curves(seeds=2))
    path = save_figure(fig, tmp_path / f"figure{suffix}")
    assert path == tmp_path / f"figure{suffix}"
    assert path.read_bytes().startswith(magic)
    if suffix == ".svg":
        assert b"<svg" in path.read_bytes()[:2000]
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"figure{suffix}"]


def test_save_figure_defaults_to_png_and_replaces_an_existing_file(tmp_path):
    (tmp_path / "figure.png").write_bytes(b"old")
    path = save_figure(fig3b(_gamma_curves()), tmp_path / "figure")
    assert path.name == "figure.png" and path.read_bytes().startswith(b"\x89PNG")
    assert [p.name for p in tmp_path.iterdir()] == ["figure.png"]


def test_save_figure_gives_the_file_the_mode_of_a_plain_open(tmp_path):
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    path = save_figure(Figure(), tmp_path / "figure.png")
    assert path.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


def test_save_figure_refuses_other_suffixes_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match="jpg"):
        save_figure(Figure(), tmp_path / "figure.jpg")
    assert list(tmp_path.iterdir()) == []


class _Recorder:
    """A fake agent: greedy action = (row + col) % 4; weight j of a cell = (j + 1) * (row * size + col)."""

    def __init__(self, size: int, n_objectives: int) -> None:
        self.size, self.n = size, n_objectives
        self.obs: np.ndarray | None = None
        self.actions: np.ndarray | None = None

    def policy(self, obs: np.ndarray) -> np.ndarray:
        rows, cols = self._cells(obs)
        return (rows + cols) % 4

    def weights(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        self.obs, self.actions = obs.copy(), actions.copy()
        rows, cols = self._cells(obs)
        flat = rows * self.size + cols
        scale = np.arange(1, self.n + 1) / (self.n * self.size * self.size)
        return flat[:, None] * scale[None, :]

    def _cells(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = np.rint(obs[:, 0] * (self.size - 1)).astype(np.int64)
        cols = np.rint(obs[:, 1] * (self.size - 1)).astype(np.int64)
        return rows, cols


@pytest.mark.parametrize(
    ("env", "target", "accel", "t"),
    [
        (EnvConfig(), (9, 9), (5, 5), 50),
        (
            EnvConfig(size=7, station=(3, 2), episode_length=64, battery_capacity=23, boost_steps=5),
            (0, 6),
            None,
            17,
        ),
    ],
)
def test_weight_maps_builds_the_observations_of_efficient_delivery(env, target, accel, t):
    levels = (0.2, 0.5, 1.0)
    fake = _Recorder(env.size, 3)
    maps = weight_maps(
        fake.weights, fake.policy, env, ["delivery", "charging", "acceleration"], levels, target, accel, t
    )
    real = EfficientDelivery(
        size=env.size,
        station=env.station,
        episode_length=env.episode_length,
        battery_capacity=env.battery_capacity,
        boost_steps=env.boost_steps,
        boost_speed=env.boost_speed,
    )
    real.reset(seed=0)
    assert fake.obs is not None and fake.obs.dtype == np.float32 and fake.obs.shape == (3 * env.size**2, 10)
    for i, level in enumerate(levels):
        for row in range(env.size):
            for col in range(env.size):
                real.uav, real.target, real.accel = (row, col), target, accel
                real.battery = round(level * env.battery_capacity)
                real.boost_left, real.t = 0, t
                sent = fake.obs[i * env.size**2 + row * env.size + col]
                assert np.array_equal(sent, real._observation()), (level, row, col)
    assert maps["battery"] == [round(level * env.battery_capacity) for level in levels]


def test_weight_maps_keeps_the_weight_of_the_chosen_action_per_cell():
    env = EnvConfig(size=5)
    fake = _Recorder(env.size, 2)
    maps = weight_maps(
        fake.weights, fake.policy, env, ["delivery", "charging"], (0.5, 1.0), (4, 4), (2, 2), 10
    )
    assert maps["objectives"] == ["delivery", "charging"] and maps["battery_levels"] == [0.5, 1.0]
    assert maps["weights"].shape == (2, 2, 5, 5) and maps["actions"].shape == (2, 5, 5)
    flat = np.arange(25).reshape(5, 5)
    for level in range(2):
        assert np.allclose(maps["weights"][level, 0], flat / 50)
        assert np.allclose(maps["weights"][level, 1], 2 * flat / 50)
        rows, cols = np.indices((5, 5))
        assert np.array_equal(maps["actions"][level], (rows + cols) % 4)
    assert np.array_equal(fake.actions, maps["actions"].reshape(-1))
    assert maps["station"] == (0, 0) and maps["target"] == (4, 4) and maps["accel"] == (2, 2)


def test_weight_maps_refuses_a_weight_fn_of_the_wrong_shape():
    env = EnvConfig(size=4)
    with pytest.raises(ValueError, match="weight_fn"):
        weight_maps(
            lambda obs, a: np.zeros((len(obs), 3)),
            lambda obs: np.zeros(len(obs)),
            env,
            ["delivery"],
            target=(3, 3),
            accel=(1, 2),
        )
    with pytest.raises(ValueError, match="target"):
        weight_maps(lambda obs, a: np.zeros((len(obs), 1)), lambda obs: np.zeros(len(obs)), env, ["delivery"])


def test_weights_figure_has_one_panel_per_level_and_objective_on_a_fixed_scale():
    env = EnvConfig()
    fake = _Recorder(env.size, 3)
    maps = weight_maps(fake.weights, fake.policy, env, ["delivery", "charging", "acceleration"])
    fig = weights_figure(maps)
    assert isinstance(fig, Figure)
    panels = [ax for ax in fig.axes if ax.images]
    assert len(panels) == 3 * 3 and len(fig.axes) == 3 * 3 + 1  # plus the colourbar
    assert all(ax.images[0].get_clim() == (0.0, 1.0) for ax in panels)
    assert [ax.get_title() for ax in panels[:3]] == ["delivery", "charging", "acceleration"]
    assert np.allclose(panels[4].images[0].get_array(), maps["weights"][1, 1])
    # station, delivery location and accelerator are marked in every panel
    assert all(len(ax.get_lines()) == 3 for ax in panels)
    assert len(fig.legends) == 1 and len(fig.legends[0].get_texts()) == 3


def test_ablations_draws_one_row_per_variant_with_its_interval_and_seeds():
    from prefmorl_cli.analysis.figures import ablations

    final = pd.DataFrame(
        {
            "variant": ["pmorl (paper)"] * 3 + ["trajectory buffer: plain FIFO"] * 3,
            "seed": [0, 1, 2] * 2,
            "deliveries": [7.0, 8.0, 9.0, 3.0, 3.5, 4.0],
        }
    )
    fig = ablations(final, planner=13.0)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["pmorl (paper)", "trajectory buffer: plain FIFO"]
    notes = [t.get_text() for t in ax.texts]
    # Student-t intervals: 7, 8, 9 has sd 1 and 3, 3.5, 4 sd 0.5; t(0.975, 2) = 4.3027.
    assert notes == ["8.00 [5.52, 10.48], 3 seeds", "3.50 [2.26, 4.74], 3 seeds"]
    assert any(line.get_xdata()[0] == 13.0 for line in ax.get_lines())  # the planner's reference


def test_ablations_show_a_variant_of_one_seed_without_an_interval():
    from prefmorl_cli.analysis.figures import ablations

    final = pd.DataFrame(
        {"variant": ["pmorl (paper)"] * 2 + ["one"], "seed": [0, 1, 0], "deliveries": [7.0, 9.0, 3.0]}
    )
    notes = [t.get_text() for t in ablations(final).axes[0].texts]
    assert notes[1] == "3.00, 1 seed" and "nan" not in " ".join(notes)


def test_ablation_table_labels_one_change_each_and_leaves_out_other_runs(tmp_path):
    import dataclasses

    from prefmorl_cli.analysis.compare import ablation_table
    from prefmorl_cli.config import LearnerConfig, TrainConfig
    from prefmorl_cli.experiment.store import create_run

    paper = TrainConfig(total_steps=1_000, learner=LearnerConfig(tie_break="everywhere"))
    variants = {
        "paper": paper,
        "fifo": dataclasses.replace(paper, learner=LearnerConfig(retention="fifo", tie_break="everywhere")),
        "two changes": dataclasses.replace(
            paper, learner=LearnerConfig(retention="fifo", comparison="primary", tie_break="everywhere")
        ),
        "defaults and fifo": dataclasses.replace(paper, learner=LearnerConfig(retention="fifo")),
        "other gamma": dataclasses.replace(paper, dqn=dataclasses.replace(paper.dqn, gamma=0.8)),
        "dqn": dataclasses.replace(paper, method="dqn"),
    }
    runs = []
    for i, (name, config) in enumerate(variants.items()):
        run = create_run(tmp_path, config, run_id=name.replace(" ", "-"))
        run.mark_finished({"deliveries": float(i)})
        runs.append(run)
    table = ablation_table(runs)
    assert table["variant"].tolist() == ["pmorl (paper)", "trajectory buffer: plain FIFO"]
    assert table["deliveries"].tolist() == [0.0, 1.0]
    # The defaults' W alone is one change of the paper's: its own row.
    alone = create_run(tmp_path, TrainConfig(total_steps=1_000), run_id="defaults")
    alone.mark_finished({"deliveries": 9.0})
    assert ablation_table([*runs, alone])["variant"].tolist()[-1] == "no Pareto tie-break among the worst"


def _helper_frames() -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(2)
    keys = [(label, seed, step) for seed in range(3) for step in STEPS for label in ("pmorl", "dqn")]
    weights = pd.DataFrame(
        [(label, seed, step, helper, rng.uniform()) for label, seed, step in keys if label == "pmorl"
         for helper in ("key", "door")],
        columns=["label", "seed", "env_step", "helper", "value"],
    )  # fmt: skip
    events = pd.DataFrame(
        [
            (label, seed, step, helper, rng.poisson(2.0))
            for label, seed, step in keys
            for helper in ("key", "door")
        ],
        columns=["label", "seed", "env_step", "helper", "value"],
    )
    return weights, events


def test_helpers_figure_has_a_weight_and_an_events_panel_per_helper_with_pmorl_weights_only():
    weights, events = _helper_frames()
    fig = helpers_figure(weights, events, task="minigrid-doorkey")
    top, bottom = fig.axes[:2], fig.axes[2:]
    assert [ax.get_title() for ax in top] == ["key", "door"]
    assert all(len(ax.get_lines()) == 1 for ax in top)  # W is pmorl's alone
    assert all(len(ax.get_lines()) == 2 and len(_bands(ax)) == 2 for ax in bottom)
    (line,) = top[0].get_lines()
    expected = weights[weights["helper"] == "key"].groupby("env_step")["value"].mean()
    np.testing.assert_allclose(line.get_ydata(), expected.to_numpy())
    assert sorted(_legend_texts(fig)) == ["dqn (3 seeds)", "pmorl (3 seeds)"]


def test_helpers_figure_refuses_frames_without_their_columns():
    weights, events = _helper_frames()
    with pytest.raises(ValueError, match="helper"):
        helpers_figure(weights.drop(columns="helper"), events)
