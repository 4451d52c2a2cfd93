import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prefmorl_cli.preference import tpd


def _evaluation_sets(max_rows: int = 12) -> st.SearchStrategy[tuple[np.ndarray, int]]:
    """Small integer return matrices (rows, n) with many ties, and a primary index."""

    @st.composite
    def build(draw: st.DrawFn) -> tuple[np.ndarray, int]:
        n = draw(st.integers(1, 4))
        rows = draw(st.integers(0, max_rows))
        values = draw(st.lists(st.integers(-2, 2), min_size=rows * n, max_size=rows * n))
        primary = draw(st.integers(0, n - 1))
        return np.array(values, dtype=np.float64).reshape(rows, n), primary

    return build()


def _reference_fronts(points: np.ndarray) -> list[int]:
    """Front index by the textbook definition: peel off the undominated rows one layer at a time."""

    def pareto(a: np.ndarray, b: np.ndarray) -> bool:
        return bool(np.all(a >= b) and np.any(a > b))

    fronts = [-1] * len(points)
    remaining = set(range(len(points)))
    front = 0
    while remaining:
        layer = {i for i in remaining if not any(pareto(points[j], points[i]) for j in remaining)}
        for i in layer:
            fronts[i] = front
        remaining -= layer
        front += 1
    return fronts


def test_higher_primary_return_dominates_even_when_worse_elsewhere() -> None:
    better_primary = np.array([3.0, -10.0, -10.0])
    better_helpers = np.array([2.0, 50.0, 50.0])
    assert tpd.dominates(better_primary, better_helpers)
    assert not tpd.dominates(better_helpers, better_primary)


def test_primary_index_selects_the_objective_that_decides() -> None:
    a = np.array([1.0, 5.0])
    b = np.array([2.0, 4.0])
    assert tpd.dominates(b, a, primary=0)
    assert tpd.dominates(a, b, primary=1)
    assert not tpd.dominates(b, a, primary=1)


def test_equal_primary_decided_by_pareto_dominance() -> None:
    a = np.array([2.0, 1.0, 3.0])
    b = np.array([2.0, 1.0, 2.0])
    assert tpd.dominates(a, b)
    assert not tpd.dominates(b, a)
    assert tpd.label_pairs(a[None], b[None]).tolist() == [1.0]
    assert tpd.label_pairs(b[None], a[None]).tolist() == [0.0]


def test_lower_primary_never_dominates() -> None:
    assert not tpd.dominates(np.array([1.0, 9.0, 9.0]), np.array([2.0, 0.0, 0.0]))


def test_incomparable_pairs_are_labelled_nan() -> None:
    ea = np.array([[2.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    eb = np.array([[2.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    labels = tpd.label_pairs(ea, eb)
    assert labels.dtype == np.float64
    assert labels.shape == (3,)
    assert np.isnan(labels).all()
    for a, b in zip(ea, eb, strict=True):
        assert not tpd.dominates(a, b) and not tpd.dominates(b, a)


def test_label_pairs_mixes_all_three_outcomes() -> None:
    ea = np.array([[3.0, 0.0], [1.0, 5.0], [2.0, 2.0], [2.0, 1.0]])
    eb = np.array([[2.0, 9.0], [4.0, 0.0], [2.0, 1.0], [2.0, 1.0]])
    np.testing.assert_array_equal(tpd.label_pairs(ea, eb), [1.0, 0.0, 1.0, np.nan])


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 4).flatmap(
        lambda n: st.tuples(
            st.lists(st.lists(st.integers(-2, 2), min_size=n, max_size=n), min_size=1, max_size=8),
            st.lists(st.lists(st.integers(-2, 2), min_size=n, max_size=n), min_size=8, max_size=8),
            st.integers(0, n - 1),
        )
    )
)
def test_label_pairs_agrees_with_dominates(case: tuple[list[list[int]], list[list[int]], int]) -> None:
    rows_a, rows_b, primary = case
    ea = np.array(rows_a, dtype=np.float64)
    eb = np.array(rows_b[: len(rows_a)], dtype=np.float64)
    labels = tpd.label_pairs(ea, eb, primary)
    for a, b, label in zip(ea, eb, labels, strict=True):
        a_wins, b_wins = tpd.dominates(a, b, primary), tpd.dominates(b, a, primary)
        assert not (a_wins and b_wins), "domination must be asymmetric"
        expected = 1.0 if a_wins else 0.0 if b_wins else np.nan
        np.testing.assert_array_equal(label, expected)


def test_above_worst_leaves_ties_at_the_lowest_primary_unlabelled_and_labels_the_rest_as_tpd() -> None:
    ea = np.array([[0.0, 9.0], [1.0, 5.0], [1.0, 1.0], [2.0, 0.0]])
    eb = np.array([[0.0, 1.0], [1.0, 2.0], [0.0, 7.0], [0.0, 3.0]])
    np.testing.assert_array_equal(tpd.label_pairs(ea, eb), [1.0, 1.0, 1.0, 1.0])
    np.testing.assert_array_equal(tpd.label_pairs(ea, eb, tie_break="above-worst"), [np.nan, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="tie_break must be one of everywhere, above-worst"):
        tpd.label_pairs(ea, eb, tie_break="never")  # type: ignore[arg-type]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 3), st.integers(0, 3), st.integers(0, 3), st.integers(0, 3)), min_size=1
    )
)
def test_above_worst_differs_from_tpd_only_on_ties_at_the_lowest_primary(rows) -> None:
    pairs = np.array(rows, dtype=np.float64)
    ea, eb = pairs[:, :2], pairs[:, 2:]
    full, above = tpd.label_pairs(ea, eb), tpd.label_pairs(ea, eb, tie_break="above-worst")
    worst = min(ea[:, 0].min(), eb[:, 0].min())
    at_worst = (ea[:, 0] == worst) & (eb[:, 0] == worst)
    assert np.isnan(above[at_worst]).all()
    np.testing.assert_array_equal(above[~at_worst], full[~at_worst])


def test_label_pairs_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError):
        tpd.label_pairs(np.zeros((3, 2)), np.zeros((2, 2)))


def test_nondominated_fronts_of_a_known_set() -> None:
    points = np.array([[3, 0], [0, 3], [2, 2], [1, 1], [2, 0], [0, 0], [2, 2]], dtype=np.float64)
    # Equal rows share a front; [2,0] is only beaten by [3,0] and [2,2]; [0,0] sits under [1,1].
    np.testing.assert_array_equal(tpd.nondominated_fronts(points), [0, 0, 0, 1, 1, 2, 0])


@settings(max_examples=200, deadline=None)
@given(_evaluation_sets())
def test_nondominated_fronts_match_the_layer_definition(case: tuple[np.ndarray, int]) -> None:
    points, _ = case
    assert tpd.nondominated_fronts(points).tolist() == _reference_fronts(points)


def test_rank_orders_by_primary_then_front_then_recency() -> None:
    evaluations = np.array(
        [
            [1.0, 0.0, 0.0],  # 0: primary 1, front 1 of its tie group
            [5.0, 0.0, 0.0],  # 1: unique best primary, despite the worst helpers
            [1.0, 3.0, 3.0],  # 2: primary 1, front 0
            [1.0, 0.0, 0.0],  # 3: duplicate of 0 but newer
            [0.0, 9.0, 9.0],  # 4: lowest primary, despite the best helpers
            [1.0, 4.0, 0.0],  # 5: primary 1, front 0, incomparable with 2
        ]
    )
    ages = np.array([10, 11, 12, 13, 14, 9])
    # Front 0 of the primary-1 group is {2, 5}; the newer (2, age 12) goes before 5 (age 9).
    np.testing.assert_array_equal(tpd.rank(evaluations, ages), [1, 2, 5, 3, 0, 4])


def test_rank_without_ages_treats_higher_index_as_newer() -> None:
    evaluations = np.zeros((4, 2))
    np.testing.assert_array_equal(tpd.rank(evaluations), [3, 2, 1, 0])


def test_rank_fronts_are_computed_within_each_primary_tie_group() -> None:
    # Row 2 is Pareto-dominated on the helpers by row 0, but row 0 has another primary return; within
    # its own group rows 1 and 2 are incomparable, so recency puts the newer row 2 first.
    evaluations = np.array([[2.0, 9.0, 1.0], [1.0, 0.0, 5.0], [1.0, 5.0, 0.0]])
    np.testing.assert_array_equal(tpd.rank(evaluations), [0, 2, 1])


@settings(max_examples=200, deadline=None)
@given(_evaluation_sets(), st.randoms(use_true_random=False))
def test_rank_matches_a_sort_by_primary_front_and_age(case: tuple[np.ndarray, int], random) -> None:
    evaluations, primary = case
    ages = list(range(len(evaluations)))
    random.shuffle(ages)
    others = np.delete(evaluations, primary, axis=1)
    fronts = [0] * len(evaluations)
    for value in set(evaluations[:, primary].tolist()):
        group = np.flatnonzero(evaluations[:, primary] == value)
        for index, front in zip(group, _reference_fronts(others[group]), strict=True):
            fronts[index] = front
    expected = sorted(range(len(evaluations)), key=lambda i: (-evaluations[i, primary], fronts[i], -ages[i]))
    assert tpd.rank(evaluations, np.array(ages, dtype=np.int64), primary).tolist() == expected


@settings(max_examples=300, deadline=None)
@given(_evaluation_sets(max_rows=20), st.integers(0, 22), st.randoms(use_true_random=False))
def test_best_picks_exactly_the_first_k_of_the_ranking(case: tuple[np.ndarray, int], k: int, random) -> None:
    evaluations, primary = case
    ages = list(range(len(evaluations)))
    random.shuffle(ages)
    ages_array = np.array(ages, dtype=np.int64)
    expected = np.zeros(len(evaluations), dtype=bool)
    expected[tpd.rank(evaluations, ages_array, primary)[:k]] = True
    np.testing.assert_array_equal(tpd.best(evaluations, k, ages_array, primary), expected)


def test_best_breaks_the_tie_at_the_cut_by_front_then_recency() -> None:
    # Three share the cut's primary return 1: (1, 5) and (1, 4) are front 0 and 1, (1, 5) newer.
    evaluations = np.array([[2.0, 0.0], [1.0, 4.0], [1.0, 5.0], [1.0, 5.0], [0.0, 9.0]])
    ages = np.array([0, 1, 2, 3, 4])
    assert tpd.best(evaluations, 2, ages).tolist() == [True, False, False, True, False]
    assert tpd.best(evaluations, 4, ages).tolist() == [True, True, True, True, False]


def test_rank_with_one_objective_is_primary_then_recency() -> None:
    evaluations = np.array([[1.0], [3.0], [1.0], [2.0]])
    np.testing.assert_array_equal(tpd.rank(evaluations), [1, 3, 2, 0])


def test_rank_of_an_empty_buffer_is_empty() -> None:
    assert tpd.rank(np.zeros((0, 3))).shape == (0,)


# -- the "primary" comparison (the ablation without the Pareto tie-break) ------------------------------


def test_a_primary_tie_with_pareto_dominance_is_labelled_by_tpd_but_not_by_primary_comparison() -> None:
    better = np.array([[2.0, 1.0, 3.0]])
    worse = np.array([[2.0, 1.0, 2.0]])
    assert tpd.label_pairs(better, worse, comparison="tpd").tolist() == [1.0]
    assert tpd.label_pairs(worse, better, comparison="tpd").tolist() == [0.0]
    assert np.isnan(tpd.label_pairs(better, worse, comparison="primary")).all()
    assert np.isnan(tpd.label_pairs(worse, better, comparison="primary")).all()


def test_primary_comparison_agrees_with_tpd_whenever_the_primary_returns_differ() -> None:
    ea = np.array([[3.0, 0.0, 0.0], [1.0, 9.0, 9.0], [2.0, 5.0, 0.0], [0.0, 1.0, 1.0]])
    eb = np.array([[2.0, 9.0, 9.0], [4.0, 0.0, 0.0], [2.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    np.testing.assert_array_equal(tpd.label_pairs(ea, eb, comparison="tpd"), [1.0, 0.0, 1.0, np.nan])
    np.testing.assert_array_equal(tpd.label_pairs(ea, eb, comparison="primary"), [1.0, 0.0, np.nan, np.nan])


@settings(max_examples=200, deadline=None)
@given(_evaluation_sets(max_rows=16))
def test_primary_comparison_is_the_sign_of_the_primary_difference(case: tuple[np.ndarray, int]) -> None:
    evaluations, primary = case
    half = len(evaluations) // 2
    ea, eb = evaluations[:half], evaluations[half : 2 * half]
    difference = ea[:, primary] - eb[:, primary]
    expected = np.where(difference > 0, 1.0, np.where(difference < 0, 0.0, np.nan))
    np.testing.assert_array_equal(tpd.label_pairs(ea, eb, primary, comparison="primary"), expected)


def test_label_pairs_rejects_an_unknown_comparison() -> None:
    with pytest.raises(ValueError, match="comparison"):
        tpd.label_pairs(np.zeros((1, 2)), np.zeros((1, 2)), comparison="pareto")  # type: ignore[arg-type]
