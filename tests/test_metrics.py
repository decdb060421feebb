"""Retrieval and metrics against tiny cases worked out by hand."""
import numpy as np
import pytest

from caevpr.retrieval import metrics as M
from caevpr.retrieval import search as R


def _nn(index, similarity):
    return R.Neighbours(np.asarray(index), np.asarray(similarity, dtype=np.float32))


def test_top_k_matches_brute_force_and_is_chunk_independent():
    rng = np.random.default_rng(0)
    db, q = rng.normal(size=(53, 7)), rng.normal(size=(11, 7))
    exact = R.InMemory(q).values @ R.InMemory(db).values.T
    want = np.argsort(-exact, axis=1, kind="stable")[:, :5]
    for chunk in (4, 16, 1000):
        got = R.top_k(R.InMemory(q), R.InMemory(db), 5, chunk=chunk)
        np.testing.assert_array_equal(got.index, want)
        np.testing.assert_allclose(got.similarity, np.take_along_axis(exact, want, 1), rtol=1e-5)
    np.testing.assert_allclose(got.distance, np.linalg.norm(
        R.InMemory(q).values[:, None] - R.InMemory(db).values[want], axis=2), rtol=1e-4)


def test_recall_at_n_by_hand():
    # query 0: correct at rank 1; query 1: at rank 3; query 2: never
    nn = _nn([[4, 1, 2], [0, 1, 2], [5, 6, 7]], np.ones((3, 3)))
    positives = [np.array([4]), np.array([2, 9]), np.array([0])]
    assert M.recall_at_n(nn, positives, (1, 2, 3)) == {1: pytest.approx(1 / 3), 2: pytest.approx(1 / 3), 3: pytest.approx(2 / 3)}
    with pytest.raises(ValueError, match="Recall@5"):
        M.recall_at_n(nn, positives, (5,))


def test_pr_curve_and_ap_in_both_conventions_by_hand():
    # top-1 decisions, most confident first: correct, wrong, correct, wrong (4 queries, 2 correct)
    nn = _nn([[0], [0], [0], [0]], [[0.9], [0.8], [0.7], [0.6]])
    positives = [np.array([0]), np.array([1]), np.array([0]), np.array([1])]
    pr = M.pr_curve(nn, positives)
    # recall over correct decisions: AP = (1/2)(1/1) + (1/2)(2/3) = 5/6
    assert pr.ap == pytest.approx(5 / 6)
    # recall over the 4 queries with a true match: AP = (1/4)(1) + (1/4)(2/3) = 5/12
    assert pr.ap_of_queries == pytest.approx(5 / 12)
    # only the first decision has precision 1: recall 1/2 of correct decisions, 1/4 of queries
    assert pr.recall_at_full_precision() == pytest.approx(0.5)
    assert pr.recall_at_full_precision(of_queries=True) == pytest.approx(0.25)
    assert (pr.n_queries, pr.n_correct) == (4, 2)


def test_recall_at_full_precision_is_zero_when_the_surest_decision_is_wrong():
    nn = _nn([[1], [0]], [[0.9], [0.5]])
    pr = M.pr_curve(nn, [np.array([0]), np.array([0])])
    assert pr.recall_at_full_precision() == 0.0


def test_distance_histograms_split_true_and_false_pairs():
    db = np.eye(3)  # unit vectors: distance 0 to itself, sqrt(2) to the others
    q = np.eye(3)[:2]
    h = R.distance_histograms(R.InMemory(q), R.InMemory(db), [np.array([0]), np.array([1])], bins=4, chunk=2)
    assert h.true_counts.sum() == 2 and h.false_counts.sum() == 4
    assert h.true_mean == pytest.approx(0.0, abs=1e-3) and h.false_mean == pytest.approx(np.sqrt(2), rel=1e-4)
    assert h.gap == pytest.approx(np.sqrt(2), rel=1e-3)


def test_recall_beyond_a_database_smaller_than_n_counts_the_whole_database():
    """A validation region's database under the paper's protocol can hold fewer frames than the largest N: R@N is
    then the share found anywhere in it; without the database size, too few neighbours is still an error."""
    import pytest as _pytest

    from caevpr.retrieval.metrics import recall_at_n
    from caevpr.retrieval.search import Neighbours

    nn = Neighbours(np.array([[0, 1, 2], [2, 1, 0]]), np.zeros((2, 3), np.float32))
    positives = [np.array([2]), np.array([5])]  # the second query's match is not among the 3 images
    assert recall_at_n(nn, positives, (1, 3, 20), database_size=3) == {1: 0.0, 3: 0.5, 20: 0.5}
    with _pytest.raises(ValueError, match="needs at least 20 neighbours"):
        recall_at_n(nn, positives, (1, 20))
