"""Reading PCL ``.pcd`` point clouds (for sparse returns given to ``gdm_imagine``).

Supports ``DATA ascii``, ``binary`` and ``binary_compressed`` (LZF, decompressed here in pure Python, fine for the
sparse clouds this is meant for), fields of any ``SIZE``/``TYPE``/``COUNT``, organised clouds (``HEIGHT > 1``) and
drops points with non-finite x, y or z (PCL writes NaN for missing returns). Malformed files raise
:class:`~gdm_ros.errors.DataFormatError` naming the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gdm_ros.errors import DataFormatError

_KINDS = {'F': 'f', 'I': 'i', 'U': 'u'}


def read_pcd(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read a PCD file.

    Returns:
        points (N, 3) float64 (non-finite points dropped) and the other single-count fields of those points.

    Raises:
        DataFormatError: missing file, malformed header, no x/y/z fields, unsupported data or truncated data.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataFormatError(path, f'cannot read: {exc.strerror or exc}') from exc
    header, offset = _header(path, raw)
    names = header['FIELDS']
    sizes = [int(v) for v in header.get('SIZE', [])]
    types = header.get('TYPE', [])
    counts = [int(v) for v in header.get('COUNT', ['1'] * len(names))]
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise DataFormatError(path, 'FIELDS, SIZE, TYPE and COUNT have different lengths')
    dtype_fields = []
    for name, size, kind, count in zip(names, sizes, types, counts):
        if kind not in _KINDS or size not in (1, 2, 4, 8) or (kind == 'F' and size not in (4, 8)):
            raise DataFormatError(path, f'unsupported field {name!r}: TYPE {kind} SIZE {size}')
        code = f'<{_KINDS[kind]}{size}'
        dtype_fields.append((name, code, (count,)) if count != 1 else (name, code))
    for c in 'xyz':
        if c not in names:
            raise DataFormatError(path, f'no {c!r} field (FIELDS {" ".join(names)})')
    dtype = np.dtype(dtype_fields)
    n = _int(path, header, 'POINTS') if 'POINTS' in header else _int(path, header, 'WIDTH') * _int(
        path, header, 'HEIGHT')
    data = header['DATA'][0] if header.get('DATA') else ''
    if data == 'ascii':
        table = _ascii(path, raw[offset:], dtype, n)
    elif data == 'binary':
        if len(raw) - offset < n * dtype.itemsize:
            raise DataFormatError(path, f'truncated: {n} points need {n * dtype.itemsize} bytes')
        table = np.frombuffer(raw, dtype=dtype, count=n, offset=offset)
    elif data == 'binary_compressed':
        table = _compressed(path, raw[offset:], dtype, n)
    else:
        raise DataFormatError(path, f'unsupported DATA {data!r} (ascii, binary, binary_compressed)')
    points = np.stack([table[c].astype(np.float64).reshape(n) for c in 'xyz'], axis=1)
    finite = np.isfinite(points).all(axis=1)
    fields = {name: np.array(table[name][finite]) for name, count in zip(names, counts)
              if name not in ('x', 'y', 'z') and count == 1}
    return points[finite], fields


def _header(path: Path, raw: bytes) -> tuple[dict[str, list[str]], int]:
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        nl = raw.find(b'\n', offset)
        if nl < 0:
            raise DataFormatError(path, 'header has no DATA line (not a PCD file?)')
        try:
            line = raw[offset:nl].decode('ascii').strip()
        except UnicodeDecodeError as exc:
            raise DataFormatError(path, 'header is not ASCII (not a PCD file?)') from exc
        offset = nl + 1
        if not line or line.startswith('#'):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == 'DATA':
            break
    if 'FIELDS' not in header:
        raise DataFormatError(path, 'header has no FIELDS line')
    return header, offset


def _int(path: Path, header: dict[str, list[str]], key: str) -> int:
    try:
        return int(header[key][0])
    except (KeyError, IndexError, ValueError) as exc:
        raise DataFormatError(path, f'header {key} is missing or not an integer') from exc


def _names(dtype: np.dtype) -> tuple[str, ...]:
    """The field names of a structured dtype (every table here is one)."""
    return dtype.names or ()


def _ascii(path: Path, body: bytes, dtype: np.dtype, n: int) -> np.ndarray:
    lines = body.decode('ascii', errors='replace').split('\n')
    rows = [r.split() for r in lines if r.strip()][:n]
    width = sum(int(np.prod(dtype[name].shape)) for name in _names(dtype))
    if len(rows) < n:
        raise DataFormatError(path, f'truncated: {n} points declared, {len(rows)} lines present')
    try:
        values = np.array([[float(v) for v in r] for r in rows], dtype=np.float64).reshape(n, width)
    except ValueError as exc:
        raise DataFormatError(path, f'point lines must hold {width} numbers') from exc
    table = np.empty(n, dtype=dtype)
    col = 0
    for name in _names(dtype):
        k = int(np.prod(dtype[name].shape)) if dtype[name].shape else 1
        table[name] = values[:, col:col + k].reshape(table[name].shape)
        col += k
    return table


def _compressed(path: Path, body: bytes, dtype: np.dtype, n: int) -> np.ndarray:
    if len(body) < 8:
        raise DataFormatError(path, 'truncated compressed data')
    packed, unpacked = (int(v) for v in np.frombuffer(body, '<u4', 2))
    if unpacked != n * dtype.itemsize or len(body) < 8 + packed:
        raise DataFormatError(path, 'compressed data sizes do not match the header')
    flat = lzf_decompress(body[8:8 + packed], unpacked, path)
    # binary_compressed stores each field for all points, one field after the other.
    table = np.empty(n, dtype=dtype)
    start = 0
    for name in _names(dtype):
        sub = dtype[name]
        size = sub.itemsize * n
        table[name] = np.frombuffer(flat, dtype=sub.base, count=n * max(1, int(np.prod(sub.shape))),
                                    offset=start).reshape(table[name].shape)
        start += size
    return table


def lzf_decompress(data: bytes, size: int, path: Path | str = '<lzf>') -> bytes:
    """Decompress an LZF block (liblzf format, as PCL uses) into exactly ``size`` bytes.

    Raises:
        DataFormatError: the stream is corrupt.
    """
    out = bytearray(size)
    i = o = 0
    n = len(data)
    while i < n:
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # a literal run of ctrl + 1 bytes
            run = ctrl + 1
            if i + run > n or o + run > size:
                raise DataFormatError(path, 'corrupt compressed data (literal run overflows)')
            out[o:o + run] = data[i:i + run]
            i += run
            o += run
            continue
        length = ctrl >> 5
        if length == 7:
            if i >= n:
                raise DataFormatError(path, 'corrupt compressed data (truncated length)')
            length += data[i]
            i += 1
        if i >= n:
            raise DataFormatError(path, 'corrupt compressed data (truncated reference)')
        ref = o - ((ctrl & 0x1F) << 8) - data[i] - 1
        i += 1
        length += 2
        if ref < 0 or o + length > size:
            raise DataFormatError(path, 'corrupt compressed data (bad back reference)')
        for _ in range(length):  # may overlap itself, so byte by byte
            out[o] = out[ref]
            o += 1
            ref += 1
    if o != size:
        raise DataFormatError(path, f'compressed data holds {o} bytes, header says {size}')
    return bytes(out)
