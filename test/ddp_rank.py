"""One rank of test_training_ddp.py's run: ``python -m torch.distributed.run --nproc_per_node=2 ddp_rank.py OUT``.

Every rank trains the tiny recipe of that test on the same two synthetic blocks (gloo on CPU, one thread) and
writes the weights it ended with to ``OUT/rank<R>.pt``; rank 0 also writes the checkpoint ``OUT/ddp.pt``.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_training import synth_block  # noqa: E402
from test_training_ddp import ddp_config  # noqa: E402

from gdm_ros.training.crops import TrainingData  # noqa: E402
from gdm_ros.training.loop import train  # noqa: E402


def main(out: Path) -> int:
    torch.set_num_threads(1)
    cfg = ddp_config()
    data = TrainingData([synth_block(0), synth_block(1)], cfg)
    result = train(cfg, data, out / 'ddp.pt', progress=False, log=lambda _: None)
    assert result.model is not None
    torch.save(result.model.state_dict(), out / f'rank{os.environ["RANK"]}.pt')
    return 0


if __name__ == '__main__':
    raise SystemExit(main(Path(sys.argv[1])))
