"""The serialized-Path reader against rclpy's own (de)serialization, and on bytes cut short or crafted."""
from __future__ import annotations

import struct

import numpy as np
import pytest
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message

from gdm_ros.errors import PathError
from gdm_ros.ros.messages.path_cdr import UnsupportedEncoding, parse_path
from gdm_ros.ros.node.path_input import read_path
from gdm_ros.ros.messages.poses import from_path, to_path


def _random_path(n: int, seed: int = 0, frame: str = 'odom') -> Path:
    rng = np.random.default_rng(seed)
    stamps = np.sort(rng.integers(0, 2 ** 62, n))
    return to_path(rng.normal(size=(n, 3)) * 1e3, rng.normal(size=(n, 4)), stamps, frame_id=frame,
                   header_stamp=int(rng.integers(0, 2 ** 62)))


def _assert_same(raw: bytes) -> None:
    fast, slow = parse_path(raw), from_path(deserialize_message(raw, Path))
    np.testing.assert_array_equal(fast.positions, slow.positions)
    np.testing.assert_array_equal(fast.quaternions, slow.quaternions)
    np.testing.assert_array_equal(fast.stamps, slow.stamps)
    assert (fast.frame_id, fast.header_stamp) == (slow.frame_id, slow.header_stamp)


@pytest.mark.parametrize('n', [0, 1, 2, 3, 100, pytest.param(20_000, marks=pytest.mark.slow)])  # 20,000 poses: ~1 s
@pytest.mark.parametrize('frame', ['', 'map', 'odom_with_a_long_name'])
def test_reads_what_rclpy_writes(n, frame):
    _assert_same(serialize_message(_random_path(n, seed=n, frame=frame)))


def test_poses_with_frame_ids_of_different_lengths():
    """The uniform-stride shortcut does not apply: read pose by pose (every alignment case of a 4-byte string)."""
    msg = _random_path(9)
    for i, name in enumerate(['', 'a', 'ab', 'abc', 'abcd', 'abcde', 'abcdef', 'abcdefg', 'abcdefgh']):
        msg.poses[i].header.frame_id = name
    _assert_same(serialize_message(msg))


def test_non_finite_values_come_through():
    """Judging NaN is the track's job, not the reader's."""
    raw = serialize_message(to_path(np.array([[np.nan, np.inf, -np.inf]]), stamps=np.array([5])))
    assert np.isnan(parse_path(raw).positions[0, 0]) and np.isinf(parse_path(raw).positions[0, 1:]).all()


def _pack_path(order: str, double_align: int, kind: int, poses: list[tuple[int, str, list[float]]]) -> bytes:
    """A Path written by hand in the given byte order and float64 alignment (rclpy writes little-endian CDR)."""
    body = bytearray()

    def align(to: int) -> None:
        body.extend(b'\0' * (-len(body) % to))

    def header(stamp: int, frame: str) -> None:
        align(4)
        body.extend(struct.pack(order + 'iII', stamp // 10 ** 9, stamp % 10 ** 9, len(frame) + 1))
        body.extend(frame.encode() + b'\0')

    header(7 * 10 ** 9 + 3, 'map')
    align(4)
    body.extend(struct.pack(order + 'I', len(poses)))
    for stamp, frame, values in poses:
        header(stamp, frame)
        align(double_align)
        body.extend(struct.pack(order + '7d', *values))
    return struct.pack('>H', kind) + b'\0\0' + bytes(body)


@pytest.mark.parametrize('order, double_align, kind', [('>', 8, 0x0000), ('<', 8, 0x0001), ('>', 4, 0x0006),
                                                       ('<', 4, 0x0007)])
@pytest.mark.parametrize('frames', [['map', 'map', 'map'], ['map', 'a', 'longer']])
def test_byte_orders_and_cdr2_alignment(order, double_align, kind, frames):
    poses = [(10 ** 9 * (i + 1) + i, f, [i + 0.5, -i, 2.0, 0.0, 0.0, 0.0, 1.0]) for i, f in enumerate(frames)]
    path = parse_path(_pack_path(order, double_align, kind, poses))
    assert path.stamps.tolist() == [p[0] for p in poses]
    np.testing.assert_array_equal(path.positions, [p[2][:3] for p in poses])
    np.testing.assert_array_equal(path.quaternions, [p[2][3:] for p in poses])
    assert (path.frame_id, path.header_stamp) == ('map', 7 * 10 ** 9 + 3)


def test_little_endian_by_hand_matches_rclpy():
    """The hand-written layout above is the one rclpy writes (so the other byte orders test the real layout)."""
    poses = [(10 ** 9 * (i + 1), 'map', [i + 0.5, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0]) for i in range(3)]
    raw = _pack_path('<', 8, 0x0001, poses)
    msg = deserialize_message(raw, Path)
    assert [p.pose.position.x for p in msg.poses] == [0.5, 1.5, 2.5]
    _assert_same(raw)


@pytest.mark.parametrize('cut', [1, 3, 4, 10, 30, 60, 100])
def test_bytes_cut_short_are_refused(cut):
    raw = serialize_message(_random_path(3))
    with pytest.raises(PathError, match='cut short|no encapsulation'):
        parse_path(raw[:cut] if cut < 10 else raw[:-cut])


def test_a_pose_count_the_bytes_cannot_hold_is_refused_before_allocating():
    raw = bytearray(serialize_message(_random_path(0)))
    raw[-4:] = struct.pack('<I', 2 ** 31)  # two billion poses announced in a 24-byte message
    with pytest.raises(PathError, match='2147483648 poses'):
        parse_path(bytes(raw))


def test_unknown_encapsulation():
    raw = b'\x00\x0a' + serialize_message(_random_path(2))[2:]
    with pytest.raises(UnsupportedEncoding, match='0x000a'):
        parse_path(raw)
    with pytest.raises(PathError, match='rclpy could not read it either'):
        read_path(raw)
