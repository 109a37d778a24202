"""Test sequences as the benchmark sees them: the input path, the ground-truth map, and the Mode 3 sparse returns.

A sequence is a drive of a KITTI-360-layout root (real or synthetic) plus its block maps (``gdm_blocks``). The path
is the drive's pose positions (what a robot's odometry gives); the ground truth is the union of the drive's block
maps (150 m blocks, FPS to 50,000 points, within 40 m of the path), exactly the paper's protocol. The Mode 3
sparse returns are ``per_block`` points drawn from each block's ground truth with a seeded generator, as the paper
samples 50 LiDAR points per map.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.datasets.blocks import block_radius, list_blocks, load_block
from gdm_ros.datasets.kitti360 import Kitti360Drive
from gdm_ros.errors import GdmError
from gdm_ros.stage1.paths import arc_length

#: The benchmark's test sequences: Table I name -> drive number of the synthetic root (gdm_synth --all writes them).
TEST_SEQUENCES = {'I': 1, 'II': 2, 'III': 3}
#: The validation drives (``gdm_synth --sequence val val2``): sampler, stage and training settings are chosen on
#: them, never on a test sequence.
VALIDATION_SEQUENCES = {'val': 4, 'val2': 5}
#: where Mode 3's sparse returns are drawn from (:meth:`Sequence.sparse`)
SPARSE_SOURCES = ('map', 'scans')


@dataclass(frozen=True)
class Sequence:
    """One test sequence.

    Attributes:
        name: Table I name ('I', 'II', 'III', or 'quick').
        drive: drive folder name.
        positions: (N, 3) float64 world positions of the pose frame, in driving order.
        ground_offset: height of the pose frame above the road [m].
        gt: (P, 3) float64 world ground-truth map (all block maps together).
        block_points: list of (50000, 3) float64 world ground truth of each block (for the sparse draw).
        scan_points: None, or per block the map of the drive's own scans along it
            (:func:`gdm_ros.datasets.scan_draws.stretch_maps`): what ``sparse(..., source='scans')`` draws from.
        radius: [m] how far the ground truth reaches from the path horizontally (the blocks' ``radius``).
        scored_path: (K, 3) world path within ``radius`` of which the map is scored, or None: all of it is. A
            stretch cut out of a drive (:meth:`head`, a held-out block of :mod:`gdm_ros.evaluation.styles`) is
            imagined along the drive's path ``radius`` past its ends, as it would be inside the drive, and scored
            by the rule its ground truth was cut by (:mod:`gdm_ros.datasets.blocks`): that ground truth reaches
            ``radius`` past the stretch's ends, which the stretch's own stations never map.
    """

    name: str
    drive: str
    positions: np.ndarray
    ground_offset: float
    gt: np.ndarray
    block_points: list[np.ndarray]
    radius: float = 40.0
    scored_path: np.ndarray | None = None
    scan_points: list[np.ndarray] | None = None

    def scored(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the world ``points`` are scored (all without a ``scored_path``)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.scored_path is None:
            return np.ones(len(points), dtype=bool)
        dist, _ = cKDTree(self.scored_path[:, :2]).query(points[:, :2], distance_upper_bound=self.radius + 1e-9)
        return dist <= self.radius

    @property
    def length_km(self) -> float:
        """Path length [km]."""
        return float(arc_length(self.positions)[-1]) / 1000.0

    def head(self, blocks: int, block_length: float = 150.0) -> 'Sequence':
        """The first ``blocks`` blocks: their ground truth, the path on to ``radius`` past their end, scored around
        the path up to ``blocks * block_length`` metres (``scored_path``)."""
        s = arc_length(self.positions)
        end = blocks * block_length + 1e-9
        parts = self.block_points[:blocks]
        return Sequence(name=f'{self.name} (first {blocks * block_length:g} m)', drive=self.drive,
                        positions=self.positions[s <= end + self.radius], ground_offset=self.ground_offset,
                        gt=np.concatenate(parts), block_points=parts, radius=self.radius,
                        scored_path=self.positions[s <= end],
                        scan_points=None if self.scan_points is None else self.scan_points[:blocks])

    def sparse(self, per_block: int, seed: int, source: str = 'map') -> np.ndarray:
        """``per_block`` points of every block, drawn uniformly without replacement (seeded).

        ``source``: ``map``, the block's ground truth (the paper's draw); ``scans``, the map of the drive's own
        scans along it (:attr:`scan_points`), as ``kitti360_to_bag --scans`` draws a bag's sparse points.

        Raises:
            GdmError: an unknown source, or ``scans`` for a sequence loaded without its scan maps.
        """
        if source not in SPARSE_SOURCES:
            raise GdmError(f'sparse source must be one of {", ".join(SPARSE_SOURCES)}, got {source!r}')
        if source == 'scans' and self.scan_points is None:
            raise GdmError(f'{self.name}: loaded without the maps of its scans, so nothing to draw from them')
        pools = self.block_points if source == 'map' else self.scan_points
        rng = np.random.default_rng([seed, 360] if source == 'map' else [seed, 361])
        picks = [b[rng.choice(len(b), size=min(per_block, len(b)), replace=False)] for b in pools or []]
        return np.concatenate(picks) if picks else np.zeros((0, 3))


def load_sequence(name: str, root: str | Path, blocks: str | Path, drive: int | str) -> Sequence:
    """Load a sequence from a KITTI-360-layout ``root`` and the block maps of the drive under ``blocks``.

    Raises:
        GdmError: the drive has no block maps (run ``gdm_blocks`` first).
        DataFormatError: a pose or block file is malformed.
    """
    d = Kitti360Drive(root, drive)
    folder = Path(blocks) / d.name
    files = list_blocks(folder) if folder.is_dir() else []
    if not files:
        raise GdmError(f'no block maps for {d.name} in {folder}: run gdm_blocks on {root} first')
    block_points = [load_block(f).points_world() for f in files]
    return Sequence(name=name, drive=d.name, positions=d.poses.positions, ground_offset=d.ground_offset,
                    gt=np.concatenate(block_points), block_points=block_points, radius=block_radius(folder))
