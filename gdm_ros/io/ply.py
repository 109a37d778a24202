"""PLY point clouds: write binary little-endian ``x y z`` float32 plus float32 fields; read the common variants.

Reading accepts ``ascii``, ``binary_little_endian`` and ``binary_big_endian``, every scalar property type of the
PLY spec (``char uchar short ushort int uint float double`` and their ``int8 ... float64`` aliases), and other
elements (faces, edges) before or after the vertices: fixed-size ones are skipped in binary files; a binary element
with list properties before the vertex element is walked row by row. Anything malformed raises
:class:`~gdm_ros.errors.DataFormatError` naming the file.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Iterable

import numpy as np

from gdm_ros.errors import DataFormatError

_TYPES = {
    'char': 'i1', 'int8': 'i1', 'uchar': 'u1', 'uint8': 'u1',
    'short': 'i2', 'int16': 'i2', 'ushort': 'u2', 'uint16': 'u2',
    'int': 'i4', 'int32': 'i4', 'uint': 'u4', 'uint32': 'u4',
    'float': 'f4', 'float32': 'f4', 'double': 'f8', 'float64': 'f8',
}
#: PLY format -> numpy byte order of its binary data ('' for ascii, which has none)
_FORMATS = {'ascii': '', 'binary_little_endian': '<', 'binary_big_endian': '>'}
#: digits reserved for the vertex count of a streamed file (its header keeps this size while the count grows)
_COUNT_WIDTH = 19
_COPY_CHUNK = 1 << 20


@dataclass
class _Element:
    name: str
    count: int
    props: list[tuple[str, str]]            # (name, dtype code) of scalar properties
    lists: list[tuple[str, str, str]]       # (name, count dtype, item dtype) of list properties
    order: list[str]                        # property names in file order


def write_ply(path: str | Path, points: np.ndarray, fields: dict[str, np.ndarray] | None = None) -> None:
    """Write ``points`` (N, 3) as a binary little-endian PLY with x y z float32 and float32 ``fields``.

    Raises:
        DataFormatError: wrong shapes, a field name that is not a plain identifier, or the file cannot be written.
    """
    path = Path(path)
    fields = dict(fields or {})
    names = _field_names(path, fields)
    data = _records(path, points, fields, names)
    try:
        with open(path, 'wb') as fh:
            fh.write(_header(len(data), names))
            fh.write(data.tobytes())
    except OSError as exc:
        raise DataFormatError(path, f'cannot write: {exc.strerror}') from exc


class PlyStreamWriter:
    """A binary little-endian PLY (x y z float32 plus float32 fields) that grows by :meth:`append`.

    After every append the file on disk is a valid, complete-so-far PLY: the vertex data is written first, then
    the header is rewritten in place with the new count, then both are flushed to the operating system, so a run
    stopped by Ctrl-C or ``kill -9`` leaves a file every PLY reader opens (a kill between the two writes leaves
    rows past the declared count, which readers ignore). The header keeps a fixed length while the count grows:
    the count is written in its plain form (no leading zeros or spaces, which some readers would take for octal
    or split badly) and the comment line before it is padded with trailing spaces to absorb the digits the count
    does not use yet.

    :meth:`close` after a complete run compacts the header (drops the padding), so the file is byte for byte the
    one :func:`write_ply` writes for the same points. That copies the vertex data once into a sibling temporary
    file which then replaces the original (the file stays valid throughout; the disk briefly holds two copies).
    Leaving the ``with`` block by an exception closes without compacting: the file is valid as it is.
    """

    def __init__(self, path: str | Path, fields: tuple[str, ...] = ()) -> None:
        """Create (truncate) ``path`` and write the header of an empty cloud.

        Args:
            path: the PLY to write.
            fields: names of the float32 vertex properties after x y z, in file order.

        Raises:
            DataFormatError: a bad field name, or the file cannot be created.
        """
        self.path = Path(path)
        self.names = _field_names(self.path, dict.fromkeys(fields))
        self.count = 0
        try:
            self._fh: BinaryIO | None = open(self.path, 'wb')
        except OSError as exc:
            raise DataFormatError(self.path, f'cannot write: {exc.strerror}') from exc
        self._write(self._padded_header(), data=b'')

    def append(self, points: np.ndarray, fields: dict[str, np.ndarray] | None = None) -> None:
        """Append vertices and leave a valid file with the new count.

        Args:
            points: (N, 3) coordinates (stored as float32).
            fields: one (N,) array per field named at construction, no others.

        Raises:
            DataFormatError: wrong shapes or field names, a closed writer, or the file cannot be written.
        """
        fields = dict(fields or {})
        if set(fields) != set(self.names[3:]):
            raise DataFormatError(self.path, f'append needs the fields {list(self.names[3:])}, got {list(fields)}')
        data = _records(self.path, points, fields, self.names)
        if len(data) + self.count >= 10 ** _COUNT_WIDTH:
            raise DataFormatError(self.path, f'more than {10 ** _COUNT_WIDTH - 1} vertices')
        self.count += len(data)
        self._write(self._padded_header(), data=data.tobytes())

    def close(self, compact: bool = True) -> None:
        """Finish the file; with ``compact`` its bytes equal :func:`write_ply`'s for the same points.

        Closing twice is a no-op.

        Raises:
            DataFormatError: the file cannot be closed or compacted (a failed compaction leaves the valid padded
                file in place and removes the temporary copy).
        """
        if self._fh is None:
            return
        fh, self._fh = self._fh, None
        try:
            fh.close()
        except OSError as exc:
            raise DataFormatError(self.path, f'cannot write: {exc.strerror}') from exc
        if compact:
            self._compact()

    def __enter__(self) -> 'PlyStreamWriter':
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None,
                 ) -> None:
        self.close(compact=exc_type is None)

    def _padded_header(self) -> bytes:
        return _header(self.count, self.names, pad=_COUNT_WIDTH - len(str(self.count)))

    def _write(self, header: bytes, data: bytes) -> None:
        if self._fh is None:
            raise DataFormatError(self.path, 'the writer is closed')
        try:
            self._fh.seek(0, os.SEEK_END)
            self._fh.write(data)
            self._fh.flush()  # the rows reach the OS before the header that counts them
            self._fh.seek(0)
            self._fh.write(header)  # same length every time: only the count and the padding change
            self._fh.flush()
        except OSError as exc:
            raise DataFormatError(self.path, f'cannot write: {exc.strerror}') from exc

    def _compact(self) -> None:
        body = len(self._padded_header())
        final = _header(self.count, self.names)
        if len(final) == body:
            return
        tmp = self.path.with_name(f'.{self.path.name}.{os.getpid()}.tmp')
        try:
            with open(self.path, 'rb', buffering=0) as src, open(tmp, 'wb', buffering=0) as dst:
                dst.write(final)
                src.seek(body)
                remaining = self.count * 4 * len(self.names)
                buf = memoryview(bytearray(_COPY_CHUNK))  # one small buffer: the copy must not cost a tile's memory
                while remaining > 0:  # only the declared rows: a killed append's tail is not copied
                    n = src.readinto(buf[:min(remaining, _COPY_CHUNK)])
                    if not n:
                        raise OSError(0, 'the file is shorter than its header says')
                    _write_all(dst, buf[:n])
                    remaining -= n
            os.replace(tmp, self.path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise DataFormatError(self.path, f'complete, but its header could not be compacted: '
                                             f'{exc.strerror}') from exc


def write_ply_chunks(path: Path, chunks: Iterable[tuple[np.ndarray, np.ndarray]], count: int) -> Path:
    """Write ``count`` vertices, streamed as ``(points, confidence)`` chunks, as a new PLY (x y z confidence) at
    ``path``, creating its folder; its bytes are :func:`write_ply`'s for the same points.

    The file appears under ``path`` only once it is complete. The rows go to a hidden temporary file beside it
    (``.<name>.<pid>.tmp``), which is fsynced and then renamed to ``path`` (atomic in one folder; without the
    fsync a power loss could leave the final name on an empty file). Any failure (a full disk, a file size limit,
    chunks that do not hold ``count`` vertices) removes the temporary file: a failed save leaves nothing that
    reads as a map, and nothing named like one. The count is known up front, so the header is written once, in
    its final form, and the disk never holds the map twice.

    Args:
        path: the PLY to write (replaced if it exists).
        chunks: (P, 3) points and (P,) confidence, chunk by chunk.
        count: the vertices the chunks hold in all.

    Returns:
        ``path``.

    Raises:
        DataFormatError: the folder cannot be created, the file cannot be written, or the chunks do not hold
            ``count`` vertices; nothing of the file is left.
    """
    names = _field_names(path, {'confidence': None})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataFormatError(path, f'cannot create its folder ({exc.strerror or exc}); nothing was saved') from exc
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    try:
        with open(tmp, 'wb') as out:
            out.write(_header(count, names))
            written = 0
            for points, confidence in chunks:
                rows = _records(path, points, {'confidence': confidence}, names)
                written += len(rows)
                if written > count:
                    break
                out.write(rows.data)
            if written != count:
                raise DataFormatError(path, f'the map changed while it was saved ({written} points for a header of '
                                            f'{count}); nothing was saved')
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise DataFormatError(path, f'cannot write ({exc.strerror or exc}); nothing was saved') from exc
        raise
    return path


def _write_all(fh: BinaryIO, data: memoryview) -> None:
    """Write every byte of ``data`` to an unbuffered file (a raw write may write fewer)."""
    while len(data):
        written = fh.write(data)
        if not written:
            raise OSError(0, 'the disk accepted no more bytes')
        data = data[written:]


def _field_names(path: Path, fields: dict[str, Any]) -> list[str]:
    """Property names of the file, x y z first; the extra names must be plain identifiers."""
    for name in fields:
        if not name.isidentifier() or name in ('x', 'y', 'z'):
            raise DataFormatError(path, f'bad field name {name!r}')
    return ['x', 'y', 'z', *fields]


def _records(path: Path, points: np.ndarray, fields: dict[str, np.ndarray], names: list[str]) -> np.ndarray:
    """The vertex rows as a little-endian float32 structured array in the order of ``names``."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise DataFormatError(path, f'points must be an (N, 3) array, got shape {pts.shape}')
    for name, values in fields.items():
        if np.shape(values) != (len(pts),):
            raise DataFormatError(path, f'field {name!r} has shape {np.shape(values)}, expected ({len(pts)},)')
    data = np.empty(len(pts), dtype=np.dtype([(n, '<f4') for n in names]))
    data['x'], data['y'], data['z'] = pts[:, 0], pts[:, 1], pts[:, 2]
    for name in names[3:]:
        data[name] = fields[name]
    return data


def _header(count: int, names: list[str], pad: int = 0) -> bytes:
    """The header :func:`write_ply` writes; ``pad`` trailing spaces on its comment line keep a streamed one's size."""
    lines = ['ply', 'format binary_little_endian 1.0', 'comment written by gdm_ros' + ' ' * pad,
             f'element vertex {count}', *[f'property float {n}' for n in names], 'end_header']
    return ('\n'.join(lines) + '\n').encode('ascii')


def read_ply(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read the vertices of a PLY file.

    Returns:
        points (N, 3) float64 and a dict of the other vertex properties (their own dtype, native byte order).

    Raises:
        DataFormatError: missing file, not a PLY, a malformed header, no vertex x/y/z, or truncated data.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataFormatError(path, f'cannot read: {exc.strerror or exc}') from exc
    fmt, elements, body = _parse_header(path, raw)
    vertex = next((e for e in elements if e.name == 'vertex'), None)
    if vertex is None:
        raise DataFormatError(path, 'no "element vertex" in the header')
    missing = [c for c in 'xyz' if c not in dict(vertex.props)]
    if missing:
        raise DataFormatError(path, f'vertex element has no {"/".join(missing)} property')
    if fmt == 'ascii':
        table = _read_ascii(path, raw[body:], elements, vertex)
    else:
        table = _read_binary(path, raw, body, _FORMATS[fmt], elements, vertex)
    points = np.stack([table[c].astype(np.float64) for c in 'xyz'], axis=1)
    fields = {name: np.ascontiguousarray(table[name]).astype(table[name].dtype.newbyteorder('='))
              for name, _ in vertex.props if name not in ('x', 'y', 'z')}
    return points, fields


def _parse_header(path: Path, raw: bytes) -> tuple[str, list[_Element], int]:
    if not raw.startswith(b'ply'):
        raise DataFormatError(path, 'not a PLY file (no "ply" magic)')
    end = raw.find(b'end_header')
    if end < 0:
        raise DataFormatError(path, 'header has no "end_header" line')
    nl = raw.find(b'\n', end)
    body = len(raw) if nl < 0 else nl + 1
    try:
        lines = raw[:end].decode('ascii').splitlines()
    except UnicodeDecodeError as exc:
        raise DataFormatError(path, 'header is not ASCII') from exc
    fmt, elements = None, []
    for no, line in enumerate(lines[1:], start=2):
        tok = line.split()
        if not tok or tok[0] in ('comment', 'obj_info'):
            continue
        if tok[0] == 'format':
            if len(tok) < 2 or tok[1] not in _FORMATS:
                raise DataFormatError(path, f'unknown PLY format {line.strip()!r}', line=no)
            fmt = tok[1]
        elif tok[0] == 'element':
            if len(tok) != 3 or not tok[2].isdigit():
                raise DataFormatError(path, f'bad element line {line.strip()!r}', line=no)
            elements.append(_Element(tok[1], int(tok[2]), [], [], []))
        elif tok[0] == 'property':
            if not elements:
                raise DataFormatError(path, 'property before any element', line=no)
            el = elements[-1]
            if len(tok) == 5 and tok[1] == 'list':
                if tok[2] not in _TYPES or tok[3] not in _TYPES:
                    raise DataFormatError(path, f'unknown list types in {line.strip()!r}', line=no)
                el.lists.append((tok[4], _TYPES[tok[2]], _TYPES[tok[3]]))
                el.order.append(tok[4])
            elif len(tok) == 3 and tok[1] in _TYPES:
                el.props.append((tok[2], _TYPES[tok[1]]))
                el.order.append(tok[2])
            else:
                raise DataFormatError(path, f'bad property line {line.strip()!r}', line=no)
        else:
            raise DataFormatError(path, f'unexpected header line {line.strip()!r}', line=no)
    if fmt is None:
        raise DataFormatError(path, 'header has no "format" line')
    return fmt, elements, body


def _read_binary(path: Path, raw: bytes, offset: int, endian: str, elements: list[_Element],
                 vertex: _Element) -> np.ndarray:
    for el in elements:
        if el is vertex:
            if vertex.lists:
                raise DataFormatError(path, 'list properties in the vertex element are not supported')
            dtype = np.dtype([(n, endian + t) for n, t in el.props])
            need = dtype.itemsize * el.count
            if len(raw) - offset < need:
                raise DataFormatError(path, f'truncated: {el.count} vertices need {need} bytes, '
                                            f'{len(raw) - offset} present')
            return np.frombuffer(raw, dtype=dtype, count=el.count, offset=offset)
        offset = _skip_binary(path, raw, offset, endian, el)
    raise AssertionError('unreachable: vertex is one of the elements')  # pragma: no cover


def _skip_binary(path: Path, raw: bytes, offset: int, endian: str, el: _Element) -> int:
    """Offset just past element ``el`` (rows with list properties are walked one by one)."""
    types = dict(el.props)
    lists = {n: (c, t) for n, c, t in el.lists}
    if not lists:
        return offset + el.count * sum(np.dtype(t).itemsize for t in types.values())
    for _ in range(el.count):
        for name in el.order:
            if name in lists:
                ctype, itype = lists[name]
                if offset + np.dtype(ctype).itemsize > len(raw):
                    raise DataFormatError(path, f'truncated in element {el.name!r}')
                n = int(np.frombuffer(raw, endian + ctype, 1, offset)[0])
                offset += np.dtype(ctype).itemsize + n * np.dtype(itype).itemsize
            else:
                offset += np.dtype(types[name]).itemsize
    if offset > len(raw):
        raise DataFormatError(path, f'truncated in element {el.name!r}')
    return offset


def _read_ascii(path: Path, body: bytes, elements: list[_Element], vertex: _Element) -> np.ndarray:
    lines = body.decode('ascii', errors='replace').splitlines()
    row = 0
    for el in elements:
        if el is vertex:
            break
        row += el.count
    rows = [ln.split() for ln in lines[row:row + vertex.count]]
    if len(rows) < vertex.count:
        raise DataFormatError(path, f'truncated: {vertex.count} vertices declared, {len(rows)} lines present')
    if vertex.lists:
        raise DataFormatError(path, 'list properties in the vertex element are not supported')
    width = len(vertex.props)
    dtype = np.dtype([(n, t) for n, t in vertex.props])
    table = np.empty(vertex.count, dtype=dtype)
    try:
        values = np.array([[float(v) for v in r] for r in rows], dtype=np.float64).reshape(-1, width)
    except ValueError as exc:
        raise DataFormatError(path, f'vertex lines must hold {width} numbers: {exc}') from exc
    for k, (name, _) in enumerate(vertex.props):
        table[name] = values[:, k]
    return table
