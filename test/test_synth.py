"""Synthetic street worlds: drives, scene, ray casting, the KITTI-360 layout writer, statistics, pictures."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from gdm_ros.datasets.kitti360 import Kitti360Drive, read_cam0_to_world
from gdm_ros.datasets.synth.lidar import LidarModel, PushbroomModel, cast
from gdm_ros.datasets.synth.path_shapes import join_pieces, procedural_drive, real_shape
from gdm_ros.datasets.synth.primitives import BUILDING, TRUNK, Primitives
from gdm_ros.datasets.synth.scene import SceneParams, build_scene
from gdm_ros.datasets.synth.stats import map_statistics
from gdm_ros.datasets.synth.world import GROUND_OFFSET, T_POSE_CAM0, DriveRecipe, write_drive
from gdm_ros.errors import PathError
from gdm_ros.stage1.paths import arc_length

SMALL_LIDAR = LidarModel(beams=24, azimuth_step_deg=1.5)
SMALL_PUSHBROOM = PushbroomModel(angle_step_deg=3.0, lines_per_meter=1.0)
RECIPE = DriveRecipe(5, 'test', (('procedural', 11, 70.0),), scene_seed=7, scan_spacing=2.0)


# Writing this world (ray-cast scans) takes seconds: the tests that use it are marked slow.
@pytest.fixture(scope='module')
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp('world')
    entry = write_drive(root, RECIPE, lidar=SMALL_LIDAR, pushbroom=SMALL_PUSHBROOM)
    return root, entry


def test_procedural_drive_is_rigid_and_long_enough():
    poses = procedural_drive(400.0, np.random.default_rng(2), ground_offset=2.0)
    length = arc_length(poses[:, :3, 3])[-1]
    assert 390.0 < length <= 400.5
    R = poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum('nji,njk->nik', R, R), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-9)
    # the pose x axis points along the motion
    step = np.diff(poses[:, :3, 3], axis=0)
    moving = np.linalg.norm(step, axis=1) > 0.2
    cos = np.einsum('ij,ij->i', step[moving], R[:-1][moving, :, 0]) / np.linalg.norm(step[moving], axis=1)
    assert np.median(cos) > 0.99
    with pytest.raises(PathError):
        procedural_drive(0.0, np.random.default_rng(0))


def test_join_pieces_continues_position_and_heading():
    a = procedural_drive(100.0, np.random.default_rng(1), stops=False)
    b = procedural_drive(100.0, np.random.default_rng(2), stops=False)
    joined = join_pieces([a, b])
    assert len(joined) == len(a) + len(b) - 1
    steps = np.linalg.norm(np.diff(joined[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 2.0  # no jump at the join (at most one 10 Hz step at cruise speed)


def test_real_shape_in_pose_frame_convention(real_data):
    poses = real_shape('04', real_data / 'kitti_odometry_gt_poses')
    assert arc_length(poses[:, :3, 3])[-1] == pytest.approx(394.0, abs=2.0)
    np.testing.assert_allclose(poses[0, :3, 3], 0.0)
    # sequence 04 drives straight ahead: x forward, z up
    assert poses[-1, 0, 3] > 350.0 and abs(poses[-1, 2, 3]) < 15.0


@pytest.mark.slow
def test_scene_keeps_roads_free():
    poses = procedural_drive(300.0, np.random.default_rng(4), ground_offset=GROUND_OFFSET)
    scene = build_scene(poses[:, :3, 3], GROUND_OFFSET, SceneParams(seed=3))
    counts = scene.counts()
    assert counts.get('building', 0) > 0 and counts.get('vegetation', 0) > 0
    boxes = scene.boxes
    for i in np.flatnonzero(boxes.label == BUILDING):
        c, s, yaw = boxes.center[i], boxes.size[i], boxes.yaw[i]
        corners = np.array([[sx * s[0], sy * s[1]] for sx in (-1, 1) for sy in (-1, 1)])
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        assert not scene.stations.inside(corners @ R.T + c[:2], sidewalk=True).any()
    # same seed, same scene
    again = build_scene(poses[:, :3, 3], GROUND_OFFSET, SceneParams(seed=3))
    np.testing.assert_array_equal(again.boxes.center, boxes.center)


@pytest.mark.slow
def test_street_trees_shade_the_sidewalk_and_facades_line_the_street():
    """What makes a synthetic street as tall as a real one: crowns over the sidewalk above car height, and a
    facade seen from at least seven in ten metres of an urban street (at 4 m height, nothing else in the way;
    junctions, side streets and the last metres of a segment leave the rest open)."""
    poses = procedural_drive(400.0, np.random.default_rng(4), ground_offset=GROUND_OFFSET)
    params = SceneParams(seed=3, side_weights={'urban': 1.0})
    scene = build_scene(poses[:, :3, 3], GROUND_OFFSET, params)
    crowns = scene.ellipsoids
    st = scene.stations
    # every crown stands on a trunk; at the curb its radius reaches back over the sidewalk and out over the lane
    edge_distance = np.array([abs(float((c[:2] - st.xy[i]) @ st.normal[i])) - st.width[i].max()
                              for c, i in zip(crowns.center, st.tree.query(crowns.center[:, :2])[1])])
    assert (scene.cylinders.label == TRUNK).sum() == len(crowns) > 40
    assert np.median(edge_distance) < np.median(crowns.size[:, 0])
    ground = scene.ground.height(crowns.center[:, :2])
    assert np.percentile(crowns.zlo - ground, 10) > 2.0  # clear of parked cars and people
    assert np.median(crowns.zhi - ground) > 8.0
    facades = Primitives(*(getattr(scene.boxes, k)[scene.boxes.label == BUILDING]
                           for k in ('center', 'size', 'yaw', 'label', 'porous', 'soft')), kind='box')
    empty = Primitives(*(getattr(crowns, k)[:0] for k in ('center', 'size', 'yaw', 'label', 'porous', 'soft')),
                       kind='ell')
    only = dataclasses.replace(scene, boxes=facades, ellipsoids=empty,
                               cylinders=dataclasses.replace(empty, kind='cyl'))
    hits = []
    for i in np.flatnonzero(np.abs(scene.driven_s - 200.0) < 150.0)[::3]:  # driven stations come first
        for sign in (1.0, -1.0):
            origin = np.array([*st.xy[i], st.z[i] + 4.0])
            t, lab = cast(only, origin, np.array([[*(sign * st.normal[i]), 0.0]]), 40.0)
            hits.append(lab[0] == BUILDING and t[0] < 30.0)
    assert np.mean(hits) > 0.7


@pytest.mark.slow
def test_ray_hits_a_box_at_the_right_range():
    poses = procedural_drive(120.0, np.random.default_rng(5), ground_offset=GROUND_OFFSET)
    scene = build_scene(poses[:, :3, 3], GROUND_OFFSET, SceneParams(seed=1))
    i = int(np.flatnonzero(scene.boxes.label == BUILDING)[0])
    box = scene.boxes
    c, s, yaw = box.center[i], box.size[i], box.yaw[i]
    none = Primitives(*(getattr(box, k)[:0] for k in ('center', 'size', 'yaw', 'label', 'porous', 'soft')), kind='ell')
    one = Primitives(*(getattr(box, k)[i:i + 1] for k in ('center', 'size', 'yaw', 'label', 'porous', 'soft')))
    scene = dataclasses.replace(scene, boxes=one, ellipsoids=none, cylinders=dataclasses.replace(none, kind='cyl'))
    # a level ray from 30 m in front of the box's face, along the box's local -y axis onto the face
    n = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    ground = scene.ground.height(c[None, :2])[0]
    origin = c + n * (s[1] + 30.0)
    origin[2] = ground + 3.0
    t, lab = cast(scene, origin, -n[None], 80.0)
    if lab[0] == BUILDING:
        assert t[0] == pytest.approx(30.0, abs=1e-6)
    else:  # the ground rises in front of the face: it is nearer
        assert t[0] < 30.0


@pytest.mark.slow
def test_world_layout_and_reader(world):
    root, entry = world
    drive = Kitti360Drive(root, RECIPE.drive)
    assert drive.ground_offset == pytest.approx(GROUND_OFFSET)
    assert GROUND_OFFSET == pytest.approx(1.73 + 0.4730, abs=1e-3)
    data = yaml.safe_load((root / 'gdm_world.yaml').read_text())
    assert data['drives'][drive.name]['scene_seed'] == 7 and data['sequences']['test'] == drive.name
    frames = drive.frames_with_scans
    assert len(frames) == entry['scans'] and len(frames) >= 30
    # poses and cam0_to_world agree through the calibration
    cam = read_cam0_to_world(root / 'data_poses' / drive.name / 'cam0_to_world.txt')
    np.testing.assert_allclose(cam.poses, drive.poses.poses @ T_POSE_CAM0, atol=1e-9)
    assert drive.timestamps is not None and np.all(np.diff(drive.timestamps) > 0)
    # the Velodyne stands 1.73 m above the road: returns straight below the sensor are ~1.73 m down
    scan = drive.scan(frames[5])
    labels = drive.labels(frames[5])
    assert labels is not None and len(labels) == len(scan)
    r = np.linalg.norm(scan[:, :2], axis=1)
    below = (r < 6.0) & (labels == 0)
    assert below.sum() > 20
    assert np.median(scan[below, 2]) == pytest.approx(-1.73, abs=0.12)
    assert np.linalg.norm(scan[:, :3], axis=1).max() <= 80.0 + 0.1
    assert drive.has_pushbroom and len(drive.pushbroom(frames[5])) > 0


@pytest.mark.slow
def test_overlapping_scans_agree_on_the_ground(world):
    root, _ = world
    drive = Kitti360Drive(root, RECIPE.drive)
    frames = drive.frames_with_scans
    diffs = []
    for a, b in ((frames[10], frames[12]), (frames[20], frames[21])):
        cells = []
        for f in (a, b):
            pts = drive.scan_world(f)
            lab = drive.labels(f)
            pts = pts[lab <= 1]  # road and sidewalk
            key = np.floor(pts[:, :2] / 0.5).astype(np.int64)
            d = {}
            for k, z in zip(map(tuple, key), pts[:, 2]):
                d.setdefault(k, []).append(z)
            cells.append({k: np.median(v) for k, v in d.items()})
        common = set(cells[0]) & set(cells[1])
        assert len(common) > 50
        diffs += [abs(cells[0][k] - cells[1][k]) for k in common]
    assert np.median(diffs) < 0.05


@pytest.mark.slow
def test_generation_is_resumable_and_deterministic(tmp_path):
    entry = write_drive(tmp_path, RECIPE, lidar=SMALL_LIDAR, pushbroom=SMALL_PUSHBROOM, max_length=20.0)
    drive = Kitti360Drive(tmp_path, RECIPE.drive)
    assert entry['scans'] == len(drive.frames_with_scans)
    kept, redone = drive.scan_path(drive.frames_with_scans[2]), drive.scan_path(drive.frames_with_scans[3])
    mtime, before = kept.stat().st_mtime_ns, redone.read_bytes()
    redone.unlink()
    write_drive(tmp_path, RECIPE, lidar=SMALL_LIDAR, pushbroom=SMALL_PUSHBROOM, max_length=20.0)
    assert kept.stat().st_mtime_ns == mtime  # kept, not cast again
    assert redone.read_bytes() == before     # each scan has its own seeded random stream


@pytest.mark.slow
def test_statistics_and_picture(world, tmp_path):
    from gdm_ros.datasets.synth.plots import top_view

    root, _ = world
    drive = Kitti360Drive(root, RECIPE.drive)
    frames = drive.frames_with_scans[::4]
    pts = np.concatenate([drive.scan_world(f) for f in frames])
    labels = np.concatenate([drive.labels(f) for f in frames])
    stats = map_statistics(pts, drive.poses.positions, drive.ground_offset, labels)
    assert stats['points'] == len(pts)
    assert sum(stats['label_groups'].values()) == pytest.approx(1.0, abs=0.01)
    assert sum(stats['height_histogram'].values()) == pytest.approx(1.0, abs=0.01)
    assert 0.0 < stats['share_within_0.5m'] < 1.0
    png = top_view(tmp_path / 'scan.png', pts, drive.poses.positions, drive.ground_offset, title='test')
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
