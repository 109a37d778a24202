"""Give the memory a long-running node has freed back to the system (glibc's ``malloc_trim``).

Why: glibc keeps freed blocks below its mmap threshold in its heaps and returns only the top of a heap to the
system. imagine_node allocates many blocks of a tile's size (messages, the compact map's per-tile arrays) for
hours, and at a restart from its journal every recovered message sits between the map arrays restored after it:
in the 100 km soak the restarted node's heap held 912 MB for a 370 MB map. ``malloc_trim(0)`` also releases the
free pages inside a heap (glibc >= 2.8). It costs about 5 ms when there is little to release. Elsewhere than
glibc (musl, macOS) it does nothing.
"""
from __future__ import annotations

import ctypes
import ctypes.util
from functools import lru_cache
from typing import Any


@lru_cache(maxsize=1)
def _libc() -> Any:
    name = ctypes.util.find_library('c')
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return libc if libc is not None and hasattr(libc, 'malloc_trim') else None


def release_freed_memory() -> bool:
    """Return the heap pages freed so far to the system; False where the C library cannot (not glibc)."""
    libc = _libc()
    if libc is None:
        return False
    libc.malloc_trim(0)
    return True
