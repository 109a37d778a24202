"""Real drift (issue 15, item 6) on a cut of KITTI 00: a SLAM estimate replayed online, corrected by the truth.

Each real estimate (ORB-SLAM, S-PTAM) is fed to the ROS-free online core as the robot's path, then the ground
truth arrives at the same stamps as a full-history path (a loop closure). The acceptance rule of the issue: the
corrected map lies as close to the map imagined on the ground truth as two imaginings of the ground truth with
different seeds lie to each other (Chamfer distance within 0.2 m), while the uncorrected map is metres off. The
whole drive, both estimates, is ``benchmarks/drift/bench_drift.py``; the replay itself is
``gdm_ros/evaluation/drift.py`` (shared with benchmarks/drift/bench_drift.py). Skipped when ``../shared`` is absent.

The cut: the first :data:`CUT` frames (519 m of the 3.72 km drive), where the estimates drift up to 10 m from the
ground truth (mostly in height: a slow pitch error). Measured (main at d766f3a): seed to seed 0.57 m,
uncorrected 2.1 m (ORB-SLAM) and 2.2 m (S-PTAM), corrected 0.60 m for both; about 40 s of CPU for the
whole file (the reference pair 18 s, each estimate 8-10 s), with torch on one thread.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gdm_ros.errors import DataFormatError
from gdm_ros.evaluation import drift as dr

REPO = Path(__file__).resolve().parents[1]
CUT = slice(0, 750)
#: the issue's acceptance margin over the seed-to-seed figure [m]
MARGIN = 0.2
#: "metres off": the uncorrected map is at least this much farther from the reference than seed to seed [m]
METRES_OFF = 1.0


DATA = REPO.parent / dr.DATA


@pytest.fixture(scope='module')
def drives() -> dict:
    """Estimate name -> (ground truth, estimate), the whole drive."""
    if not DATA.is_dir():
        pytest.skip(f'{DATA} is absent (../shared)')
    return {name: dr.load_drive(DATA, name) for name in dr.ESTIMATES}


@pytest.fixture(scope='module')
def model():
    from gdm_ros.training.checkpoints import load_checkpoint

    # one thread, as the node's model_threads: two OpenMP threads on a loaded 2-core machine run ten times slower
    return load_checkpoint(None, num_threads=1)


@pytest.fixture(scope='module')
def reference(drives, model):
    truth, _ = drives['ORB-SLAM']
    return dr.reference(truth.cut(CUT), model.config, model.model)


def test_estimates_share_the_ground_truths_frames_and_stamps(drives):
    for truth, est in drives.values():
        assert len(truth) == len(est) == 4541
        np.testing.assert_array_equal(truth.stamps, est.stamps)
        assert np.all(np.diff(truth.stamps) > 0)
        np.testing.assert_allclose(est.positions[0], truth.positions[0], atol=dr.SAME_START)
        np.testing.assert_allclose(np.linalg.norm(est.quaternions, axis=1), 1.0, atol=1e-9)
        # metric estimates: the best similarity keeps the scale (a monocular one would not)
        scale, _, _ = dr.similarity_fit(est.positions, truth.positions)
        assert abs(scale - 1.0) < 0.01
        # and they drift: metres from the ground truth somewhere in the cut
        assert np.linalg.norm(est.positions[CUT] - truth.positions[CUT], axis=1).max() > 3.0


def test_similarity_fit_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(50, 3)) * 10.0
    angle = 0.7
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0, 0, 1.0]])
    scale, rot, shift = dr.similarity_fit(source, 1.3 * source @ rotation.T + [1.0, -2.0, 3.0])
    assert scale == pytest.approx(1.3)
    np.testing.assert_allclose(rot, rotation, atol=1e-9)
    np.testing.assert_allclose(shift, [1.0, -2.0, 3.0], atol=1e-9)


def _write_poses(path: Path, positions: np.ndarray) -> None:
    rows = [[1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z] for x, y, z in positions]
    path.write_text(''.join(' '.join(f'{v:.9f}' for v in row) + '\n' for row in rows))


def _write_drive(folder: Path, truth: np.ndarray, estimate: np.ndarray, times: np.ndarray) -> None:
    _write_poses(folder / dr.TRUTH, truth)
    _write_poses(folder / dr.ESTIMATES['ORB-SLAM'], estimate)
    (folder / dr.TIMES).write_text(''.join(f'{t:.6e}\n' for t in times))


def test_files_that_do_not_match_one_to_one_are_refused(tmp_path):
    straight = np.stack([np.zeros(5), np.zeros(5), np.arange(5.0)], axis=1)  # camera frame: z forward
    _write_drive(tmp_path, straight, straight[:4], 0.1 * np.arange(5))
    with pytest.raises(DataFormatError, match='one to one'):
        dr.load_drive(tmp_path, 'ORB-SLAM')
    _write_drive(tmp_path, straight, straight + [1.0, 0.0, 0.0], 0.1 * np.arange(5))
    with pytest.raises(DataFormatError, match='another world frame'):
        dr.load_drive(tmp_path, 'ORB-SLAM')
    _write_drive(tmp_path, straight, straight, [0.0, 0.1, 0.1, 0.2, 0.3])
    with pytest.raises(DataFormatError, match='not later'):
        dr.load_drive(tmp_path, 'ORB-SLAM')
    _write_drive(tmp_path, straight, straight, 0.1 * np.arange(5))
    truth, est = dr.load_drive(tmp_path, 'ORB-SLAM')
    np.testing.assert_allclose(truth.positions[:, 0], np.arange(5.0), atol=1e-9)  # z forward -> x forward
    assert truth.stamps.tolist() == [0, 100_000_000, 200_000_000, 300_000_000, 400_000_000]
    np.testing.assert_allclose(est.quaternions, np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)), atol=1e-12)  # x y z w


@pytest.mark.parametrize('estimate', list(dr.ESTIMATES))
@pytest.mark.slow
def test_the_corrected_map_matches_the_ground_truth_map(estimate, drives, model, reference):
    truth, est = drives[estimate]
    result, uncorrected, corrected = dr.run_estimate(truth.cut(CUT), est.cut(CUT), reference, model.config,
                                                     model.model)
    assert result.uncorrected > result.seed_to_seed + METRES_OFF, result
    assert result.corrected <= result.seed_to_seed + MARGIN, result
    assert result.moved > 0, result  # the map followed the correction (rigid moves, not only re-imagining)
    assert np.isfinite(corrected).all() and len(corrected) > 0.9 * len(uncorrected)
