"""Run by tests/test_ddp.py under torchrun: train the synthetic world of test_train in this process's rank."""
import sys
from pathlib import Path

import torch.distributed as dist

sys.path.insert(0, str(Path(__file__).parent))
from test_train import _params, _run  # noqa: E402

if __name__ == "__main__":
    root, processes = Path(sys.argv[1]), int(sys.argv[2])
    dist.init_process_group("gloo")
    _run(root, "ddp", _params(epochs=6, batch_size=16, processes=processes))
    dist.destroy_process_group()
