"""The one typed configuration model of gdm_ros.

A YAML file (or a dict) is turned into a frozen :class:`GdmConfig` once, at the edge (a CLI, the node, a test),
and the sections are passed down as plain arguments. Nothing below the edge reads a dict. Unknown keys, wrong
types and out-of-range values raise :class:`~gdm_ros.errors.ConfigError` naming the dotted key.

Each field is declared with its bounds (``lo``/``hi``, ``choices``) and checked by the engine of
:mod:`gdm_ros.config_fields`; the constraints between fields are :func:`_check_cross_field`'s. The defaults are
the recipe of the shipped checkpoint (config/train.yaml; test/test_config.py holds the three equal).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from gdm_ros import config_fields
from gdm_ros.config_fields import option as _f
from gdm_ros.errors import ConfigError


@dataclass(frozen=True)
class CorridorConfig:
    """Stage 1: where the group centroids go (paper Sec. III-C)."""

    mode: int = _f(1, choices=(1, 2, 3), doc='1: fixed width, 2: random width, 3: width from sparse returns')
    width: float = _f(20.0, lo=1.0, hi=100.0, doc='Mode 1 half-width [m]; also the Mode 3 fallback')
    width_range: tuple[float, float] = _f((15.0, 35.0), doc='Mode 2 half-width interval [m]')
    width_correlation: float = _f(40.0, lo=1.0, hi=1000.0, doc='Mode 2 length scale of width changes [m]')
    width_min: float = _f(3.0, lo=0.0, hi=100.0, doc='Mode 3 lower clamp [m]')
    width_max: float = _f(40.0, lo=1.0, hi=200.0, doc='Mode 3 upper clamp [m]')
    sparse_window: float = _f(15.0, lo=0.0, hi=500.0, doc='Mode 3 search window along the path [m]')
    width_smoothing: float = _f(10.0, lo=0.0, hi=500.0, doc='Mode 3 smoothing length along the path [m]')
    spacing: float = _f(1.0, lo=0.1, hi=10.0, doc='centroid spacing along and across the path [m]')
    ground_offset: float = _f(1.73, lo=-10.0, hi=10.0, doc='height of the path frame above the road [m]')
    sparse_min_height: float = _f(0.5, lo=-100.0, hi=100.0,
                                  doc='Mode 3 ignores returns lower than this above the road [m]: ground '
                                      'returns lie at every distance and say nothing about where the street ends')
    sparse_width_rule: str = _f('farthest', choices=('nearest', 'farthest'),
                                doc="Mode 3 width per side: 'nearest' elevated return (the paper's rule) or "
                                    "'farthest' return of any height plus sparse_margin (how far the map reaches)")
    sparse_margin: float = _f(8.0, lo=0.0, hi=100.0, doc="Mode 3 'farthest' rule: metres added to the return")
    tangent_window: float = _f(3.0, lo=0.1, hi=100.0, doc='tangents span this arc length on each side [m]')


@dataclass(frozen=True)
class ScheduleConfig:
    """The forward noise process (paper eq. 1-2, 6), fixed by the checkpoint: a network only denoises the
    schedule it was trained on, so generation takes this section from the checkpoint, never from the caller."""

    num_train_timesteps: int = _f(1000, lo=2, hi=100000)
    beta_start: float = _f(1e-4, lo=1e-8, hi=0.5)
    beta_end: float = _f(0.02, lo=1e-8, hi=0.999)
    beta_schedule: str = _f('linear', choices=('linear', 'scaled_linear', 'cosine'))


@dataclass(frozen=True)
class SamplingConfig:
    """How stage 2 samples a map from a trained network (run time: may differ from the training run's)."""

    sampler: str = _f('ddim', choices=('ddpm', 'ddim', 'dpmsolver', 'distilled'),
                      doc='distilled: the checkpoint\'s few-step student for `steps` (gdm_distill; the shipped '
                          'checkpoint has 8, 4, 2 and 1); the others run the checkpoint itself')
    steps: int = _f(10, lo=1, hi=100000, doc='denoising steps of the fast samplers (ddpm always uses all)')
    eta: float = _f(0.0, lo=0.0, hi=1.0, doc='DDIM stochasticity')
    batch_points: int = _f(100_000, lo=1, hi=100_000_000,
                           doc='most points (plus grid-context halo) sent through the network at once')
    confidence_scale: float = _f(1.0, lo=1e-6, hi=1000.0,
                                 doc='[m] confidence = exp(-d / scale), d = last change of the x0 estimate')
    clip_vertical: tuple[float, float] = _f((-0.25, 40.0), doc='[m] clip range of the x0 estimate above the road '
                                                              '(-0.25 m chosen on val/val2, README)')
    clip_heights: bool = _f(True, doc='clip the height of the x0 estimate to clip_vertical '
                                      '(gdm_ros/stage2/denoising.py: measured better on the validation drive)')
    free_driven_volume: bool = _f(True, doc='keep the volume the vehicle swept free: clean-point estimates inside it '
                                            'are put on the road at every step (gdm_ros/stage1/free_space.py)')
    rate_power: float = _f(1.0, lo=0.0, hi=4.0,
                           doc="with a checkpoint that has a cell prior (model.height_bands): share each station's "
                               "points among its cells in proportion to the prior's rates to this power; 0: evenly, "
                               'as without a prior; 1.0 chosen on the validation split (config/train.yaml)')
    isolated_radius: float = _f(2.0, lo=0.0, hi=100.0,
                                doc='[m] drop every generated point with no other point within this distance (a '
                                    'radius outlier filter, per chunk; sparse returns are always kept); 0: off')
    clip_bands: bool = _f(True, doc='with a cell prior: keep every clean-point estimate inside the height band its '
                                    'point drew (gdm_ros/stage2/cell_prior.py)')
    band_pseudocount: float = _f(1.0, lo=0.0, hi=1e6,
                                 doc='with a cell prior and sparse returns: how many returns the prior\'s shares '
                                     'of the structure bands count as against the returns of each band at a cell\'s '
                                     'distance from the path (CellEstimate.observed); 0: the prior alone; 1 chosen '
                                     'on the validation split (config/train.yaml)')
    ground_pseudocount: float = _f(3.0, lo=0.0, hi=1e6,
                                   doc='with a cell prior and sparse returns: how many returns the prior\'s share of '
                                       'a cell\'s points on the ground counts as against the road and structure '
                                       'returns at its distance from the path; it sets the cell\'s P(structure) '
                                       '(CellEstimate.observed_ground); 0: the prior alone; 3 chosen on the '
                                       'validation split (config/train.yaml)')
    rate_pseudocount: float = _f(1.0, lo=0.0, hi=1e6,
                                 doc='with a cell prior and sparse returns: how many returns the prior\'s point count '
                                     'of a cell counts as against the density of the returns at its distance from '
                                     'the path (CellEstimate.observed_rates); 0: the prior alone; 1 chosen on the '
                                     'validation split (config/train.yaml)')
    kind_reach: int = _f(40, lo=1, hi=10000,
                         doc='with a cell prior and sparse returns: stations each way whose returns set each cell\'s '
                             'kind and structure shares (ground_pseudocount, band_pseudocount; its count hears the '
                             '20 of the return field); 40 chosen on the validation split (config/train.yaml)')
    ground_margin: float = _f(0.25, lo=0.0, hi=100.0,
                              doc='[m] with a cell prior and sparse returns: where the ground returns at a cell\'s '
                                  'distance from the path give it a level, its ground-band points stay within this '
                                  'of that level, the floor lowered under clip_vertical\'s where it must be '
                                  '(gdm_ros/stage2/conditioning.py ground_levels); 0: the floor of clip_vertical '
                                  'everywhere; 0.25 chosen on the validation split (config/train.yaml)')
    ground_spread: float = _f(10.0, lo=0.0, hi=100.0,
                              doc='[m] with ground_margin: a cell more than 3 m from the path that no ground return '
                                  'stands near in distance takes the level of those within this (a Gaussian in the '
                                  'difference of distances) instead of the floor of clip_vertical (ground_levels); '
                                  '0: no such level; 10 chosen on the validation split (config/train.yaml)')


@dataclass(frozen=True)
class ModelConfig:
    """The denoiser eps_theta(P_t, C, t)."""

    hidden: int = _f(32, lo=4, hi=4096, doc='width of the per-point MLPs')
    grid_channels: int = _f(48, lo=1, hi=4096, doc='channels of the corridor-grid convolution')
    grid_layers: int = _f(8, lo=0, hi=64, doc='residual dilated 3x3 blocks on the grid; 0: no cross-group context')
    time_embed: int = _f(32, lo=2, hi=4096)
    preconditioning: str = _f('edm', choices=('none', 'edm'),
                              doc="none: the network sees x_t and predicts eps (paper); edm: Karras et al.'s "
                                  'input/skip/output scaling per axis from data_std (gdm_ros/stage2/network.py)')
    data_std: tuple[float, float, float] = _f((0.33, 0.33, 3.0),
                                              doc='[m] spread of clean group offsets (along, left, up), for edm')
    height_bands: tuple[float, ...] = _f((0.5, 3.0, 10.0),
                                         doc='[m above the road] edges of the height bands of the cell prior '
                                             '(gdm_ros/stage2/cell_prior.py): each point draws a band from its '
                                             'cell\'s predicted shares and is denoised inside it; (): no prior')
    prior_channels: int = _f(32, lo=1, hi=4096, doc='channels of the cell prior\'s grid convolution')
    prior_layers: int = _f(4, lo=0, hi=64, doc='residual dilated 3x3 blocks of the cell prior')
    structure_latent: bool = _f(True, doc='the cell prior also decides per cell, drawn once, whether it holds any '
                                          'structure (a point above the first band edge) or only road; the band '
                                          'shares and point rate are then those of the drawn kind')
    return_reach: int = _f(20, lo=0, hi=1000,
                           doc='stations each way whose sparse returns every group is told of (the return field of '
                               'gdm_ros/stage2/conditioning.py, needs height_bands); 0: no field')
    device: str = _f('cpu', doc="torch device, e.g. 'cpu' or 'cuda:0'")
    num_threads: int = _f(0, lo=0, hi=1024, doc='torch intra-op threads; 0 keeps torch default')


@dataclass(frozen=True)
class TrainConfig:
    """Training of the denoiser."""

    iterations: int = _f(4000, lo=1, hi=10_000_000)
    batch_blocks: int = _f(4, lo=1, hi=1024, doc='crops (each at its own timestep) per optimiser step')
    crop_length: int = _f(40, lo=1, hi=100_000, doc='stations (metres of path) per training crop')
    learning_rate: float = _f(2e-3, lo=1e-8, hi=10.0)
    min_learning_rate: float = _f(1e-4, lo=0.0, hi=10.0, doc='end of the cosine decay of the learning rate')
    grad_clip: float = _f(1.0, lo=0.0, hi=1e6, doc='max gradient norm; 0: no clipping')
    loss_weighting: str = _f('preconditioned', choices=('uniform', 'preconditioned'),
                             doc='uniform: the noise MSE of the paper; preconditioned: the MSE of the edm network '
                                 'output (needs model.preconditioning = edm; gdm_ros/stage2/network.py loss_weight)')
    sparse_per_block: int = _f(50, lo=1, hi=1_000_000, doc='Mode 3 returns sampled per block for the widths')
    sparse_count_max: float = _f(4.0, lo=1.0, hi=100.0,
                                 doc='each Mode 3 draw takes k returns, k uniform in 1 .. this x sparse_per_block '
                                     '(fewer or more returns than at inference); 1: always sparse_per_block')
    width_variants: int = _f(4, lo=1, hi=1000, doc='Mode 3 corridors (sparse draws) prepared per block')
    scan_draw_fraction: float = _f(0.0, lo=0.0, hi=1.0,
                                   doc="share of the Mode 3 draws taken from the map of the block's own scans (as "
                                       'kitti360_to_bag draws a bag\'s returns; gdm_train --scans ROOT) instead of '
                                       'from its ground truth')
    mode1_fraction: float = _f(0.2, lo=0.0, hi=1.0, doc='share of crops on the fixed Mode 1 corridor')
    max_seconds: float = _f(5000.0, lo=0.0, hi=1e9, doc='stop after this wall time [s]; 0: no limit')
    seed: int = _f(0, lo=0)
    log_every: int = _f(100, lo=1)
    checkpoint_every: int = _f(250, lo=1)
    ema_decay: float = _f(0.999, lo=0.0, hi=0.99999,
                          doc='the saved weights are an exponential moving average of the trained ones with this '
                              'decay per iteration (warmed up as min(decay, (1 + it) / (10 + it))); 0: the last '
                              'weights')
    snapshot_every: int = _f(0, lo=0, doc='also keep a numbered copy OUT.itNNNNNN.pt every this many iterations '
                                         '(to judge snapshots on validation maps); 0: none')
    prior_weight: float = _f(1.0, lo=0.0, hi=1000.0, doc='weight of the cell prior\'s loss (band cross-entropy + '
                                                         'count Poisson NLL) beside the diffusion loss; used with '
                                                         'model.height_bands')


@dataclass(frozen=True)
class DistillConfig:
    """Progressive distillation of a trained denoiser into few-step students (gdm_ros/training/distillation.py)."""

    teacher_steps: int = _f(16, lo=2, hi=1000, doc='DDIM steps of the teacher in the first round; each round '
                                                    'halves them, the student of one round teaches the next')
    fewest_steps: int = _f(1, lo=1, hi=500, doc='the last round\'s student takes this many steps')
    iterations: int = _f(800, lo=1, hi=10_000_000, doc='optimiser steps per round')
    batch_blocks: int = _f(8, lo=1, hi=1024, doc='crops per optimiser step (all at one student timestep)')
    learning_rate: float = _f(1e-4, lo=1e-8, hi=10.0)
    min_learning_rate: float = _f(1e-5, lo=0.0, hi=10.0, doc='end of the cosine decay in every round')
    grad_clip: float = _f(1.0, lo=0.0, hi=1e6, doc='max gradient norm; 0: no clipping')
    seed: int = _f(0, lo=0)


@dataclass(frozen=True)
class ImagineConfig:
    """The generation pipeline (stage 1 + stage 2) as ``imagine`` runs it."""

    points_per_meter: float = _f(333.3, lo=1.0, hi=100000.0, doc='output density (paper: 50,000 per 150 m)')
    chunk_length: float = _f(150.0, lo=5.0, hi=100000.0,
                             doc='path length generated per pipeline chunk (gdm_ros/pipeline/chunks.py) [m]; the '
                                 'node\'s tiles are node.tile_length')
    chunk_margin: float = _f(20.0, lo=0.0, hi=1000.0,
                             doc='context generated past each pipeline chunk end [m], at least; Mode 3 takes as '
                                 'much as its cells hear (sampling.kind_reach stations: gdm_ros/pipeline/chunks.py)')
    seed: int = _f(0, lo=0)
    sparse_constraint: bool = _f(True, doc='Mode 3: keep groups that hold a sparse return through it')


@dataclass(frozen=True)
class BlocksConfig:
    """Ground-truth block maps (paper Sec. IV)."""

    block_length: float = _f(150.0, lo=1.0, hi=10000.0)
    num_points: int = _f(50000, lo=1, hi=10_000_000)
    radius: float = _f(40.0, lo=1.0, hi=1000.0, doc='horizontal distance from the block path kept [m]')
    min_range: float = _f(3.0, lo=0.0, hi=1000.0)
    max_range: float = _f(80.0, lo=0.1, hi=1000.0)
    voxel: float = _f(0.1, lo=0.0, hi=10.0, doc='voxel pre-filter size before FPS [m]')
    stride: float = _f(0.0, lo=0.0, hi=10000.0, doc='path length between block starts [m]; 0: block_length')
    pushbroom: bool = _f(True, doc='also accumulate pushbroom line scans when the drive has them (synthetic)')
    fps_tree_height: int = _f(7, lo=1, hi=16, doc='bucket height h of fpsample.bucket_fps_kdline_sampling')


@dataclass(frozen=True)
class NodeConfig:
    """imagine_node: topics, frames, tiling and outputs (see README, ROS interface)."""

    path_source: str = _f('path', choices=('path', 'odom'), doc='track from nav_msgs/Path or nav_msgs/Odometry')
    map_frame: str = _f('', doc='frame of the path/odometry and of the map; empty: adopt the first message\'s')
    base_frame: str = _f('base_link', doc='frame of the poses (the robot); sensor mountings are relative to it')
    tile_length: float = _f(30.0, lo=1.0, hi=10000.0, doc='path length imagined per tile [m]')
    lookahead: float = _f(10.0, lo=0.0, hi=1000.0,
                          doc='track needed past a tile end before it is made, so sparse returns there count [m]')
    max_tiles_per_run: int = _f(4, lo=1, hi=1000, doc='a worker falling behind joins up to this many tiles')
    max_jump: float = _f(20.0, lo=0.01, hi=100000.0, doc='largest accepted step between poses [m]')
    max_speed: float = _f(40.0, lo=0.0, hi=1000.0,
                          doc='poses dt seconds apart may also be max_speed * dt farther apart (dropped messages) '
                              '[m/s]')
    max_gap: float = _f(5.0, lo=0.01, hi=3600.0,
                        doc='the max_speed allowance stops growing after this pause, so a teleport is a jump [s]')
    reanchor_distance: float = _f(30.0, lo=1.0, hi=100000.0,
                                  doc='rejected poses consistent over this distance start a new track segment '
                                      '(relocalisation, clock reset) [m]')
    correction_tolerance: float = _f(0.05, lo=1e-6, hi=1000.0,
                                     doc='a known pose that comes back moved farther is a correction [m]')
    correction_heading: float = _f(0.01, lo=1e-6, hi=3.2,
                                   doc='a known pose that comes back turned farther is a correction [rad]')
    max_correction: float = _f(100.0, lo=0.01, hi=100000.0,
                               doc='a correction moving a pose farther is rejected as implausible [m]')
    correction_bend: float = _f(0.5, lo=0.001, hi=1000.0,
                                doc='a tile that no rigid motion fits this closely after a correction is imagined '
                                    'again [m]')
    max_sparse_points: int = _f(50_000, lo=1, hi=1_000_000,
                                doc='sparse returns used per tile at most (bounded work per tile)')
    max_map_points: int = _f(2_000_000, lo=1000, doc='above it the published map is voxel-downsampled')
    publish_voxel: float = _f(0.5, lo=0.01, hi=100.0, doc='voxel of the downsampled published map [m]')
    map_period: float = _f(2.0, lo=0.0, hi=3600.0,
                           doc='imagined_map (the whole map) goes out at most this often; tiles, corrections and '
                               '~/finish go out at once [s]; 0: after every tile')
    output_dir: str = _f('.', doc='folder of PLY files written by ~/save_map')
    save_on_shutdown: bool = _f(False, doc='write the map PLY when the node shuts down')
    journal: str = _f('', doc='folder of the map journal (a rosbag2 mcap bag): every tile appended as it is '
                              'published, restored at start; empty: no journal')
    model: str = _f('checkpoint', choices=('checkpoint', 'none'),
                    doc='none: the stage-1 baseline (corridor centroids only, no network)')
    checkpoint: str = _f('', doc='empty: the shipped checkpoint')
    model_threads: int = _f(1, lo=0, hi=1024,
                            doc='torch threads of the worker; 1 leaves the other cores to the executor and to '
                                'the robot\'s other nodes; 0: torch default (all cores)')
    sensor_frames: tuple[str, ...] = _f((), doc='frames of sparse PointCloud2/Range data mounted on base_frame')
    sensor_mountings: tuple[float, ...] = _f((), doc='[x y z roll pitch yaw] per sensor_frames entry, flattened')
    range_topics: tuple[str, ...] = _f((), doc='sensor_msgs/Range topics (ultrasonic sensors)')
    sparse_voxel: float = _f(0.25, lo=0.0, hi=100.0, doc='sparse returns kept one per voxel [m]; 0 keeps all')
    sparse_min_range: float = _f(0.75, lo=0.0, hi=100.0,
                                 doc='sparse returns (PointCloud2 and Range) of a mounted frame (sensor_frames, '
                                     'base_frame) nearer to its origin than this are dropped: the vehicle itself '
                                     '[m]; (0, 0, 0), the no-return pixel of Ouster-style drivers, always is')
    sparse_per_cell: int = _f(2, lo=1, hi=1000,
                              doc='sparse returns per corridor cell (spacing x spacing) a tile keeps exactly, at most: '
                                  'the highest, then spread down to the lowest; they constrain the map, the cell\'s '
                                  'other points are imagined')
    warn_period: float = _f(5.0, lo=0.0, hi=3600.0, doc='throttle of repeated warnings [s]')


@dataclass(frozen=True)
class VehicleConfig:
    """The vehicle that drove the path: the volume it swept is known to be free (plausibility)."""

    half_width: float = _f(1.5, lo=0.1, hi=10.0, doc='half of the vehicle width: the swept volume reaches this '
                                                    'far either side of the path [m]')
    height: float = _f(2.5, lo=0.5, hi=10.0, doc='vehicle height above the road: top of the swept volume [m]')


@dataclass(frozen=True)
class GdmConfig:
    """Root of the configuration: one section per component."""

    corridor: CorridorConfig = field(default_factory=CorridorConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    imagine: ImagineConfig = field(default_factory=ImagineConfig)
    blocks: BlocksConfig = field(default_factory=BlocksConfig)
    node: NodeConfig = field(default_factory=NodeConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples as lists), the inverse of :func:`config_from_dict`."""
        return config_fields.to_plain(dataclasses.asdict(self))

    def replace(self, **sections: Any) -> 'GdmConfig':
        """A copy with whole sections replaced, e.g. ``cfg.replace(corridor=new_corridor)``."""
        return dataclasses.replace(self, **sections)


def validate(section: Any, prefix: str = '') -> Any:
    """Check every field of a config section (or a whole :class:`GdmConfig`) against its bounds and the
    constraints between fields.

    Returns:
        The same object, for chaining.

    Raises:
        ConfigError: naming the first offending dotted key.
    """
    return config_fields.validate(section, prefix, _check_cross_field)


def _check_cross_field(section: Any, prefix: str) -> None:
    """Constraints between fields of one section (the ``cross_check`` of :mod:`gdm_ros.config_fields`).

    Raises:
        ConfigError: naming the offending dotted key.
    """
    def key(name: str) -> str:
        return config_fields.dotted(prefix, name)

    if isinstance(section, CorridorConfig):
        lo, hi = section.width_range
        if not 0.0 < lo <= hi:
            raise ConfigError(key('width_range'), f'need 0 < low <= high, got {list(section.width_range)}')
        if section.width_min > section.width_max:
            raise ConfigError(key('width_min'), 'must not exceed width_max')
    if isinstance(section, ModelConfig) and any(b <= a for a, b in zip(section.height_bands,
                                                                       section.height_bands[1:])):
        raise ConfigError(key('height_bands'), f'must increase strictly, got {list(section.height_bands)}')
    if isinstance(section, ScheduleConfig) and section.beta_start >= section.beta_end:
        raise ConfigError(key('beta_start'), 'must be smaller than beta_end')
    if isinstance(section, DistillConfig):
        rounds = math.log2(section.teacher_steps / section.fewest_steps)
        if section.teacher_steps % section.fewest_steps or rounds != int(rounds) or rounds < 1:
            raise ConfigError(key('teacher_steps'), f'must be fewest_steps times a power of two (>= 2), got '
                                                    f'{section.teacher_steps} and {section.fewest_steps}')
    if isinstance(section, BlocksConfig) and section.min_range >= section.max_range:
        raise ConfigError(key('min_range'), 'must be smaller than max_range')
    if (isinstance(section, GdmConfig) and section.train.loss_weighting == 'preconditioned'
            and section.model.preconditioning != 'edm'):
        raise ConfigError(key('train.loss_weighting'), 'preconditioned needs model.preconditioning = edm')
    if isinstance(section, NodeConfig):
        if len(section.sensor_mountings) != 6 * len(section.sensor_frames):
            raise ConfigError(key('sensor_mountings'), f'needs 6 values [x y z roll pitch yaw] per sensor_frames '
                                                       f'entry ({len(section.sensor_frames)} frames), got '
                                                       f'{len(section.sensor_mountings)}')
        if len(set(section.sensor_frames)) != len(section.sensor_frames) or '' in section.sensor_frames:
            raise ConfigError(key('sensor_frames'), f'frames must be unique and non-empty: '
                                                    f'{list(section.sensor_frames)}')


def config_from_dict(data: dict[str, Any] | None) -> GdmConfig:
    """Build and validate a :class:`GdmConfig` from a nested dict; missing keys take defaults.

    Raises:
        ConfigError: unknown key, wrong type or out-of-range value.
    """
    return config_fields.build(GdmConfig, data, '', _check_cross_field)


def load_config(path: str | Path | None = None) -> GdmConfig:
    """Load a YAML configuration file (``None``: the defaults).

    Raises:
        ConfigError: the file is missing, is not YAML, or holds an invalid value.
    """
    if path is None:
        return GdmConfig()
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), f'cannot read config file: {exc.strerror}') from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), f'not valid YAML: {exc}') from exc
    return config_from_dict(data)


def section_from_dict(cls: type, data: dict[str, Any], prefix: str = '') -> Any:
    """Build one section (e.g. :class:`NodeConfig` from ROS parameters) with the same checks.

    Raises:
        ConfigError: unknown key, wrong type or out-of-range value, naming the dotted key.
    """
    return config_fields.build(cls, data, prefix, _check_cross_field)
