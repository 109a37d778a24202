"""Drive trajectories for synthetic worlds: real KITTI odometry path shapes and procedural drives.

Every function returns poses of the pose frame (x forward, y left, z up) in a z-up world, one a frame at
``rate`` Hz, as an (N, 4, 4) float64 array. A car that stands still repeats its pose; the world writer drops
those frames as KITTI-360 does.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gdm_ros.datasets.kitti_odometry import kitti_odometry_to_z_up, read_kitti_odometry
from gdm_ros.errors import PathError
from gdm_ros.stage1.paths import arc_length

#: Where the real KITTI odometry ground truth lives relative to the repository (see shared/data/real/SOURCES.md).
DEFAULT_REAL_DIR = Path(__file__).resolve().parents[4] / 'shared' / 'data' / 'real' / 'kitti_odometry_gt_poses'


def real_shape(sequence: str, real_dir: str | Path | None = None, start_m: float = 0.0,
               end_m: float | None = None) -> np.ndarray:
    """Poses of a KITTI odometry ground-truth sequence (10 Hz), z-up, cut to ``[start_m, end_m]`` of arc length.

    The poses keep their real pitch, roll, speed and stops; the first kept pose is moved to the origin.

    Raises:
        DataFormatError: the sequence file is missing or malformed.
        PathError: the cut holds fewer than two poses.
    """
    folder = Path(real_dir) if real_dir is not None else DEFAULT_REAL_DIR
    table = kitti_odometry_to_z_up(read_kitti_odometry(folder / f'{sequence}.txt'))
    poses = table.poses
    s = arc_length(poses[:, :3, 3])
    end = s[-1] if end_m is None else end_m
    keep = (s >= start_m) & (s <= end)
    if keep.sum() < 2:
        raise PathError(f'KITTI sequence {sequence} has no poses between {start_m} and {end} m '
                        f'(it is {s[-1]:.0f} m long)')
    poses = poses[keep].copy()
    first = poses[0, :3, 3].copy()
    poses[:, :3, 3] -= first
    return poses


def real_shapes_available(real_dir: str | Path | None = None) -> bool:
    """Whether the KITTI odometry ground-truth files are present."""
    folder = Path(real_dir) if real_dir is not None else DEFAULT_REAL_DIR
    return (folder / '00.txt').is_file()


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.eye(4)
    R[:2, :2] = [[c, -s], [s, c]]
    return R


def join_pieces(pieces: list[np.ndarray]) -> np.ndarray:
    """Chain pose sequences: each piece is turned about z and shifted so that it starts where and in the
    direction the previous one ended (planar join: pitch and roll are kept as they are)."""
    if not pieces:
        raise PathError('no path pieces to join')
    out = [np.asarray(pieces[0], dtype=np.float64)]
    for piece in pieces[1:]:
        piece = np.asarray(piece, dtype=np.float64)
        last, first = out[-1][-1], piece[0]
        M = _rot_z(_yaw(last) - _yaw(first))
        M[:3, 3] = last[:3, 3] - M[:3, :3] @ first[:3, 3]
        out.append((M @ piece)[1:])
    return np.concatenate(out, axis=0)


def procedural_drive(length: float, rng: np.random.Generator, *, ground_offset: float = 0.0,
                     rate: float = 10.0, stops: bool = True) -> np.ndarray:
    """A procedural drive of about ``length`` metres.

    The centreline chains straights (40-200 m), gentle curves (radius 40-300 m), junction turns (radius 8-14 m,
    +-90 degrees) and occasional block loops (four turns around a block back over its own track, then on along
    the first street, as real drives revisit streets); grades up to 6 %. Speed: 8-13 m/s cruise, at most 2.5 m/s^2
    lateral and 1.5 m/s^2 longitudinal acceleration; the car stops for 2-8 s before some junction turns.

    Args:
        length: path length [m].
        rng: random generator (the drive is a pure function of its state).
        ground_offset: height of the pose frame above the road; the road starts at z = 0.
        rate: pose rate [Hz].
        stops: whether to stand still before some junction turns.

    Returns:
        (N, 4, 4) poses at ``rate`` Hz.

    Raises:
        PathError: ``length`` is not positive.
    """
    if not length > 0:
        raise PathError(f'a procedural drive needs a positive length, got {length}')
    ds = 0.1
    curv: list[np.ndarray] = []
    stop_at: list[float] = []
    total = 0.0
    while total < length:
        kind = rng.choice(['straight', 'curve', 'turn', 'loop'], p=[0.4, 0.3, 0.22, 0.08])
        if kind == 'straight':
            parts = [(rng.uniform(40, 200), 0.0)]
        elif kind == 'curve':
            radius = rng.uniform(40, 300)
            angle = rng.uniform(0.2, 1.2)
            parts = [(radius * angle, rng.choice([-1, 1]) / radius)]
        elif kind == 'turn':
            radius = rng.uniform(8, 14)
            parts = [(radius * np.pi / 2, rng.choice([-1, 1]) / radius)]
            if stops and rng.random() < 0.4:
                stop_at.append(total)
        else:
            side = rng.choice([-1, 1])
            block = rng.uniform(60, 140)
            radius = rng.uniform(8, 12)
            first = rng.uniform(60, 140)
            parts = []
            for k in range(4):
                parts += [(first if k % 2 == 0 else block, 0.0), (radius * np.pi / 2, side / radius)]
            parts.append((first + 40.0, 0.0))
        for piece_len, curvature in parts:
            n = max(1, int(round(piece_len / ds)))
            curv.append(np.full(n, curvature))
            total += n * ds
    kappa = np.concatenate(curv)
    s = np.arange(len(kappa) + 1) * ds
    heading = np.concatenate([[0.0], np.cumsum(kappa * ds)])
    xy = np.zeros((len(s), 2))
    xy[1:, 0] = np.cumsum(np.cos(heading[:-1]) * ds)
    xy[1:, 1] = np.cumsum(np.sin(heading[:-1]) * ds)
    grade = _smooth_random(s, rng, 0.06, (100.0, 300.0))
    z = np.concatenate([[0.0], np.cumsum(grade[:-1] * ds)])
    keep = s <= length
    s, xy, z, heading, grade = s[keep], xy[keep], z[keep], heading[keep], grade[keep]
    kappa = np.concatenate([kappa, [0.0]])[keep]
    v = _speed_profile(s, kappa, rng, stop_at)
    t, s_t = _time_samples(s, v, rate, stop_at, rng)
    x = np.interp(s_t, s, xy[:, 0])
    y = np.interp(s_t, s, xy[:, 1])
    zz = np.interp(s_t, s, z) + ground_offset
    yaw = np.interp(s_t, s, heading)
    pitch = -np.arctan(np.interp(s_t, s, grade))
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    # R = Rz(yaw) @ Ry(pitch): a climbing car points its x axis up.
    poses[:, 0, :3] = np.stack([cy * cp, -sy, cy * sp], axis=1)
    poses[:, 1, :3] = np.stack([sy * cp, cy, sy * sp], axis=1)
    poses[:, 2, :3] = np.stack([-sp, np.zeros_like(sp), cp], axis=1)
    poses[:, :3, 3] = np.stack([x, y, zz], axis=1)
    return poses


def _smooth_random(s: np.ndarray, rng: np.random.Generator, amplitude: float,
                   piece: tuple[float, float]) -> np.ndarray:
    """Piecewise-constant random values in [-amplitude, amplitude], smoothed over 30 m."""
    knots = [0.0]
    while knots[-1] < s[-1]:
        knots.append(knots[-1] + rng.uniform(*piece))
    values = rng.uniform(-amplitude, amplitude, len(knots))
    raw = values[np.searchsorted(knots, s, side='right') - 1]
    ds = s[1] - s[0] if len(s) > 1 else 1.0
    width = max(1, int(30.0 / ds))
    kernel = np.ones(width) / width
    padded = np.concatenate([np.full(width, raw[0]), raw, np.full(width, raw[-1])])
    return np.convolve(padded, kernel, mode='same')[width:-width]


def _speed_profile(s: np.ndarray, kappa: np.ndarray, rng: np.random.Generator,
                   stop_at: list[float]) -> np.ndarray:
    cruise = rng.uniform(8.0, 13.0)
    v = np.minimum(cruise, np.sqrt(2.5 / np.maximum(np.abs(kappa), 1e-6)))
    for stop in stop_at:
        v[np.abs(s - stop) < 0.05] = 0.0
    ds = np.diff(s)
    acc = 1.5
    for i in range(1, len(v)):  # forward: accelerate at most acc
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * acc * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):  # backward: brake at most acc
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * acc * ds[i]))
    return np.maximum(v, 0.3)


def _time_samples(s: np.ndarray, v: np.ndarray, rate: float, stop_at: list[float],
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Frame times and the arc length reached at each, with dwell times at the stops."""
    dt = np.concatenate([[0.0], np.diff(s) / (0.5 * (v[1:] + v[:-1]))])
    time = np.cumsum(dt)
    for stop in sorted(stop_at):
        time[s > stop] += rng.uniform(2.0, 8.0)
    # A strictly increasing time axis: the dwell is a jump, so insert the stop point twice.
    frames_t = np.arange(0.0, time[-1], 1.0 / rate)
    s_t = np.interp(frames_t, time, s)
    for stop in stop_at:
        i = np.searchsorted(s, stop)
        if 0 < i < len(s):
            t_arrive = time[i - 1] + (stop - s[i - 1]) / max(v[i - 1], 0.3)
            t_leave = time[i]
            s_t[(frames_t >= t_arrive) & (frames_t <= t_leave)] = stop
    return frames_t, s_t

