"""The suite's own set-up in conftest.py: the order the long modules start in, and the threads per worker."""
import os

import pytest
import torch

import conftest
from conftest import LONGEST_FIRST, ROOT, THREAD_VARIABLES


def test_the_longest_first_order_names_modules_that_exist():
    """A renamed module would otherwise drop out of the order silently and might start last."""
    missing = [name for name in LONGEST_FIRST if not (ROOT / "tests" / name).is_file()]
    assert not missing, f"conftest.LONGEST_FIRST names {missing}, which tests/ does not hold: rename them there"
    assert len(set(LONGEST_FIRST)) == len(LONGEST_FIRST)


@pytest.fixture
def torch_threads():
    """Put torch's thread count back after a test that changes it."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("workers, cores, threads", [("2", 2, "1"), ("2", 8, "4"), ("3", 2, "1"), ("1", 2, None)])
def test_each_worker_gets_its_share_of_the_cores(monkeypatch, torch_threads, workers, cores, threads):
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", workers)
    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: cores)
    conftest.share_cores_between_workers()
    assert [os.environ.get(name) for name in THREAD_VARIABLES] == [threads] * 3
    if threads is not None:
        assert torch.get_num_threads() == int(threads)


def test_a_thread_count_the_caller_set_is_kept(monkeypatch, torch_threads):
    monkeypatch.setenv("PYTEST_XDIST_WORKER_COUNT", "2")
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    conftest.share_cores_between_workers()
    assert os.environ["OMP_NUM_THREADS"] == "2" and torch.get_num_threads() == 2
