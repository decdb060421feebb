"""Ground truth of evaluation pairs on tiny hand-checked cases."""
import numpy as np
import pytest

from caevpr.datasets.traversal import DatasetError, EvalPair, Traversal


def trav(name, xs=None, frames=None):
    n = len(xs) if xs is not None else len(frames)
    pos = None if xs is None else np.column_stack([xs, np.zeros(n)]).astype(float)
    return Traversal(name, name, tuple(f"{name}/{i}.png" for i in range(n)), positions=pos,
                     frames=None if frames is None else np.asarray(frames))


def test_radius_positives_and_dropped_queries():
    db = trav("db", xs=[0, 10, 20, 30, 100])
    q = trav("q", xs=[1, 26, 500])  # the last query has no database image within 25 m
    pair = EvalPair.from_radius("p", db, q, radius_m=25)
    assert pair.dropped == 1 and pair.n_queries == 2
    assert [p.tolist() for p in pair.positives] == [[0, 1, 2], [1, 2, 3]]
    assert pair.query.images == ("q/0.png", "q/1.png")
    assert pair.positive_matrix().sum() == 6


def test_frame_window_symmetric_and_asymmetric():
    db = trav("db", frames=[0, 1, 2, 3, 4, 5, 6])
    q = trav("q", frames=[3, 6])
    sym = EvalPair.from_frame_window("p", db, q, 2)
    assert [p.tolist() for p in sym.positives] == [[1, 2, 3, 4, 5], [4, 5, 6]]
    asym = EvalPair.from_frame_window("p", db, q, (-3, 2))  # the authors' Nordland window
    assert [p.tolist() for p in asym.positives] == [[0, 1, 2, 3, 4, 5], [3, 4, 5, 6]]


def test_explicit_matrix_and_its_shape_check():
    db, q = trav("db", frames=[0, 1, 2]), trav("q", frames=[0, 1])
    pair = EvalPair.from_matrix("p", db, q, [[0, 1, 1], [0, 0, 0]])
    assert pair.dropped == 1 and pair.positives[0].tolist() == [1, 2]
    with pytest.raises(DatasetError, match=r"shape \(3, 2\), expected \(2 queries, 3 database"):
        EvalPair.from_matrix("p", db, q, np.zeros((3, 2)))


def test_traversal_checks_lengths():
    with pytest.raises(DatasetError, match="no images"):
        Traversal("t", "c", (), positions=np.zeros((0, 2)))
    with pytest.raises(DatasetError, match="positions has shape"):
        Traversal("t", "c", ("a", "b"), positions=np.zeros((3, 2)))
