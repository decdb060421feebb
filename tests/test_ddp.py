"""DistributedDataParallel training on the CPU: 2 processes on gloo against one process, same global batch."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from caevpr.store import checkpoints as T
from test_train import _params, _run, _world

# Without SyncBatchNorm (CUDA only), each CPU process normalises its half batch with its own statistics,
# so the curves agree closely but not exactly; this is the stated tolerance on the training loss.
LOSS_TOLERANCE = 0.05  # relative, every epoch


def test_two_gloo_processes_match_one_process(tmp_path):
    _world(tmp_path)
    single = _run(tmp_path, "single", _params(epochs=6, batch_size=16))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                          str(Path(__file__).parent / "ddp_worker.py"), str(tmp_path), "2"],
                         env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    state = torch.load(tmp_path / "ddp" / T.STATE, weights_only=True)
    assert state["epoch"] == 6 and state["identity"]["processes"] == 2
    ddp = pd.DataFrame(state["history"])
    a, b = single.history["train_loss"].to_numpy()[1:], ddp["train_loss"].to_numpy()[1:]
    assert np.all(np.abs(a - b) / a < LOSS_TOLERANCE), (a, b)
    assert b[-1] < b[0]  # it learned
    assert (tmp_path / "ddp" / T.LAST).is_file()
    # the finished run reloads in one process (what the train stage does after torchrun) without retraining
    again = _run(tmp_path, "ddp", _params(epochs=6, batch_size=16, processes=2))
    assert list(again.history["train_loss"][1:]) == list(ddp["train_loss"][1:])
    print("relative train-loss difference per epoch, 2 gloo processes vs 1:", np.round(np.abs(a - b) / a, 4))


def test_an_unfinished_multi_process_run_is_not_continued_alone(tmp_path):
    _world(tmp_path)
    with pytest.raises(RuntimeError, match=r"train.processes = 2 but this is 1 process"):
        _run(tmp_path, "x", _params(processes=2))
