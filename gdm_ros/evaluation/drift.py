"""A real SLAM estimate replayed into the online core, then corrected by the ground truth.

Shared by ``test/test_drift_kitti00.py`` (a cut of KITTI 00, in ``make test``) and ``bench_drift.py`` (the whole
drive). The data are ``../shared/data/real/kitti00_slam_estimates`` (SOURCES.md there): the ground truth of KITTI
odometry sequence 00, its frame times, and two real estimates of the same drive, ORB-SLAM and S-PTAM, all in
KITTI's camera convention and never copied into this repository.

How the files relate, checked by :func:`load_drive` rather than assumed:

* one pose a line in every file and one time a line in the times file, the same number of lines: frame ``i`` of
  an estimate is frame ``i`` of the ground truth, so the stamps match one to one (no association by time needed);
* every estimate starts at the identity, as the ground truth does: the three share the world frame of the first
  camera pose, which is what a robot's odometry does (its world is where it started). The estimate is therefore
  replayed as it is, and the ground truth is the correction of the same poses in the same frame;
* no scale is applied. A monocular estimate would need a similarity alignment, but the least-squares similarity
  (Umeyama) of these two to the ground truth has a scale of 1.005 (:func:`similarity_fit`, reported by the
  benchmark): both are metric. Aligning them to the ground truth before the replay would also hide the drift
  this test is about (ORB-SLAM: up to 13 m from the ground truth as replayed, 2.7 m after a similarity fit).

What is compared (all Mode 1, path only, the shipped checkpoint, :func:`gdm_ros.metrics.chamfer_distance`):

* the reference: the ground-truth path fed to an :class:`OnlineSession` as the online path (seed ``seed_truth``);
* seed to seed: the same with another seed (``seed_other``): how closely two imaginings of that path agree;
* uncorrected: the estimate fed as the online path (``seed_estimate``), the whole drive imagined;
* corrected: that session after the ground truth came in as a full-history path at the same stamps (a loop
  closure that re-sends the past), once the map followed it (tiles moved rigidly or imagined again).

The three seeds differ so that no comparison shares the noise of its reference (tile ``k`` of a session with
seed ``s`` uses ``s + k``, and the streams are keyed by the tile's first station: with one seed for all, the
estimate's first tiles would reuse the reference's noise and look better than any independent imagining).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gdm_ros.config import GdmConfig
from gdm_ros.datasets.kitti_odometry import (KITTI_CAMERA_HEIGHT, kitti_odometry_to_z_up, pose_quaternions,
                                             read_kitti_odometry, read_kitti_times)
from gdm_ros.errors import DataFormatError, GdmError
from gdm_ros.metrics import chamfer_distance
from gdm_ros.online.session import OnlineSession
from gdm_ros.online.worker import imagine_due

#: The folder of the estimates, relative to the repository's parent (``../shared``).
DATA = Path('shared') / 'data' / 'real' / 'kitti00_slam_estimates'
#: Estimate name -> file in :data:`DATA`.
ESTIMATES = {'ORB-SLAM': 'KITTI_00_ORB.txt', 'S-PTAM': 'KITTI_00_SPTAM.txt'}
TRUTH, TIMES = 'KITTI_00_gt.txt', 'KITTI_00_gt_times.txt'
#: The map frame of the replay (the pose messages' frame_id).
FRAME = 'map'
#: Poses per path message of the replay: 1 s of KITTI's 10 Hz poses (an odometry-rate sliding window).
MESSAGE_POSES = 10
#: The first poses of the estimates and the ground truth must agree this closely [m] (they are identities).
SAME_START = 1e-6


@dataclass(frozen=True)
class Drive:
    """Poses of one drive in the z-up world: what a robot's pose source publishes.

    Attributes:
        stamps: (N,) int64 nanoseconds, strictly increasing.
        positions: (N, 3) metres.
        quaternions: (N, 4) x y z w, the vehicle's orientation (x forward, z up).
    """

    stamps: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray

    def __len__(self) -> int:
        return len(self.stamps)

    def cut(self, frames: slice) -> Drive:
        """The poses of ``frames`` (a slice of frame indices)."""
        return Drive(self.stamps[frames], self.positions[frames], self.quaternions[frames])


def load_drive(folder: Path, estimate: str) -> tuple[Drive, Drive]:
    """The ground truth and one estimate of KITTI 00, in the z-up world, stamped by the times file.

    Args:
        folder: the ``kitti00_slam_estimates`` folder.
        estimate: a key of :data:`ESTIMATES`.

    Returns:
        ``(truth, estimate)``, frame ``i`` of one at the stamp of frame ``i`` of the other.

    Raises:
        DataFormatError: a file is malformed, the files disagree in length, or the estimate does not start at
            the ground truth's first pose (then frames would need an alignment this replay does not make).
        KeyError: ``estimate`` is not a key of :data:`ESTIMATES`.
    """
    stamps = read_kitti_times(folder / TIMES)
    truth = kitti_odometry_to_z_up(read_kitti_odometry(folder / TRUTH))
    est_file = folder / ESTIMATES[estimate]
    est = kitti_odometry_to_z_up(read_kitti_odometry(est_file))
    if not len(stamps) == len(truth) == len(est):
        raise DataFormatError(est_file, f'{len(est)} poses, the ground truth {len(truth)}, the times file '
                                        f'{len(stamps)}: frames cannot be matched one to one')
    start = float(np.abs(est.poses[0] - truth.poses[0]).max())
    if start > SAME_START:
        raise DataFormatError(est_file, f'the first pose differs from the ground truth\'s by {start:.3g}: the '
                                        f'estimate is in another world frame')
    return (Drive(stamps, truth.positions.copy(), pose_quaternions(truth)),
            Drive(stamps, est.positions.copy(), pose_quaternions(est)))


def similarity_fit(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The scale, rotation and translation that best map ``source`` onto ``target`` (Umeyama, least squares).

    Returns:
        ``(scale, rotation (3, 3), translation (3,))`` with ``target ~ scale * rotation @ source + translation``.
    """
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mu_s, target - mu_t
    u, sigma, vt = np.linalg.svd(b.T @ a / len(a))
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ flip @ vt
    scale = float(np.trace(np.diag(sigma) @ flip) / (a ** 2).sum(axis=1).mean())
    return scale, rotation, mu_t - scale * rotation @ mu_s


def replay_config(config: GdmConfig, seed: int) -> GdmConfig:
    """Mode 1 at KITTI's camera height, the map in :data:`FRAME`, tiles one at a time (like a worker keeping up)."""
    return config.replace(
        corridor=dataclasses.replace(config.corridor, mode=1, ground_offset=KITTI_CAMERA_HEIGHT),
        imagine=dataclasses.replace(config.imagine, seed=seed),
        node=dataclasses.replace(config.node, map_frame=FRAME, max_tiles_per_run=1))


def replay(drive: Drive, config: GdmConfig, model: Any, warnings: list[str] | None = None) -> OnlineSession:
    """Feed ``drive`` to a new session in path messages of :data:`MESSAGE_POSES` poses, then finish the drive.

    Args:
        drive: the poses to publish.
        config: see :func:`replay_config`.
        model: the denoiser.
        warnings: receives the session's warnings (a rejected pose, say), when given.

    Raises:
        GdmError: a tile cannot be imagined.
    """
    session = OnlineSession(config, warnings.append if warnings is not None else None)
    for i in range(0, len(drive), MESSAGE_POSES):
        part = slice(i, i + MESSAGE_POSES)
        session.add_poses(drive.stamps[part], drive.positions[part], drive.quaternions[part], FRAME, 'path')
        imagine_due(session, model)
    session.finish()
    imagine_due(session, model)
    return session


def map_points(session: OnlineSession) -> np.ndarray:
    """A copy of the session's whole map (points only)."""
    return np.array(session.snapshot()[0])


@dataclass(frozen=True)
class Reference:
    """The ground-truth maps: the reference and the seed-to-seed figure."""

    points: np.ndarray
    seed_to_seed: float
    seconds: float


def reference(truth: Drive, config: GdmConfig, model: Any, seed_truth: int = 1000,
              seed_other: int = 2000) -> Reference:
    """The map imagined on the ground truth, and its Chamfer distance to one imagined with another seed."""
    t0 = time.perf_counter()
    points = map_points(replay(truth, replay_config(config, seed_truth), model))
    other = map_points(replay(truth, replay_config(config, seed_other), model))
    return Reference(points, chamfer_distance(points, other), time.perf_counter() - t0)


@dataclass(frozen=True)
class DriftResult:
    """One estimate replayed and corrected, against the reference.

    Attributes:
        seed_to_seed: Chamfer distance of two ground-truth imaginings [m].
        uncorrected: Chamfer distance of the estimate's map to the reference [m].
        corrected: Chamfer distance of the map after the correction to the reference [m].
        max_shift: the largest move of a pose by the correction [m].
        moved: tiles moved rigidly by the correction.
        reimagined: tiles imagined again (the correction bent them more than ``correction_bend``).
        replay_seconds: wall time of the replay.
        correction_seconds: wall time from the correction's arrival to the corrected map (re-imagining included).
    """

    seed_to_seed: float
    uncorrected: float
    corrected: float
    max_shift: float
    moved: int
    reimagined: int
    replay_seconds: float
    correction_seconds: float

    def accepted(self, margin: float = 0.2) -> bool:
        """The acceptance rule: the corrected map is within ``margin`` metres of the seed-to-seed figure."""
        return self.corrected <= self.seed_to_seed + margin


def correct(session: OnlineSession, truth: Drive, model: Any) -> tuple[int, int]:
    """Send ``truth`` as one full-history path (a loop closure) and imagine until the map has followed it.

    Returns:
        ``(tiles moved rigidly, tiles imagined again)``.

    Raises:
        GdmError: the session took none of the poses as a correction (nothing would follow), or a tile failed.
    """
    if not session.add_poses(truth.stamps, truth.positions, truth.quaternions, FRAME, 'path'):
        raise GdmError('the ground truth was not taken as a correction of the track')
    moved = reimagined = 0
    while (followed := session.follow_correction()) is not None:
        moved += len(followed.moved)
        reimagined += len(followed.removed)
        imagine_due(session, model)
    return moved, reimagined


def run_estimate(truth: Drive, estimate: Drive, ref: Reference, config: GdmConfig, model: Any,
                 seed_estimate: int = 0) -> tuple[DriftResult, np.ndarray, np.ndarray]:
    """Replay ``estimate``, correct it with ``truth``, and score both maps against ``ref``.

    Returns:
        ``(the result, the uncorrected map, the corrected map)``.

    Raises:
        GdmError: a pose of the estimate was rejected (the replay would not be the estimate), or a tile failed.
    """
    warnings: list[str] = []
    t0 = time.perf_counter()
    session = replay(estimate, replay_config(config, seed_estimate), model, warnings)
    if len(session.track) != len(estimate):
        raise GdmError(f'{len(estimate) - len(session.track)} pose(s) of the estimate were not taken: {warnings}')
    t1 = time.perf_counter()
    uncorrected = map_points(session)
    moved, reimagined = correct(session, truth, model)
    t2 = time.perf_counter()
    corrected = map_points(session)
    shift = float(np.linalg.norm(truth.positions - estimate.positions, axis=1).max())
    result = DriftResult(ref.seed_to_seed, chamfer_distance(ref.points, uncorrected),
                         chamfer_distance(ref.points, corrected), shift, moved, reimagined, t1 - t0, t2 - t1)
    return result, uncorrected, corrected
