"""PLY writing and reading: round trip, other writers' variants, and malformed files."""
from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest

from gdm_ros.errors import DataFormatError
from gdm_ros.io.ply import PlyStreamWriter, read_ply, write_ply


def test_round_trip_binary_little_endian(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-100, 100, (1000, 3))
    conf = rng.uniform(0, 1, 1000).astype(np.float32)
    f = tmp_path / 'm.ply'
    write_ply(f, pts, {'confidence': conf})
    head = f.read_bytes()[:200]
    assert b'format binary_little_endian 1.0' in head and b'property float confidence' in head
    back, fields = read_ply(f)
    assert back.dtype == np.float64 and np.allclose(back, pts.astype(np.float32))
    assert np.array_equal(fields['confidence'], conf)
    assert f.stat().st_size == len(head.split(b'end_header\n')[0]) + len(b'end_header\n') + 1000 * 16


def test_empty_cloud_round_trip(tmp_path):
    write_ply(tmp_path / 'e.ply', np.zeros((0, 3)))
    pts, fields = read_ply(tmp_path / 'e.ply')
    assert pts.shape == (0, 3) and fields == {}


def test_ascii_with_colours_and_doubles(tmp_path):
    f = tmp_path / 'a.ply'
    f.write_text('ply\nformat ascii 1.0\ncomment x\nelement vertex 2\nproperty double x\nproperty double y\n'
                 'property double z\nproperty uchar red\nproperty uint8 green\nelement face 1\n'
                 'property list uchar int vertex_indices\nend_header\n'
                 '1.5 2.5 3.5 255 0\n-1 -2 -3 10 20\n3 0 1 0\n')
    pts, fields = read_ply(f)
    assert np.allclose(pts, [[1.5, 2.5, 3.5], [-1, -2, -3]])
    assert fields['red'].dtype == np.uint8 and fields['red'].tolist() == [255, 10]


def test_big_endian_with_face_element_first(tmp_path):
    f = tmp_path / 'b.ply'
    header = ('ply\nformat binary_big_endian 1.0\nelement face 2\nproperty list uchar int vertex_indices\n'
              'element vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty short i\n'
              'end_header\n').encode()
    faces = b''.join(bytes([3]) + np.array([0, 1, 2], '>i4').tobytes() for _ in range(2))
    verts = np.array([(1, 2, 3, -7), (4, 5, 6, 8), (7, 8, 9, 9)],
                     dtype=[('x', '>f4'), ('y', '>f4'), ('z', '>f4'), ('i', '>i2')])
    f.write_bytes(header + faces + verts.tobytes())
    pts, fields = read_ply(f)
    assert np.allclose(pts, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    assert fields['i'].tolist() == [-7, 8, 9]


@pytest.mark.parametrize('content, match', [
    (b'not a ply at all', 'magic'),
    (b'ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n', 'end_header'),
    (b'ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\n'
     b'end_header\n' + bytes(16), 'no z'),
    (b'ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\n'
     b'property float z\nend_header\n' + bytes(12), 'truncated'),
    (b'ply\nformat foo 1.0\nelement vertex 0\nend_header\n', 'format'),
    (b'ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n'
     b'end_header\n1 2 zebra\n', 'numbers'),
    (b'ply\nformat ascii 1.0\nelement vertex 1\nproperty quaternion q\nend_header\n', 'property'),
])
def test_malformed_files_raise_data_format_error(tmp_path, content, match):
    f = tmp_path / 'bad.ply'
    f.write_bytes(content)
    with pytest.raises(DataFormatError, match=match) as info:
        read_ply(f)
    assert 'bad.ply' in str(info.value)


def test_missing_file_and_bad_write_arguments(tmp_path):
    with pytest.raises(DataFormatError, match='cannot read'):
        read_ply(tmp_path / 'nope.ply')
    with pytest.raises(DataFormatError, match='shape'):
        write_ply(tmp_path / 'w.ply', np.zeros((3, 2)))
    with pytest.raises(DataFormatError, match='field'):
        write_ply(tmp_path / 'w.ply', np.zeros((3, 3)), {'confidence': np.zeros(2)})


def _plain_parse(raw: bytes) -> tuple[int, np.ndarray]:
    """A reader that shares no code with gdm_ros: whitespace tokens, int() count, float32 rows."""
    head, _, body = raw.partition(b'end_header\n')
    count, props = None, []
    for line in head.decode('ascii').splitlines():
        tok = line.split()
        if tok[:2] == ['element', 'vertex']:
            count = int(tok[2])
        elif tok[:2] == ['property', 'float']:
            props.append(tok[2])
    assert count is not None
    return count, np.frombuffer(body, dtype=[(p, '<f4') for p in props], count=count)


def _tiles(n_tiles=4, seed=1):
    rng = np.random.default_rng(seed)
    # sizes cross digit boundaries of the count (9 -> 10 -> 1000s) so the header padding changes width
    sizes = [9, 1, 990, 7][:n_tiles]
    return [(rng.uniform(-50, 50, (k, 3)), rng.uniform(0, 1, k).astype(np.float32)) for k in sizes]


def test_stream_writer_leaves_a_valid_file_after_every_append(tmp_path):
    f = tmp_path / 's.ply'
    tiles = _tiles()
    with PlyStreamWriter(f, ('confidence',)) as writer:
        pts, fields = read_ply(f)
        assert pts.shape == (0, 3) and fields['confidence'].shape == (0,)
        header_size = len(f.read_bytes())
        done = 0
        for points, conf in tiles:
            writer.append(points, {'confidence': conf})
            done += len(points)
            raw = f.read_bytes()
            # the header keeps its size: only the count and the comment's padding change
            assert raw.index(b'end_header\n') + len(b'end_header\n') == header_size
            assert b'element vertex %d\n' % done in raw  # plain count: no leading zeros or spaces
            back, fields = read_ply(f)
            assert len(back) == done == writer.count
            count, rows = _plain_parse(raw)
            assert count == done and np.array_equal(rows['confidence'], fields['confidence'])
    joined = np.concatenate([p for p, _ in tiles])
    back, fields = read_ply(f)
    np.testing.assert_array_equal(back, joined.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(fields['confidence'], np.concatenate([c for _, c in tiles]))


@pytest.mark.parametrize('n_tiles', [0, 1, 4])
def test_closed_stream_is_byte_identical_to_write_ply(tmp_path, n_tiles):
    tiles = _tiles(n_tiles)
    with PlyStreamWriter(tmp_path / 's.ply', ('confidence',)) as writer:
        for points, conf in tiles:
            writer.append(points, {'confidence': conf})
    points = np.concatenate([p for p, _ in tiles]) if tiles else np.zeros((0, 3))
    conf = np.concatenate([c for _, c in tiles]) if tiles else np.zeros(0, np.float32)
    write_ply(tmp_path / 'w.ply', points, {'confidence': conf})
    assert (tmp_path / 's.ply').read_bytes() == (tmp_path / 'w.ply').read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['s.ply', 'w.ply']  # no temporary left behind


def test_stream_left_by_an_exception_stays_valid_and_uncompacted(tmp_path):
    f = tmp_path / 's.ply'
    points, conf = _tiles(1)[0]
    with pytest.raises(KeyboardInterrupt):
        with PlyStreamWriter(f, ('confidence',)) as writer:
            writer.append(points, {'confidence': conf})
            raise KeyboardInterrupt
    assert b'comment written by gdm_ros ' in f.read_bytes()  # still the padded streaming header
    assert len(read_ply(f)[0]) == len(points)


def test_rows_past_the_count_are_ignored_and_not_compacted_in(tmp_path):
    """A kill between an append's rows and its header leaves extra rows; readers and close() ignore them."""
    f = tmp_path / 's.ply'
    points, conf = _tiles(1)[0]
    writer = PlyStreamWriter(f, ('confidence',))
    writer.append(points, {'confidence': conf})
    with open(f, 'ab') as fh:
        fh.write(bytes(16 * 3 + 5))  # three rows and a torn one the header does not count yet
    assert len(read_ply(f)[0]) == len(points) and _plain_parse(f.read_bytes())[0] == len(points)
    writer.close()
    write_ply(tmp_path / 'w.ply', points, {'confidence': conf})
    assert f.read_bytes() == (tmp_path / 'w.ply').read_bytes()


@pytest.mark.multiprocess
def test_stream_killed_with_sigkill_leaves_a_readable_file(tmp_path):
    f = tmp_path / 'killed.ply'
    script = (
        'import os, signal, numpy as np\n'
        'from gdm_ros.io.ply import PlyStreamWriter\n'
        f'w = PlyStreamWriter({str(f)!r}, ("confidence",))\n'
        'for k in range(5):\n'
        '    w.append(np.full((1000, 3), float(k)), {"confidence": np.zeros(1000, np.float32)})\n'
        'os.kill(os.getpid(), signal.SIGKILL)\n')
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    pts, _ = read_ply(f)
    assert len(pts) == 5000 and pts[-1, 0] == 4.0


def test_stream_writer_rejects_bad_use(tmp_path):
    with pytest.raises(DataFormatError, match='bad field name'):
        PlyStreamWriter(tmp_path / 'a.ply', ('x',))
    writer = PlyStreamWriter(tmp_path / 'b.ply', ('confidence',))
    with pytest.raises(DataFormatError, match='needs the fields'):
        writer.append(np.zeros((2, 3)), {'intensity': np.zeros(2)})
    with pytest.raises(DataFormatError, match='shape'):
        writer.append(np.zeros((2, 3)), {'confidence': np.zeros(3)})
    writer.close()
    writer.close()  # a second close is a no-op
    with pytest.raises(DataFormatError, match='closed'):
        writer.append(np.zeros((1, 3)), {'confidence': np.zeros(1)})
    with pytest.raises(DataFormatError, match='cannot write'):
        PlyStreamWriter(tmp_path / 'no' / 'such' / 'dir.ply')
