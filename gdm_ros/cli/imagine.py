"""``gdm_imagine``: imagine the map around a path offline (no ROS needed); writes a PLY and a PNG top view.

Examples::

    gdm_imagine poses.txt -o map.ply                       # KITTI-360 poses.txt, Mode 1, shipped model
    gdm_imagine 00.txt --format kitti-odometry --mode 2 --seed 3 -o map.ply   # KITTI odometry, random widths
    gdm_imagine path.npy --sparse returns.pcd --mode 3 --ground-offset 0 -o map.ply
    gdm_imagine path.csv --stage1-only -o centroids.ply    # the stage-1 centroids alone (no model)
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gdm_ros.cli.common import console_main
from gdm_ros.cli.top_view import TopViewSample, write_top_view
from gdm_ros.config import GdmConfig, load_config, validate
from gdm_ros.datasets.pose_files import read_positions, read_xyz
from gdm_ros.errors import CheckpointError, ConfigError, DataFormatError, PathError, PointCloudError
from gdm_ros.pipeline.chunks import check_points_per_meter

if TYPE_CHECKING:  # pragma: no cover
    from gdm_ros.pipeline.results import ChunkResult
    from gdm_ros.io.ply import PlyStreamWriter

FORMATS = ('auto', 'kitti360-poses', 'cam0-to-world', 'kitti-odometry', 'xyz')
#: the --format names that gdm_ros.datasets.pose_files spells otherwise
_READER_FORMAT = {'cam0-to-world': 'kitti360-cam0'}

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='gdm_imagine', description=__doc__.split('\n')[0],
        epilog='Pose files: KITTI-360 poses.txt (frame + 12 numbers, T_world_imu, z up), KITTI-360 '
               'cam0_to_world.txt (frame + 16), KITTI odometry poses (12 numbers, camera frame; converted to z '
               'up; name --format kitti-odometry), or N x 3 positions (.npy, .csv, .txt; z up). --ground-offset is '
               'the height of that pose frame above the road (KITTI: cam0 about 1.65 m, Velodyne 1.73 m; a '
               'base_link on the ground: 0).',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument('path', type=Path, help='pose or position file of the driven path')
    p.add_argument('-o', '--output', type=Path, default=Path('imagined_map.ply'),
                   help='PLY to write (x y z confidence, float32)')
    p.add_argument('--png', type=Path, default=None, help='top-view PNG (default: the PLY name with .png)')
    p.add_argument('--no-png', action='store_true', help='do not write the PNG')
    p.add_argument('--format', choices=FORMATS, default='auto',
                   help='pose file format (auto: by columns; never KITTI odometry, whose 12 columns a z-up pose '
                        'file has too)')
    p.add_argument('--sparse', type=Path, default=None,
                   help='sparse returns in the world frame (.npy N x 3, .ply, .pcd, .csv) for Mode 3')
    p.add_argument('--config', type=Path, default=None, help='YAML config (sections corridor, imagine, sampling, ...)')
    p.add_argument('--mode', type=int, choices=(1, 2, 3), default=None, help='stage-1 mode (default: config)')
    p.add_argument('--width', type=float, default=None, help='Mode 1 half-width / Mode 3 fallback [m]')
    p.add_argument('--ground-offset', type=float, default=None, help='pose frame height above the road [m]')
    p.add_argument('--points-per-meter', type=float, default=None,
                   help='output density (default: config); at most 2 GiB / (600 B x imagine.chunk_length), i.e. '
                        '23,860 with the default 150 m chunks, so that one chunk fits in memory: shorten the chunk '
                        '(--config) for a denser map')
    p.add_argument('--seed', type=int, default=None, help='random seed (default: config)')
    p.add_argument('--sampler', choices=('ddpm', 'ddim', 'dpmsolver', 'distilled'), default=None,
                   help='default: config; distilled: the checkpoint\'s few-step student for --steps (gdm_distill)')
    p.add_argument('--steps', type=int, default=None, help='sampler steps (default: config)')
    p.add_argument('--checkpoint', type=Path, default=None, help='model checkpoint (default: the shipped one)')
    p.add_argument('--vehicle-half-width', type=float, default=None,
                   help='half width of the vehicle that drove the path: its swept volume is kept free [m] '
                        '(default: config)')
    p.add_argument('--vehicle-height', type=float, default=None,
                   help='vehicle height above the road: top of the swept volume [m] (default: config)')
    p.add_argument('--no-free-driven-volume', action='store_true',
                   help='do not keep the driven volume free (the unconstrained sampler, for comparison)')
    p.add_argument('--stage1-only', action='store_true', help='no model: write the stage-1 centroids')
    p.add_argument('--device', default=None, help="torch device, e.g. 'cpu' or 'cuda:0' (default: config)")
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    return p


def load_positions(path: Path, fmt: str = 'auto') -> np.ndarray:
    """(N, 3) float64 z-up world positions of the path frame from a pose or position file.

    Raises:
        DataFormatError: naming the file: unreadable, malformed, or not a usable path.
    """
    positions = read_positions(path, _READER_FORMAT.get(fmt, fmt))
    from gdm_ros.stage1.paths import check_positions
    try:
        return check_positions(positions)
    except PathError as exc:
        raise DataFormatError(path, str(exc)) from exc


def load_sparse(path: Path) -> np.ndarray:
    """(K, 3) float64 world sparse returns from .npy, .ply, .pcd, .csv or .txt.

    Raises:
        DataFormatError: naming the file.
    """
    if not path.is_file():
        raise DataFormatError(path, 'no such file')
    suffix = path.suffix.lower()
    if suffix == '.ply':
        from gdm_ros.io.ply import read_ply
        points, _ = read_ply(path)
    elif suffix == '.pcd':
        from gdm_ros.io.pcd import read_pcd
        points, _ = read_pcd(path)
    elif suffix in ('.npy', '.csv', '.txt', '.xyz'):
        points = read_xyz(path)
    else:
        raise DataFormatError(path, f'unknown sparse-return format {suffix!r} (.npy, .ply, .pcd, .csv, .txt)')
    finite = np.isfinite(points).all(axis=1)
    return points[finite]


def check_options(args: argparse.Namespace) -> None:
    """Refuse NaN and infinite numbers on the command line (argparse's ``float`` accepts 'nan' and 'inf').

    Raises:
        ConfigError: naming the option.
    """
    for name, value in vars(args).items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f'--{name.replace("_", "-")}', f'{value!r} is not a finite number')


def check_device(spec: str, key: str) -> None:
    """Refuse a torch device this machine does not have before any work is done.

    Raises:
        ConfigError: naming ``key``: not a device string, or CUDA/MPS asked for where torch has none.
    """
    import torch
    try:
        device = torch.device(spec)
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(key, f'{spec!r} is not a torch device (e.g. cpu, cuda, cuda:1)') from exc
    if device.type == 'cuda':
        if not torch.cuda.is_available():
            why = 'this torch build has no CUDA' if torch.version.cuda is None else 'no CUDA GPU is visible'
            raise ConfigError(key, f'{spec!r}: {why} (torch {torch.__version__}); use --device cpu')
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(key, f'{spec!r}: only {torch.cuda.device_count()} CUDA device(s) are visible')
    elif device.type == 'mps' and not torch.backends.mps.is_available():
        raise ConfigError(key, f'{spec!r}: MPS is not available on this machine; use --device cpu')
    elif device.type not in ('cpu', 'cuda', 'mps'):
        raise ConfigError(key, f'{spec!r}: gdm_imagine runs on cpu, cuda or mps devices')


def build_config(args: argparse.Namespace) -> GdmConfig:
    """The config file with the command-line overrides applied (validated).

    Raises:
        ConfigError: an override is not finite or out of range, the density does not fit in memory with the
            chunk length (:func:`gdm_ros.pipeline.chunks.max_points_per_meter`), or the model's device is not available.
    """
    check_options(args)
    cfg = load_config(args.config)
    corridor = {k: v for k, v in (('mode', args.mode), ('width', args.width),
                                  ('ground_offset', args.ground_offset)) if v is not None}
    sampling = {k: v for k, v in (('sampler', args.sampler), ('steps', args.steps)) if v is not None}
    if args.no_free_driven_volume:
        sampling['free_driven_volume'] = False
    vehicle = {k: v for k, v in (('half_width', args.vehicle_half_width), ('height', args.vehicle_height))
               if v is not None}
    imagine = {k: v for k, v in (('seed', args.seed), ('points_per_meter', args.points_per_meter))
               if v is not None}
    model = {'device': args.device} if args.device else {}
    cfg = cfg.replace(corridor=validate(dataclasses.replace(cfg.corridor, **corridor), 'corridor'),
                      sampling=validate(dataclasses.replace(cfg.sampling, **sampling), 'sampling'),
                      vehicle=validate(dataclasses.replace(cfg.vehicle, **vehicle), 'vehicle'),
                      imagine=validate(dataclasses.replace(cfg.imagine, **imagine), 'imagine'),
                      model=validate(dataclasses.replace(cfg.model, **model), 'model'))
    check_points_per_meter(cfg.imagine.points_per_meter, cfg.imagine.chunk_length,
                           '--points-per-meter' if args.points_per_meter is not None else 'imagine.points_per_meter',
                           f'per {cfg.imagine.chunk_length:g} m chunk', 'shorten imagine.chunk_length for more')
    if not args.stage1_only:
        check_device(cfg.model.device, '--device' if args.device else 'model.device')
    return cfg


class StreamedMap:
    """The PLY that the chunks go into as they are made, and the sample of them the top view is drawn from.

    The file is created with the first chunk (an error found before any chunk leaves an existing file alone) and is
    a valid PLY of the chunks so far after each one (:class:`~gdm_ros.io.ply.PlyStreamWriter`).
    """

    def __init__(self, path: Path, sample: TopViewSample | None) -> None:
        """Nothing is written until the first :meth:`add`."""
        self.path = path
        self.sample = sample
        self.points = 0
        self.stations = 0
        self._writer: PlyStreamWriter | None = None

    def add(self, made: ChunkResult) -> None:
        """Append one chunk to the file and the sample.

        Raises:
            DataFormatError: the file cannot be written.
        """
        if self._writer is None:
            self._writer = self._open()
        self._writer.append(made.points, {'confidence': made.confidence})
        if self.sample is not None:
            self.sample.add(made.points)
        self.points += len(made.points)
        self.stations += len(made.chunk.corridor.emitted_stations)

    def close(self, complete: bool) -> bool:
        """Finish the file (an empty map is an empty PLY); returns whether any chunk had been written.

        ``complete=False`` (an interrupted or failed run) leaves the valid file of the chunks so far as it is.

        Raises:
            DataFormatError: the file cannot be written.
        """
        started = self._writer is not None
        if self._writer is None and complete:
            self._writer = self._open()
        if self._writer is not None:
            self._writer.close(compact=complete)
        return started

    def _open(self) -> 'PlyStreamWriter':
        from gdm_ros.io.ply import PlyStreamWriter
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return PlyStreamWriter(self.path, ('confidence',))


def run(args: argparse.Namespace) -> str:
    """Do the work of ``main``; returns the summary: what was written, and the map's layout figures.

    Raises:
        GdmError: any user-caused problem, with a message naming the file concerned.
        KeyboardInterrupt: the run was interrupted; its message says what the PLY holds.
    """
    cfg = build_config(args)
    positions = load_positions(args.path, args.format)
    sparse = None
    if args.sparse is not None:
        sparse = load_sparse(args.sparse)
    if cfg.corridor.mode == 3 and (sparse is None or len(sparse) == 0):
        print('warning: Mode 3 without sparse returns: every station takes the fallback width', file=sys.stderr)
    model = None
    if not args.stage1_only:
        from gdm_ros.training.checkpoints import load_checkpoint
        try:
            loaded = load_checkpoint(args.checkpoint, device=cfg.model.device)
        except CheckpointError as exc:
            raise CheckpointError(f'{exc} (or run with --stage1-only for the centroids alone)') from exc
        model = loaded.model
        from gdm_ros.stage2.denoiser import network_for
        try:
            network_for(model, cfg.sampling)
        except ConfigError as exc:
            note = f'; {loaded.students_note}' if loaded.students_note else ''
            raise ConfigError(exc.key, f'{exc.reason}{note}') from exc

    from gdm_ros.metrics import LayoutTally
    from gdm_ros.pipeline.imagine import imagine_chunks
    t0 = time.perf_counter()
    out = StreamedMap(args.output, None if args.no_png else TopViewSample())
    layout, scoring = LayoutTally(cfg.corridor.ground_offset), 0.0
    try:
        for made in imagine_chunks(positions, sparse, cfg, model, progress=not args.quiet):
            out.add(made)
            t1 = time.perf_counter()
            layout.add(made.points, made.chunk.corridor.path.points)
            scoring += time.perf_counter() - t1
    except KeyboardInterrupt:
        if not out.close(complete=False):
            raise
        raise KeyboardInterrupt(f'{args.output} holds the {out.points:,} points of the first '
                                f'{out.stations * cfg.corridor.spacing / 1000.0:.3f} km (a valid PLY)') from None
    except PathError as exc:
        out.close(complete=False)
        raise PathError(f'{args.path}: {exc}') from exc
    except PointCloudError as exc:
        out.close(complete=False)
        raise PointCloudError(f'{args.sparse}: {exc}') from exc
    except BaseException:
        out.close(complete=False)  # the chunks so far stay a valid PLY
        raise
    out.close(complete=True)
    t1 = time.perf_counter()
    towers, isolated = layout.shares()
    scoring += time.perf_counter() - t1
    seconds = time.perf_counter() - t0 - scoring  # the generation's time, comparable with runs that score nothing
    written = [str(args.output)]
    if out.sample is not None:
        png = args.png or args.output.with_suffix('.png')
        what = 'stage-1 centroids' if model is None else f'{cfg.sampling.sampler}, {cfg.sampling.steps} steps'
        write_top_view(png, out.sample.points, positions,
                       f'{args.path.name}: Mode {cfg.corridor.mode}, {what}, {out.points:,} points')
        written.append(str(png))
    km = max(out.stations * cfg.corridor.spacing, 1e-9) / 1000.0
    return (f'{out.points:,} points over {km:.3f} km in {seconds:.1f} s '
            f'({seconds / km:.1f} s/km) -> {", ".join(written)}\n' + layout_summary(towers, isolated, scoring))


def layout_summary(towers: float, isolated: float, seconds: float) -> str:
    """The map's own layout figures (:class:`gdm_ros.metrics.LayoutTally`) and the ``seconds`` they took, one
    line; there is no ground truth here to set them beside."""
    from gdm_ros.metrics import ISOLATED_DISTANCE, TOWER_HEIGHT, TOWER_RADIUS

    def pct(value: float) -> str:
        return 'n/a' if value != value else f'{100 * value:.2f} %'

    return (f'layout: {pct(towers)} of the points more than {TOWER_HEIGHT:g} m above the road within '
            f'{TOWER_RADIUS:g} m of the path (towers), {pct(isolated)} isolated (no other point within '
            f'{ISOLATED_DISTANCE:g} m); scored in {seconds:.1f} s, not counted in the time above')


@console_main('gdm_imagine')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gdm_imagine``; returns the exit status (2 on a user error, 130 when interrupted)."""
    args = _parser().parse_args(argv)
    try:
        print(run(args))
    except KeyboardInterrupt as exc:
        print(f'gdm_imagine: interrupted{f": {exc}" if str(exc) else ""}', file=sys.stderr)
        return 128 + signal.SIGINT
    return 0


if __name__ == '__main__':
    sys.exit(main())
