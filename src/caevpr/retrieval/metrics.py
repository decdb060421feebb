"""Retrieval metrics of place recognition, from nearest neighbours and per-query ground truth."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .search import Neighbours


def correct_matrix(nn: Neighbours, positives: Sequence[np.ndarray]) -> np.ndarray:
    """(M, k) booleans: is the j-th retrieved database image of query i a correct match?"""
    if len(positives) != len(nn.index):
        raise ValueError(f"{len(positives)} positive lists for {len(nn.index)} queries")
    if not len(positives):
        return np.zeros((0, nn.index.shape[1]), bool)
    return np.stack([np.isin(row, pos) for row, pos in zip(nn.index, positives)])


def recall_at_n(nn: Neighbours, positives: Sequence[np.ndarray], ns: Sequence[int] = (1, 5, 10, 20),
                database_size: int | None = None) -> dict[int, float]:
    """Recall@N: the share of queries with a correct match among their N nearest database images. With
    `database_size`, an N beyond a database that small counts every database image (a validation region's
    database under the paper's protocol can hold fewer than 20 frames)."""
    hit = correct_matrix(nn, positives)
    k = hit.shape[1]
    out = {}
    for n in ns:
        if n > k and not (database_size is not None and k == database_size):
            raise ValueError(f"Recall@{n} needs at least {n} neighbours per query, got {k}")
        out[n] = float(hit[:, :n].any(axis=1).mean()) if len(hit) else float("nan")  # n > k: the whole database
    return out


@dataclass(frozen=True)
class PRCurve:
    """Precision-recall over each query's top-1 decision, scored by its cosine similarity.

    `recall` divides by the number of correct top-1 decisions (the authors' code, scikit-learn's convention);
    `recall_of_queries` divides by the number of queries with a true match (every query of a pair has one)."""

    precision: np.ndarray
    recall: np.ndarray
    recall_of_queries: np.ndarray
    thresholds: np.ndarray
    ap: float  # average precision, recall over correct top-1 decisions
    ap_of_queries: float  # average precision, recall over queries with a true match
    n_queries: int
    n_correct: int

    def recall_at_full_precision(self, of_queries: bool = False) -> float:
        """The largest recall whose precision is exactly 1 (0 when the most confident decision is wrong)."""
        r = self.recall_of_queries if of_queries else self.recall
        exact = self.precision == 1.0
        return float(r[exact].max()) if exact.any() else 0.0


def pr_curve(nn: Neighbours, positives: Sequence[np.ndarray]) -> PRCurve:
    """The PR curve and AP of a pair's top-1 decisions (scikit-learn's precision_recall_curve and
    average_precision_score on (top-1 correct?, top-1 cosine similarity)), in both recall conventions."""
    from sklearn.metrics import average_precision_score, precision_recall_curve  # here: 1 s of imports

    correct = correct_matrix(nn, positives)[:, 0]
    scores = nn.similarity[:, 0]
    n, n_correct = len(correct), int(correct.sum())
    if n_correct == 0:  # no correct decision: precision 0 everywhere, AP 0
        zero = np.zeros(1)
        return PRCurve(zero, zero, zero, np.zeros(0), 0.0, 0.0, n, 0)
    precision, recall, thresholds = precision_recall_curve(correct, scores)
    ap = float(average_precision_score(correct, scores))
    share = n_correct / n
    return PRCurve(precision, recall, recall * share, thresholds, ap, ap * share, n, n_correct)
