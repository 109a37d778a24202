"""PCD reading (sparse returns for gdm_imagine): ascii, binary, binary_compressed, NaN returns, bad files."""
from __future__ import annotations

import numpy as np
import pytest

from gdm_ros.errors import DataFormatError
from gdm_ros.io.pcd import lzf_decompress, read_pcd


def _header(fields, sizes, types, counts, n, data):
    return (f'# .PCD v0.7\nVERSION 0.7\nFIELDS {" ".join(fields)}\nSIZE {" ".join(map(str, sizes))}\n'
            f'TYPE {" ".join(types)}\nCOUNT {" ".join(map(str, counts))}\nWIDTH {n}\nHEIGHT 1\n'
            f'VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n').encode()


def test_ascii_drops_nan_returns(tmp_path):
    f = tmp_path / 'a.pcd'
    f.write_bytes(_header('x y z intensity'.split(), [4, 4, 4, 4], 'FFFF', [1] * 4, 3, 'ascii')
                  + b'1 2 3 0.5\nnan nan nan 0\n4 5 6 1\n')
    pts, fields = read_pcd(f)
    assert np.allclose(pts, [[1, 2, 3], [4, 5, 6]]) and np.allclose(fields['intensity'], [0.5, 1])


def test_binary_with_padding_field(tmp_path):
    rec = np.array([(1.0, 2.0, 3.0, 0, 7), (4.0, 5.0, 6.0, 0, 8)],
                   dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('_', '<u1', (4,)), ('ring', '<u2')])
    f = tmp_path / 'b.pcd'
    f.write_bytes(_header(['x', 'y', 'z', '_', 'ring'], [4, 4, 4, 1, 2], 'FFFUU', [1, 1, 1, 4, 1], 2, 'binary')
                  + rec.tobytes())
    pts, fields = read_pcd(f)
    assert np.allclose(pts, [[1, 2, 3], [4, 5, 6]]) and fields['ring'].tolist() == [7, 8]
    assert '_' not in fields


def _lzf_literals(data: bytes) -> bytes:
    """An LZF stream of literal runs only (valid liblzf output, just not compressed)."""
    return b''.join(bytes([len(data[i:i + 32]) - 1]) + data[i:i + 32] for i in range(0, len(data), 32))


def test_lzf_back_references():
    stream = bytes([2]) + b'abc' + bytes([7 << 5, 0, 2])  # 'abc', then copy 9 bytes from 3 back (overlapping)
    assert lzf_decompress(stream, 12) == b'abcabcabcabc'
    with pytest.raises(DataFormatError):
        lzf_decompress(bytes([1 << 5, 200]), 3)


def test_binary_compressed(tmp_path):
    pts = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9], [np.nan, 0, 0]], dtype='<f4')
    columns = b''.join(np.ascontiguousarray(pts[:, k]).tobytes() for k in range(3))
    packed = _lzf_literals(columns)
    f = tmp_path / 'c.pcd'
    f.write_bytes(_header(list('xyz'), [4, 4, 4], 'FFF', [1, 1, 1], 4, 'binary_compressed')
                  + np.array([len(packed), len(columns)], '<u4').tobytes() + packed)
    got, _ = read_pcd(f)
    assert np.allclose(got, pts[:3])


@pytest.mark.parametrize('content, match', [
    (b'\x89PNG\r\n\x1a\n', 'not a PCD'),
    (b'hello', 'not a PCD'),
    (_header(list('xy'), [4, 4], 'FF', [1, 1], 1, 'ascii') + b'1 2\n', "no 'z'"),
    (_header(list('xyz'), [4, 4, 4], 'FFF', [1, 1, 1], 3, 'binary') + bytes(12), 'truncated'),
    (_header(list('xyz'), [4, 4, 4], 'FFF', [1, 1, 1], 1, 'zstd'), 'unsupported DATA'),
    (_header(list('xyz'), [4, 4], 'FFF', [1, 1, 1], 1, 'ascii'), 'different lengths'),
])
def test_malformed_pcd(tmp_path, content, match):
    f = tmp_path / 'bad.pcd'
    f.write_bytes(content)
    with pytest.raises(DataFormatError, match=match) as info:
        read_pcd(f)
    assert 'bad.pcd' in str(info.value)
