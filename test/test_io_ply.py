"""PLY writing and reading: round trip, other writers' variants, and malformed files."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import DataFormatError
from gdm_ros.io.ply import read_ply, write_ply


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
