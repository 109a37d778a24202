"""Numeric text tables of the KITTI family (poses, calibrations) parsed with line-exact errors.

KITTI files are whitespace-separated floats, one record a line. Errors name the file and the 1-based line so a
user can open the file at the bad record.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gdm_ros.errors import DataFormatError

#: Largest accepted deviation of R^T R from the identity. Real KITTI files round to 6 digits (about 2e-6); a
#: larger error means the matrix is not a rotation at all (scaled, sheared or a garbage line).
RIGID_TOLERANCE = 1e-3


def read_lines(path: str | Path) -> list[tuple[int, str]]:
    """Non-empty lines of a text file with their 1-based line numbers.

    Raises:
        DataFormatError: the file is missing, unreadable or not text.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError as exc:
        raise DataFormatError(path, 'file not found') from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFormatError(path, f'cannot read as text: {exc}') from exc
    return [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]


def parse_floats(path: Path, line_no: int, tokens: list[str], count: int) -> np.ndarray:
    """``count`` finite floats from ``tokens``.

    Raises:
        DataFormatError: wrong number of values, a value that is not a number, or a non-finite value.
    """
    if len(tokens) != count:
        raise DataFormatError(path, f'expected {count} numbers, got {len(tokens)}', line_no)
    try:
        values = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError as exc:
        raise DataFormatError(path, f'not a number: {exc}', line_no) from exc
    if not np.isfinite(values).all():
        raise DataFormatError(path, 'non-finite number (nan or inf)', line_no)
    return values


def to_rigid(path: Path, line_no: int, values: np.ndarray) -> np.ndarray:
    """A 4x4 rigid transform from 12 (row-major 3x4) or 16 (row-major 4x4) values.

    Raises:
        DataFormatError: the 3x3 block is not a rotation (within :data:`RIGID_TOLERANCE`) or, for 16 values,
            the last row is not ``0 0 0 1``.
    """
    T = np.eye(4)
    if values.size == 16:
        M = values.reshape(4, 4)
        if np.abs(M[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
            raise DataFormatError(path, f'last row of a 4x4 transform must be 0 0 0 1, got {M[3].tolist()}',
                                  line_no)
        T[:3] = M[:3]
    elif values.size == 12:
        T[:3] = values.reshape(3, 4)
    else:  # pragma: no cover - callers pass 12 or 16
        raise ValueError(values.size)
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > RIGID_TOLERANCE or np.linalg.det(R) <= 0.0:
        raise DataFormatError(path, f'rotation is not rigid (|R^T R - I| = {err:.3g}, '
                                    f'det = {np.linalg.det(R):.4g})', line_no)
    return T


def format_matrix(T: np.ndarray, rows: int) -> str:
    """The first ``rows`` rows of a transform as space-separated numbers (full float64 precision)."""
    return ' '.join(repr(float(v)) for v in np.asarray(T, dtype=np.float64)[:rows].ravel())
