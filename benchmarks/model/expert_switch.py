"""Expert denoisers by noise level on the validation drives: one network above ``t_switch``, another below.

Tests whether the shipped (preconditioned) network's lifted road comes from its less precise low-noise steps: the
last steps (t < t_switch) are handed to another checkpoint, by default the eps network shipped before. Prints
Mode 3 Chamfer distance, IoU 6/2 m and the road share (points within 0.5 m of the road) per drive and their mean.

Run (after ``make data``)::

    git show c26272d:gdm_ros/resources/gdm_default.pt > /tmp/eps_network.pt
    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. .venv/bin/python benchmarks/model/expert_switch.py \\
        --low /tmp/eps_network.pt 0 200 400 600
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from gdm_ros.metrics import height_above_road
from gdm_ros.evaluation.runs import RunSpec, generate
from gdm_ros.evaluation.sequences import VALIDATION_SEQUENCES, load_sequence
from gdm_ros.training.checkpoints import default_checkpoint_path, load_checkpoint
from gdm_ros.config import GdmConfig
from gdm_ros.stage2.denoiser import Denoiser
from gdm_ros.metrics import evaluate
from gdm_ros.stage2.network import GroupBatch
from gdm_ros.stage1.paths import resample_path


class ExpertSwitch:
    """A Denoiser: ``high`` for steps at t >= switch, ``low`` below; the noise schedule is ``high``'s."""

    def __init__(self, high: Denoiser, low: Denoiser, switch: int):
        self.high, self.low, self.switch = high, low, switch
        self.schedule = high.schedule
        self.device = high.device
        self.receptive_field = max(high.receptive_field, low.receptive_field)

    def predict_noise(self, batch: GroupBatch) -> torch.Tensor:
        expert = self.low if int(batch.t.max()) < self.switch else self.high
        return expert.predict_noise(batch)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('switches', nargs='+', type=int, help='t_switch values (0: the high network alone)')
    parser.add_argument('--high', type=Path, default=None, help='network above t_switch (default: shipped)')
    parser.add_argument('--low', type=Path, required=True, help='network below t_switch')
    parser.add_argument('--root', type=Path, default=Path('data/kitti360_synth'))
    parser.add_argument('--blocks', type=Path, default=Path('data/blocks'))
    args = parser.parse_args(argv)

    high = load_checkpoint(args.high or default_checkpoint_path()).model
    low = load_checkpoint(args.low).model
    base, rows = GdmConfig(), {}
    for drive, number in VALIDATION_SEQUENCES.items():
        seq = load_sequence(drive, args.root, args.blocks, number)
        stations = resample_path(seq.positions, spacing=1.0).points
        for switch in args.switches:
            points = generate(RunSpec(seq, 'gdm', 3, base), ExpertSwitch(high, low, switch)).points
            m = evaluate(seq.gt, points)
            road = float(np.mean(np.abs(height_above_road(points, stations, seq.ground_offset)) < 0.5))
            rows.setdefault(switch, []).append((m['cd'], m['iou_6'], m['iou_2'], road))
            print(f'{drive:5s} t_switch {switch:4d}  CD {m["cd"]:.3f}  IoU6 {m["iou_6"] * 100:.1f}  '
                  f'IoU2 {m["iou_2"] * 100:.1f}  road {road * 100:.1f} %', flush=True)
    for switch, values in rows.items():
        cd, iou6, iou2, road = np.mean(values, axis=0)
        print(f'mean  t_switch {switch:4d}  CD {cd:.3f}  IoU6 {iou6 * 100:.1f}  IoU2 {iou2 * 100:.1f}  '
              f'road {road * 100:.1f} %')
    return 0


if __name__ == '__main__':
    sys.exit(main())
