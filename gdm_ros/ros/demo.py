"""gdm_demo (``make demo``): replay the shipped bag through imagine_node with the shipped model and score the map.

Everything runs in one process on real ROS 2 machinery: an ``imagine_node`` and a player node on one private
context and a single-threaded executor (as the node spins in use); the player publishes the bag's stored messages
(path, odometry, sparse returns) at ``--rate`` times the recorded speed, the node imagines the map tile by tile,
and at the end of the bag the node finishes the remaining path. The map is saved as PLY, drawn next to the ground
truth as a PNG, and scored (Chamfer distance, IoU at 6/4/2 m, and the plausibility metrics of
:func:`gdm_ros.metrics.plausibility` next to the ground truth's own values).
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
import typing
from pathlib import Path

import numpy as np

from gdm_ros.cli.common import console_main
from gdm_ros.errors import GdmError

REPO = Path(__file__).resolve().parents[2]


def demo_dir() -> Path:
    """The shipped demo folder: the source tree's ``bags/demo`` or the installed ``share/gdm_ros/bags/demo``.

    Raises:
        GdmError: neither exists.
    """
    candidates = [REPO / 'bags' / 'demo', Path(sys.prefix) / 'share' / 'gdm_ros' / 'bags' / 'demo']
    for c in candidates:
        if (c / 'bag' / 'metadata.yaml').is_file():
            return c
    raise GdmError('the demo bag is missing (looked in ' + ', '.join(map(str, candidates))
                   + '); regenerate it with `make demo-bag`')


def run_demo(folder: Path, out: Path, rate: float, mode: int, checkpoint: str, timeout: float) -> dict:
    """Replay ``folder/bag`` into imagine_node; returns the metrics and file names.

    Raises:
        GdmError: bad bag, checkpoint or parameters, or the node produced no map in time.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from gdm_ros.config import VehicleConfig
    from gdm_ros.evaluation.figures import top_views
    from gdm_ros.metrics import evaluate, plausibility
    from gdm_ros.ros.bags.bagio import bag_info
    from gdm_ros.ros.bags.demo_bag import load_ground_truth
    from gdm_ros.ros.node.imagine_node import ImagineNode
    from gdm_ros.ros.bags.replay import ReplayOptions, Replayer

    bag = folder / 'bag'
    gt = load_ground_truth(folder / 'ground_truth.npz')
    info = bag_info(bag)
    ground_offset = float(info.custom.get('gdm_ros.ground_offset', '1.73'))
    out.mkdir(parents=True, exist_ok=True)
    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    # one thread, as imagine_node spins in use (gdm_ros/ros/node/spin.py): executor threads that wait for the GIL
    # took it from the model's worker between torch calls, and tiles took 2-18 s instead of 0.1 s
    executor = SingleThreadedExecutor(context=context)
    nodes = []
    try:
        overrides = [Parameter('mode', value=mode), Parameter('ground_offset', value=ground_offset),
                     Parameter('output_dir', value=str(out)), Parameter('checkpoint', value=checkpoint)]
        node = ImagineNode(context=context, parameter_overrides=overrides)
        player = rclpy.create_node('gdm_demo_player', context=context)
        nodes += [node, player]
        for n in nodes:
            executor.add_node(n)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        replayer = Replayer(player, bag, ReplayOptions(rate=rate, delay=0.5))
        print(f'replaying {bag} ({info.duration_s:.0f} s of driving) at {rate:g}x into imagine_node, Mode {mode}')
        t0 = time.perf_counter()
        replayer.start()
        if not replayer.wait(timeout):
            raise GdmError(f'the replay did not finish within {timeout:.0f} s')
        if replayer.error is not None:
            raise GdmError(f'replay failed: {replayer.error}')
        _wait_until_settled(node)
        if not node.finish(timeout=timeout):
            raise GdmError(f'imagine_node did not finish the map within {timeout:.0f} s')
        seconds = time.perf_counter() - t0
        ply = node.save_map(out)
        points, _ = node.session.snapshot()
    finally:
        executor.shutdown(timeout_sec=2.0)
        for n in nodes:
            n.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)
    if not len(points):
        raise GdmError('imagine_node produced an empty map')
    metrics = evaluate(gt, points)
    positions = _path_positions(bag)
    vehicle = VehicleConfig()
    scores = {name: plausibility(cloud, positions, ground_offset, gt, half_width=vehicle.half_width,
                                 height=vehicle.height) for name, cloud in (('imagined', points), ('truth', gt))}
    png = top_views(out / 'demo_top_view.png', gt, {f'imagined (Mode {mode})': points}, positions, ground_offset,
                    'gdm_ros demo: ground truth vs imagined map', sparse=_sparse_returns(bag))
    return {'ply': ply, 'png': png, 'points': len(points), 'seconds': seconds, 'plausibility': scores, **metrics}


def plausibility_lines(scores: dict) -> list[str]:
    """The imagined map's plausibility and layout metrics beside the ground truth's own, one line each."""
    from gdm_ros.metrics import ISOLATED_DISTANCE, LATERAL_ABOVE_ROAD, TOWER_HEIGHT, TOWER_RADIUS

    ours, truth = scores['imagined'], scores['truth']

    def pct(value: float, digits: int = 1) -> str:
        return 'n/a' if value != value else f'{100 * value:.{digits}f} %'

    def metres(value: float | None) -> str:
        return 'n/a' if value is None or value != value else f'{value:.2f} m'

    rows = [('inside the driven volume', pct(ours.swept_volume), pct(truth.swept_volume)),
            ('on the road, of the points within 3 m of the path', pct(ours.road_share), pct(truth.road_share)),
            ('more than 3 m above the road', pct(ours.above_3m), pct(truth.above_3m)),
            ('height bands <-0.5 / +-0.5 / 0.5-3 / 3-10 / >10 m',
             ' / '.join(f'{100 * v:.0f}' for v in ours.height_bands) + ' %',
             ' / '.join(f'{100 * v:.0f}' for v in truth.height_bands) + ' %')]
    rows += [(f'more than {TOWER_HEIGHT:g} m above the road within {TOWER_RADIUS:g} m of the path (towers)',
              pct(ours.towers_share, 2), pct(truth.towers_share, 2)),
             (f'isolated: no other point within {ISOLATED_DISTANCE:g} m',
              pct(ours.isolated_share, 2), pct(truth.isolated_share, 2)),
             (f'lateral distance to the ground truth of the points more than {LATERAL_ABOVE_ROAD:g} m above the '
              'road (1-D Wasserstein)', metres(ours.lateral_w1), metres(truth.lateral_w1))]
    lines = [f'{name}: {a} (ground truth {b})' for name, a, b in rows]
    lines.append(f'height distance to the ground truth (1-D Wasserstein): {metres(ours.height_w1)}')
    return lines


def _wait_until_settled(node, quiet: float = 1.0, timeout: float = 30.0) -> None:
    """Wait until the node's track has not grown for ``quiet`` seconds: the last published messages may still
    be in the executor's queue when the player is done."""
    deadline = time.monotonic() + timeout
    last, since = -1.0, time.monotonic()
    while time.monotonic() < deadline:
        length = node.session.track.length
        if length != last:
            last, since = length, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return
        time.sleep(0.05)


def _path_positions(bag: Path) -> np.ndarray:
    """The drive's positions from the bag's /odom messages (the path the metrics and the picture use)."""
    from nav_msgs.msg import Odometry

    from gdm_ros.ros.bags.bagio import deserialize, iter_messages

    positions = [typing.cast(Odometry, deserialize(msg)).pose.pose.position for msg in iter_messages(bag, ['/odom'])]
    return np.array([[p.x, p.y, p.z] for p in positions])


def _sparse_returns(bag: Path) -> np.ndarray:
    """All of the bag's /sparse_points returns (N x 3, in the map frame the demo bag stores them in), for the
    picture."""
    from sensor_msgs.msg import PointCloud2

    from gdm_ros.ros.bags.bagio import deserialize, iter_messages
    from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2

    clouds = [from_pointcloud2(typing.cast(PointCloud2, deserialize(msg)))[0]
              for msg in iter_messages(bag, ['/sparse_points'])]
    return np.concatenate(clouds) if clouds else np.empty((0, 3))


@console_main('gdm_demo')
def main(argv: list[str] | None = None) -> int:
    """Entry point of ``gdm_demo``; returns the exit status (2 on a user error)."""
    p = argparse.ArgumentParser(prog='gdm_demo', description=__doc__.split('\n')[0])
    p.add_argument('--demo', type=Path, default=None, help='demo folder with bag/ and ground_truth.npz')
    p.add_argument('--out', type=Path, default=Path('out') / 'demo', help='where the PLY and PNG go')
    p.add_argument('--rate', type=float, default=2.0,
                   help='replay speed factor (default 2: about 14 m/s, which the node keeps up with in Mode 3)')
    p.add_argument('--mode', type=int, default=3, choices=[1, 2, 3], help='imagination mode (default 3)')
    p.add_argument('--checkpoint', default='', help="denoiser checkpoint ('' = the shipped one)")
    p.add_argument('--timeout', type=float, default=300.0, help='give up after this many seconds')
    args = p.parse_args(argv)
    result = run_demo(args.demo or demo_dir(), args.out, args.rate, args.mode, args.checkpoint, args.timeout)
    print(f"imagined {result['points']:,} points in {result['seconds']:.1f} s (replay at {args.rate:g}x included)")
    print(f"Chamfer distance {result['cd']:.2f} m; IoU 6 m {100 * result['iou_6']:.1f} %, "
          f"4 m {100 * result['iou_4']:.1f} %, 2 m {100 * result['iou_2']:.1f} %")
    print('\n'.join(plausibility_lines(result['plausibility'])))
    print(f"map: {result['ply']}\npicture: {result['png']}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
