"""Write a complete synthetic world in KITTI-360 layout.

For each drive: ``data_poses/<drive>/poses.txt`` and ``cam0_to_world.txt`` (10 Hz frames, frames where the car
stood still left out as in KITTI-360), ``data_3d_raw/<drive>/velodyne_points/data/%010d.bin`` (a scan every
``scan_spacing`` metres of travel) and ``timestamps.txt`` (one line per 10 Hz frame index), and, as gdm_ros
extensions real KITTI-360 does not have, per-point labels (``data_3d_raw/<drive>/velodyne_points/labels``,
uint8, :data:`~gdm_ros.datasets.synth.scene.LABEL_NAMES`) and a pushbroom line scanner
(``data_3d_raw/<drive>/pushbroom_points/data`` + ``labels``: float32 x y z intensity in the Velodyne frame of
the scan frame, standing in for the SICK pushbroom scanner whose sweeps KITTI-360 fuses into its maps; it is
what sees facades and crowns above the Velodyne's +2 degree top beam). The root holds ``calibration/`` and
``gdm_world.yaml`` with the pose frame's ``ground_offset``, the sensor models and every drive's recipe.

Calibration (the real KITTI-360 translations, with exactly aligned axes): cam0 sits 1.575 m ahead of and 0.65 m
below the pose frame, and 0.80 m ahead, 0.30 m left and 0.18 m below the Velodyne; so the Velodyne is 0.473 m
below the pose frame and, mounted 1.73 m above the road, puts the pose frame 2.203 m above it.

Each drive is scanned by its recipe's sensor profile (:mod:`.profiles`) and built from its recipe's street
styles (:mod:`.styles`); ``gdm_world.yaml`` records both per drive, with the style of every stretch.

Generation is resumable: each scan has its own random stream (scene seed, frame) and a scan whose file exists
is not cast again.
"""
from __future__ import annotations

import dataclasses
import fcntl
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from gdm_ros.datasets.kitti360 import (PoseTable, WORLD_FILE, drive_name, write_calibration, write_cam0_to_world,
                                       write_poses_txt, write_timestamps, write_velodyne_bin)
from gdm_ros.datasets.synth.lidar import LidarModel, PushbroomModel, pushbroom_lines, spin_scan
from gdm_ros.datasets.synth.path_shapes import (join_pieces, procedural_drive, real_shape, real_shapes_available)
from gdm_ros.datasets.synth.primitives import LABEL_NAMES
from gdm_ros.datasets.synth.profiles import PROFILES, SensorProfile
from gdm_ros.datasets.synth.scene import SceneParams, build_scene
from gdm_ros.datasets.synth.styles import STYLES, TEST_STYLES, TRAIN_STYLES, VALIDATION_STYLES
from gdm_ros.errors import ConfigError, PathError
from gdm_ros.stage1.paths import arc_length

VELODYNE_HEIGHT = 1.73
_CAM_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # cam0 axes in a z-up x-fwd frame


def _transform(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


T_POSE_CAM0 = _transform(_CAM_AXES, [1.5752681039, 0.0043914093, -0.6500000000])
T_VELO_CAM0 = _transform(_CAM_AXES, [0.8043914418, 0.2993489574, -0.1770225824])
T_POSE_VELO = T_POSE_CAM0 @ np.linalg.inv(T_VELO_CAM0)
GROUND_OFFSET = VELODYNE_HEIGHT - float(T_POSE_VELO[2, 3])


@dataclass(frozen=True)
class DriveRecipe:
    """How one drive is made.

    Attributes:
        drive: drive number (folder ``2013_05_28_drive_%04d_sync``).
        sequence: the drive's name ('00', 'I', 'val3', ...: :data:`SPLITS` says which split it is in).
        pieces: path pieces chained in order: ``('kitti', sequence, start_m, end_m)`` for a real KITTI odometry
            path shape (end None: to its end) or ``('procedural', seed, length_m)``.
        scene_seed: seed of the scene and of the sensor noise.
        scan_spacing: distance driven between scans [m].
        styles: ((style name, weight), ...) of :data:`~gdm_ros.datasets.synth.styles.STYLES`, drawn per
            stretch; empty: the classic street (SceneParams' own fields).
        profile: the sensor profile (key of :data:`~gdm_ros.datasets.synth.profiles.PROFILES`).
    """

    drive: int
    sequence: str
    pieces: tuple
    scene_seed: int
    scan_spacing: float = 2.0
    styles: tuple = ()
    profile: str = 'kitti360'

    def style_names(self) -> tuple[str, ...]:
        """The styles a drive can draw ('classic' without a mix)."""
        return tuple(name for name, _ in self.styles) if self.styles else ('classic',)


def _mix(names: tuple[str, ...]) -> tuple:
    return tuple((name, 1.0) for name in names)


_TRAIN_MIX = _mix(TRAIN_STYLES)
_VAL_MIX = _mix(VALIDATION_STYLES)
_TEST_MIX = _mix(TEST_STYLES)

#: The project's drives. Training "00" (4.4 km on the real shapes of KITTI odometry 00 and 07), test I/II/III
#: (6.4, 4.7 and 1.2 km on the real shapes of 02+05, 08+09 and 06, other scene seeds) and the validation drives
#: "val" and "val2" (0.9 km each on the shapes of KITTI 10 and of 03+04, own scene seeds) are the classic street
#: and the kitti360 profile. The styled drives: "train1"-"train4" (11 km of the training styles, kitti360
#: profile, on procedural shapes and the training shapes 00 and 07), "val3"-"val7" (11 km of the validation
#: styles: 7.5 km seen by the held-out os1_64 profile, 3.6 km by kitti360, on procedural shapes and the unused
#: KITTI 01 and the tail of 05) and test IV ("IV" on os1_64, "IV2" on kitti360: 5 km of the test styles). No
#: test shape (02, 05 to 1333 m, 06, 08, 09) carries a styled drive.
RECIPES: dict[str, DriveRecipe] = {
    '00': DriveRecipe(0, '00', (('kitti', '00', 0.0, None), ('kitti', '07', 0.0, None)), scene_seed=1000),
    'I': DriveRecipe(1, 'I', (('kitti', '02', 0.0, None), ('kitti', '05', 0.0, 1333.0)), scene_seed=2001),
    'II': DriveRecipe(2, 'II', (('kitti', '08', 0.0, None), ('kitti', '09', 0.0, 1477.0)), scene_seed=2002),
    'III': DriveRecipe(3, 'III', (('kitti', '06', 0.0, 1200.0),), scene_seed=2003),
    'val': DriveRecipe(4, 'val', (('kitti', '10', 0.0, None),), scene_seed=2004),
    'val2': DriveRecipe(5, 'val2', (('kitti', '03', 0.0, None), ('kitti', '04', 0.0, None)), scene_seed=2005),
    'train1': DriveRecipe(6, 'train1', (('procedural', 3101, 2500.0),), scene_seed=3001, styles=_TRAIN_MIX),
    'train2': DriveRecipe(7, 'train2', (('kitti', '00', 0.0, None),), scene_seed=3002, styles=_TRAIN_MIX),
    'train3': DriveRecipe(8, 'train3', (('procedural', 3103, 2500.0),), scene_seed=3003, styles=_TRAIN_MIX),
    'train4': DriveRecipe(9, 'train4', (('kitti', '07', 0.0, None), ('procedural', 3104, 1500.0)),
                          scene_seed=3004, styles=_TRAIN_MIX),
    'val3': DriveRecipe(10, 'val3', (('kitti', '01', 0.0, None),), scene_seed=4001, styles=_VAL_MIX,
                        profile='os1_64'),
    'val4': DriveRecipe(11, 'val4', (('procedural', 4102, 2500.0),), scene_seed=4002, styles=_VAL_MIX,
                        profile='os1_64'),
    'val5': DriveRecipe(12, 'val5', (('procedural', 4103, 2500.0),), scene_seed=4003, styles=_VAL_MIX,
                        profile='os1_64'),
    'val6': DriveRecipe(13, 'val6', (('kitti', '05', 1333.0, None), ('procedural', 4104, 1200.0)),
                        scene_seed=4004, styles=_VAL_MIX),
    'val7': DriveRecipe(14, 'val7', (('procedural', 4105, 1500.0),), scene_seed=4005, styles=_VAL_MIX),
    'IV': DriveRecipe(15, 'IV', (('procedural', 5101, 3000.0),), scene_seed=5001, styles=_TEST_MIX,
                      profile='os1_64'),
    'IV2': DriveRecipe(16, 'IV2', (('procedural', 5102, 2000.0),), scene_seed=5002, styles=_TEST_MIX),
}

#: Which drives make which split. Choose models and settings on "validation" (held-out styles and profile) and
#: "validation_classic"; report "test" (Table I) and "test_iv", never choose on them.
SPLITS: dict[str, tuple[str, ...]] = {
    'train': ('00', 'train1', 'train2', 'train3', 'train4'),
    'validation_classic': ('val', 'val2'),
    'validation': ('val3', 'val4', 'val5', 'val6', 'val7'),
    'test': ('I', 'II', 'III'),
    'test_iv': ('IV', 'IV2'),
}


def recipe_scene_params(recipe: DriveRecipe, base: SceneParams | None = None) -> SceneParams:
    """The scene parameters of a recipe: ``base`` (default SceneParams()) with its seed and style mix.

    Raises:
        ConfigError: a style the recipe names is not in STYLES.
    """
    unknown = [name for name, _ in recipe.styles if name not in STYLES]
    if unknown:
        raise ConfigError('styles', f'drive {recipe.sequence}: unknown street styles {unknown} '
                                    f'(known: {", ".join(STYLES)})')
    styles = tuple((STYLES[name], float(w)) for name, w in recipe.styles)
    base = base or SceneParams()
    return dataclasses.replace(base, seed=recipe.scene_seed, styles=styles or base.styles)


def recipe_profile(recipe: DriveRecipe) -> SensorProfile:
    """The sensor profile of a recipe.

    Raises:
        ConfigError: the profile is not in PROFILES.
    """
    if recipe.profile not in PROFILES:
        raise ConfigError('profile', f'drive {recipe.sequence}: unknown sensor profile {recipe.profile!r} '
                                     f'(known: {", ".join(PROFILES)})')
    return PROFILES[recipe.profile]


def recipe_poses(recipe: DriveRecipe, real_dir: str | Path | None = None) -> tuple[np.ndarray, str]:
    """10 Hz pose-frame poses of a recipe, and where their shape came from ('real' or 'procedural ...').

    Real pieces fall back to procedural drives of the same length when the KITTI odometry files are absent.
    """
    have_real = real_shapes_available(real_dir)
    pieces, source = [], 'real'
    for k, piece in enumerate(recipe.pieces):
        kind = piece[0]
        if kind == 'kitti':
            _, seq, start, end = piece
            if have_real:
                pieces.append(real_shape(seq, real_dir, start, end))
                continue
            nominal = {'00': 3724, '01': 2453, '02': 5067, '03': 561, '04': 394, '05': 2206, '06': 1233,
                       '07': 695, '08': 3223, '09': 1705, '10': 920}.get(seq, 1000)
            length = (end if end is not None else nominal) - start
            rng = np.random.default_rng([recipe.scene_seed, k])
            pieces.append(procedural_drive(length, rng, ground_offset=GROUND_OFFSET))
            source = 'procedural (real KITTI odometry poses absent)'
        elif kind == 'procedural':
            _, seed, length = piece
            pieces.append(procedural_drive(length, np.random.default_rng(seed), ground_offset=GROUND_OFFSET))
            if source == 'real' and len(recipe.pieces) == 1:
                source = 'procedural'
        else:
            raise PathError(f'unknown path piece kind {kind!r} (use kitti or procedural)')
    return join_pieces(pieces), source


def _moving_frames(poses: np.ndarray, still: float = 0.01) -> np.ndarray:
    """Frame indices kept in poses.txt: the first, and every frame that moved ``still`` m since the last kept."""
    keep = [0]
    p = poses[:, :3, 3]
    last = p[0]
    for i in range(1, len(p)):
        if np.linalg.norm(p[i] - last) >= still:
            keep.append(i)
            last = p[i]
    return np.array(keep, dtype=np.int64)


def _scan_frames(frames: np.ndarray, s: np.ndarray, spacing: float) -> np.ndarray:
    bins = np.floor(s / spacing).astype(np.int64)
    first = np.concatenate([[True], bins[1:] != bins[:-1]])
    return frames[first]


class _WorldLock:
    def __init__(self, root: Path):
        self.path = root / '.gdm_world.lock'

    def __enter__(self):
        self.fd = os.open(self.path, os.O_CREAT | os.O_RDWR)
        fcntl.flock(self.fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


def _update_world_yaml(root: Path, drive: str, entry: dict, lidar: LidarModel,
                       pushbroom: PushbroomModel | None, profile: str) -> None:
    """Add a drive's entry; the root-level ``lidar`` and ``pushbroom`` are those of the kitti360-profile drives
    (every drive's own sensors are in its entry's ``sensor``)."""
    with _WorldLock(root):
        path = root / WORLD_FILE
        data = yaml.safe_load(path.read_text()) if path.is_file() else {}
        data = data or {}
        data.update({
            'format': 'gdm_world/1',
            'generator': 'gdm_ros.datasets.synth (gdm_synth)',
            'ground_offset': GROUND_OFFSET,
            'ground_offset_doc': 'height of the pose (IMU) frame above the road [m]',
            'velodyne_height': VELODYNE_HEIGHT,
            'labels': list(LABEL_NAMES),
        })
        if profile == 'kitti360' or 'lidar' not in data:
            data['lidar'] = dataclasses.asdict(lidar)
            data['pushbroom'] = dataclasses.asdict(pushbroom) if pushbroom is not None else None
        drives = data.setdefault('drives', {})
        drives[drive] = {**drives.get(drive, {}), **entry}
        data.setdefault('sequences', {})[entry['sequence']] = drive
        tmp = path.with_suffix('.tmp')
        tmp.write_text(yaml.safe_dump(data, sort_keys=False))
        tmp.replace(path)


def _write_atomic(path: Path, writer: Callable[[Path, np.ndarray], None], data: np.ndarray) -> None:
    """``writer(tmp, data)`` then a rename: an interrupted run never leaves a half-written scan behind."""
    tmp = path.with_name(path.name + '.tmp')
    writer(tmp, data)
    tmp.replace(path)


def _write_labels(path: Path, labels: np.ndarray) -> None:
    labels.tofile(str(path))


def _write_layout(root: Path, name: str, frames: np.ndarray, poses: np.ndarray, frames_total: int,
                  pushbroom: bool) -> Path:
    """Calibration, poses, cam0 poses and timestamps of a drive, and its scan folders; returns the Velodyne's."""
    pose_dir = root / 'data_poses' / name
    velo_dir = root / 'data_3d_raw' / name / 'velodyne_points'
    folders = [pose_dir, velo_dir / 'data', velo_dir / 'labels']
    if pushbroom:
        folders += [root / 'data_3d_raw' / name / 'pushbroom_points' / sub for sub in ('data', 'labels')]
    for d in folders:
        d.mkdir(parents=True, exist_ok=True)
    write_calibration(root / 'calibration', T_POSE_CAM0, T_VELO_CAM0)
    table = PoseTable(frames, poses)
    write_poses_txt(pose_dir / 'poses.txt', table)
    write_cam0_to_world(pose_dir / 'cam0_to_world.txt', table.transformed(right=T_POSE_CAM0))
    write_timestamps(velo_dir / 'timestamps.txt', np.arange(frames_total) / 10.0)
    return velo_dir


def write_drive(root: str | Path, recipe: DriveRecipe, *, lidar: LidarModel | None = None,
                pushbroom: PushbroomModel | None | str = 'profile', real_dir: str | Path | None = None,
                scene_params: SceneParams | None = None, max_length: float | None = None,
                progress: bool = False) -> dict:
    """Generate one drive into ``root`` (created if needed).

    Args:
        root: dataset root.
        recipe: the drive recipe.
        lidar, pushbroom: sensor models replacing the recipe profile's (None: the profile's LiDAR; for
            ``pushbroom`` None means spinning LiDAR only and 'profile' the profile's scanner, if any).
        real_dir: folder of the KITTI odometry ground-truth poses (default: ../shared/data/real/...).
        scene_params: overrides the scene parameters (the seed and, when the recipe has one, the style mix are
            always the recipe's).
        max_length: cut the drive after this many metres (tests, previews).
        progress: show a tqdm progress bar.

    Returns:
        The drive's entry in ``gdm_world.yaml`` (length, frames, scans, seconds, ...).

    Raises:
        PathError, DataFormatError: unusable recipe or real shape file.
        ConfigError: unknown style or profile.
    """
    t_start = time.perf_counter()
    profile = recipe_profile(recipe)
    lidar = lidar if lidar is not None else profile.lidar
    pb_model = profile.pushbroom if isinstance(pushbroom, str) else pushbroom
    lever = None  # Velodyne frame -> the spinning sensor where it is mounted higher or lower (same axes)
    if profile.mount_height != VELODYNE_HEIGHT:
        lever = np.eye(4)
        lever[2, 3] = profile.mount_height - VELODYNE_HEIGHT
    root = Path(root)
    name = drive_name(recipe.drive)
    poses10, source = recipe_poses(recipe, real_dir)
    if max_length is not None:
        s_all = arc_length(poses10[:, :3, 3])
        poses10 = poses10[s_all <= max_length]
    frames = _moving_frames(poses10)
    poses = poses10[frames]
    s = arc_length(poses[:, :3, 3])
    params = recipe_scene_params(recipe, scene_params)
    scene = build_scene(poses[:, :3, 3], GROUND_OFFSET, params)
    t_scene = time.perf_counter() - t_start
    velo_dir = _write_layout(root, name, frames, poses, len(poses10), pb_model is not None)
    scan_frames = _scan_frames(frames, s, recipe.scan_spacing)
    row = {int(f): i for i, f in enumerate(frames)}
    dirs = lidar.directions()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(scan_frames), desc=f'{name} scans', unit='scan')
    for k, frame in enumerate(scan_frames):
        out = velo_dir / 'data' / f'{int(frame):010d}.bin'
        if not out.is_file():
            rng = np.random.default_rng([recipe.scene_seed, int(frame)])
            T_wv = poses[row[int(frame)]] @ T_POSE_VELO
            if lever is None:
                pts, lab = spin_scan(scene, T_wv, lidar, rng, dirs)
            else:
                pts, lab = spin_scan(scene, T_wv @ lever, lidar, rng, dirs)
                pts[:, 2] += np.float32(lever[2, 3])
            if pb_model is not None:
                s0 = s[row[int(frame)]]
                s1 = s[row[int(scan_frames[k + 1])]] if k + 1 < len(scan_frames) else s0 + recipe.scan_spacing
                lines = _line_poses(poses, s, np.arange(s0, s1, 1.0 / pb_model.lines_per_meter))
                bp, bl = pushbroom_lines(scene, lines @ T_POSE_VELO, np.linalg.inv(T_wv), pb_model, rng)
                pb_dir = root / 'data_3d_raw' / name / 'pushbroom_points'
                _write_atomic(pb_dir / 'labels' / f'{int(frame):010d}.bin', _write_labels, bl)
                _write_atomic(pb_dir / 'data' / f'{int(frame):010d}.bin', write_velodyne_bin, bp)
            _write_atomic(velo_dir / 'labels' / f'{int(frame):010d}.bin', _write_labels, lab)
            _write_atomic(out, write_velodyne_bin, pts)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t_start
    entry = {
        'sequence': recipe.sequence,
        'pieces': [list(p) for p in recipe.pieces],
        'scene_seed': recipe.scene_seed,
        'scan_spacing': recipe.scan_spacing,
        'styles': [list(st) for st in recipe.styles] or [['classic', 1.0]],
        'sensor': {'profile': profile.name, 'mount_height': profile.mount_height, 'lidar': dataclasses.asdict(lidar),
                   'pushbroom': dataclasses.asdict(pb_model) if pb_model is not None else None},
        'stretches': scene.stretch_table(),
        'path_source': source,
        'length_m': float(s[-1]),
        'frames': int(len(frames)),
        'scans': int(len(scan_frames)),
        'max_length': max_length,
        'objects': scene.counts(),
        'seconds_scene': round(t_scene, 2),
        'seconds_total': round(seconds, 2),
    }
    _update_world_yaml(root, name, entry, lidar, pb_model, profile.name)
    return entry


def _line_poses(poses: np.ndarray, s: np.ndarray, s_lines: np.ndarray) -> np.ndarray:
    """Poses at arc lengths ``s_lines``: positions interpolated, rotation of the pose before."""
    i = np.clip(np.searchsorted(s, s_lines, side='right') - 1, 0, len(s) - 2)
    span = np.maximum(s[i + 1] - s[i], 1e-9)
    a = np.clip((s_lines - s[i]) / span, 0.0, 1.0)
    out = poses[i].copy()
    out[:, :3, 3] = poses[i, :3, 3] * (1 - a)[:, None] + poses[i + 1, :3, 3] * a[:, None]
    return out
