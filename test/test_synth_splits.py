"""Street styles, sensor profiles and the splits of the synthetic world: the classic drives stay as they were,
held-out styles and profiles never reach training, a recipe is a pure function of itself."""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from gdm_ros.datasets.kitti360 import Kitti360Drive, drive_name
from gdm_ros.datasets.synth.path_shapes import procedural_drive
from gdm_ros.datasets.synth.placer import SIDE_TYPES
from gdm_ros.datasets.synth.primitives import BUILDING, VEGETATION
from gdm_ros.datasets.synth.profiles import PROFILES, TRAIN_PROFILE
from gdm_ros.datasets.synth.scene import SceneParams, build_scene
from gdm_ros.datasets.synth.styles import STYLES, TEST_STYLES, TRAIN_STYLES, VALIDATION_STYLES
from gdm_ros.datasets.synth.world import GROUND_OFFSET, RECIPES, SPLITS, recipe_poses, write_drive
from gdm_ros.stage1.paths import arc_length

#: sha256 over the sorted "path sha256" lines of calibration/, data_poses/<drive>/ and data_3d_raw/<drive>/ of
#: each classic drive written with --max-length 100, recorded with the code before styles and profiles existed
#: (on this project's machines: another numpy or libm may round the ray casts differently).
CLASSIC_CHECKSUMS = {
    '00': 'b74d8eafbb1d375adf4cccbeb70c881bba801c51e4302a1d4f1e4a475a7ea4f4',
    'I': 'a00e7ee6d6122d355062b67b61a818ca376b7bb31345f078bdb8b427ff731d54',
    'II': 'a04da14bae4c8de93c1476aa91b53d1edb801bc4590823d7112c1ac3cf1ade36',
    'III': 'ffb19c607676566b9c53b40c3cb3750150ca72f68e66341ceda7023ac9285e37',
    'val': '2fe833ab1a14464a07aa38a9372bf53ac86c6f72056b316f6ee4fee7b919cfd1',
    'val2': '9141c1eee3c472703364a7c94aefd383102c8dfc7e4e6dac5081705f41c77c5f',
}


def drive_checksum(root: Path, name: str) -> str:
    """The checksum of one drive's files (gdm_world.yaml left out: it holds timings)."""
    digest = hashlib.sha256()
    for top in (root / 'calibration', root / 'data_poses' / name, root / 'data_3d_raw' / name):
        for path in sorted(top.rglob('*')):
            if path.is_file():
                line = f'{path.relative_to(root).as_posix()} {hashlib.sha256(path.read_bytes()).hexdigest()}\n'
                digest.update(line.encode())
    return digest.hexdigest()


def test_classic_recipes_are_untouched():
    for seq in CLASSIC_CHECKSUMS:
        recipe = RECIPES[seq]
        assert recipe.styles == () and recipe.profile == 'kitti360' and recipe.scan_spacing == 2.0
    assert [RECIPES[s].scene_seed for s in CLASSIC_CHECKSUMS] == [1000, 2001, 2002, 2003, 2004, 2005]
    assert [RECIPES[s].drive for s in CLASSIC_CHECKSUMS] == [0, 1, 2, 3, 4, 5]


@pytest.mark.slow
@pytest.mark.parametrize('seq', list(CLASSIC_CHECKSUMS))
def test_classic_drives_are_bit_identical(seq, tmp_path, real_data):
    """The first 100 m of every classic drive gives the files it gave before street styles existed."""
    write_drive(tmp_path, RECIPES[seq], real_dir=real_data / 'kitti_odometry_gt_poses', max_length=100.0)
    assert drive_checksum(tmp_path, drive_name(RECIPES[seq].drive)) == CLASSIC_CHECKSUMS[seq]


def test_no_held_out_style_or_profile_reaches_training():
    train = [RECIPES[s] for s in SPLITS['train']]
    for recipe in train:
        assert set(recipe.style_names()) <= set(TRAIN_STYLES), recipe.sequence
        assert recipe.profile == TRAIN_PROFILE, recipe.sequence
    assert not set(VALIDATION_STYLES) & set(TRAIN_STYLES)
    assert not set(TEST_STYLES) & (set(TRAIN_STYLES) | set(VALIDATION_STYLES))
    for split in ('validation', 'test_iv'):
        held = VALIDATION_STYLES if split == 'validation' else TEST_STYLES
        for seq in SPLITS[split]:
            assert set(RECIPES[seq].style_names()) <= set(held), seq
        assert any(RECIPES[s].profile != TRAIN_PROFILE for s in SPLITS[split])
    # every drive in exactly one split; drives and scene seeds unique; names resolve
    members = [s for seqs in SPLITS.values() for s in seqs]
    assert sorted(members) == sorted(RECIPES)
    assert len({r.drive for r in RECIPES.values()}) == len(RECIPES)
    assert len({r.scene_seed for r in RECIPES.values()}) == len(RECIPES)
    assert all(r.profile in PROFILES and set(r.style_names()) <= set(STYLES) for r in RECIPES.values())
    # no styled drive rides on a test sequence's path shape
    test_shapes = {('02', 0.0), ('08', 0.0), ('09', 0.0), ('06', 0.0), ('05', 0.0)}
    for seq in members:
        if seq not in CLASSIC_CHECKSUMS:
            assert not {(p[1], p[2]) for p in RECIPES[seq].pieces if p[0] == 'kitti'} & test_shapes, seq


def test_validation_is_large_enough(real_data):
    real = real_data / 'kitti_odometry_gt_poses'
    length = sum(arc_length(recipe_poses(RECIPES[s], real)[0][:, :3, 3])[-1] for s in SPLITS['validation'])
    assert length >= 10_000.0


def _scene(style: str, seed: int = 3, length: float = 500.0):
    poses = procedural_drive(length, np.random.default_rng(4), ground_offset=GROUND_OFFSET)
    return build_scene(poses[:, :3, 3], GROUND_OFFSET, SceneParams(seed=seed, styles=((STYLES[style], 1.0),)))


@pytest.mark.slow
def test_classic_style_is_the_default_street():
    poses = procedural_drive(300.0, np.random.default_rng(4), ground_offset=GROUND_OFFSET)
    default = build_scene(poses[:, :3, 3], GROUND_OFFSET, SceneParams(seed=3))
    classic = build_scene(poses[:, :3, 3], GROUND_OFFSET, SceneParams(seed=3, styles=((STYLES['classic'], 1.0),)))
    for kind in ('boxes', 'cylinders', 'ellipsoids'):
        np.testing.assert_array_equal(getattr(default, kind).center, getattr(classic, kind).center)
        np.testing.assert_array_equal(getattr(default, kind).size, getattr(classic, kind).size)


@pytest.mark.slow
def test_styles_shape_the_street():
    lane = _scene('lane')
    assert lane.stations.width[lane.stations.driven].max() <= 3.0 + 1e-9
    boulevard = _scene('boulevard')
    width = boulevard.stations.width[boulevard.stations.driven]
    assert np.median(width[:, 0]) > 15.0 and np.median(width[:, 1]) < 8.0
    assert boulevard.counts().get('terrain', 0) > 50  # median pieces
    assert 'trunk' not in _scene('bare').counts()  # no trees (hedges are vegetation too)
    tall = _scene('downtown').boxes
    heights = (tall.zhi - tall.zlo)[tall.label == BUILDING]
    assert np.median(heights) > 25.0


@pytest.mark.slow
@pytest.mark.parametrize('style', ['riverside', 'parkside', 'railside'])
def test_one_sided_streets_have_nothing_tall_on_one_side(style):
    scene = _scene(style)
    types = list(SIDE_TYPES)
    st = scene.stations
    one_sided = np.isin(scene.side_types, [types.index(t) for t in ('river', 'park', 'rail')])
    assert one_sided.any(axis=1).mean() > 0.9 and not one_sided.all(axis=1).any()
    # away from where a stretch or segment of another side type begins (objects there may stand across it) and
    # on the drive itself (on the straight leads a building of a later curve can be nearest to a lead station)
    window = np.ones(61)
    interior = np.stack([np.convolve(one_sided[:, side], window, 'same') == len(window) for side in (0, 1)], 1)
    lead = scene.params.lead
    interior &= ((scene.driven_s >= 0.0) & (scene.driven_s <= scene.driven_s[-1] - lead))[:, None]
    assert interior.any(axis=1).mean() > 0.5
    # straight across a one-sided station, out to 20 m, hardly anything tall stands (a street beyond the river
    # or a tree of a neighbouring run may); across from the other side, mostly something does
    tall = np.concatenate([scene.boxes.center[scene.boxes.label == BUILDING][:, :2],
                           scene.ellipsoids.center[scene.ellipsoids.label == VEGETATION][:, :2]])

    def across(i: int, side: int) -> bool:
        rel = tall - st.xy[i]
        along, lateral = rel @ st.tangent[i], rel @ st.normal[i] * (1.0 if side == 0 else -1.0)
        return bool(((np.abs(along) < 3.0) & (lateral > 0.0) & (lateral < 20.0)).any())

    rows, sides = np.nonzero(interior)
    assert np.mean([across(i, sd) for i, sd in zip(rows, sides)]) < 0.05, style
    assert np.mean([across(i, 1 - sd) for i, sd in zip(rows, sides)]) > 0.3, style


@pytest.mark.slow
def test_styled_recipe_is_deterministic_and_the_os1_sees_its_field_of_view(tmp_path):
    recipe = RECIPES['val4']
    lidar = dataclasses.replace(PROFILES['os1_64'].lidar, azimuth_step_deg=2.0)
    for sub in ('a', 'b'):
        write_drive(tmp_path / sub, recipe, lidar=lidar, max_length=40.0)
    name = drive_name(recipe.drive)
    assert drive_checksum(tmp_path / 'a', name) == drive_checksum(tmp_path / 'b', name)
    drive = Kitti360Drive(tmp_path / 'a', recipe.drive)
    assert not drive.has_pushbroom  # the block maps accumulate the roof LiDAR alone
    entry = yaml.safe_load((tmp_path / 'a' / 'gdm_world.yaml').read_text())['drives'][name]
    assert entry['sensor']['profile'] == 'os1_64' and entry['stretches']
    lever = PROFILES['os1_64'].mount_height - 1.73
    for frame in drive.frames_with_scans[::5]:
        scan = drive.scan(frame)
        near = np.hypot(scan[:, 0], scan[:, 1]) < 10.0
        # +16.6 degrees at 10 m: 2.98 m above the sensor
        assert scan[near, 2].max() <= lever + 10.0 * np.tan(np.radians(16.6)) + 0.15
        assert scan[:, 2].max() > lever + 3.5  # it does see up where things are far
