"""release_freed_memory gives back the pages of blocks freed between live ones (what a journal restart leaves)."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from gdm_ros.online.process_memory import release_freed_memory


def _rss_mib() -> float:
    with open('/proc/self/status') as status:
        return next(int(line.split()[1]) for line in status if line.startswith('VmRSS')) / 1024


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc malloc_trim')
def test_freed_blocks_between_live_ones_go_back_to_the_system():
    messages, kept = [], []
    for _ in range(600):  # tile-sized blocks, below glibc's mmap threshold, interleaved with ones that stay
        messages.append(np.random.bytes(160_000))
        kept.append(np.ones(30_000, dtype=np.float32))
    messages.clear()  # ~96 MB freed in the middle of the heap: glibc keeps it
    before = _rss_mib()
    assert release_freed_memory()
    assert before - _rss_mib() > 40.0
    assert all(float(k[0]) == 1.0 for k in kept)
