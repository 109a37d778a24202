"""Where a result came from: the commit of the code that made it, the machine it ran on, the files it read.

Checkpoints, benchmark reports and the component benchmarks all record these; one definition keeps them alike.
"""
from __future__ import annotations

import hashlib
import os
import platform
import subprocess
from pathlib import Path

#: The checkout this module was loaded from (an installed package has no .git above it: 'unknown' then).
_SOURCE = Path(__file__).resolve().parent


def git_commit(repo: Path | None = None, *, short: bool = False) -> str:
    """The commit of ``repo`` (default: the gdm_ros source tree), with ``+dirty`` when tracked files changed;
    'unknown' outside a git checkout or without git."""
    cwd = Path(repo) if repo is not None else _SOURCE
    rev = ['git', 'rev-parse', '--short', 'HEAD'] if short else ['git', 'rev-parse', 'HEAD']
    try:
        head = subprocess.run(rev, cwd=cwd, capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'], cwd=cwd,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return head + ('+dirty' if dirty else '')


def machine() -> str:
    """CPU model, logical cores and the threads torch uses, for the header of a report."""
    model = platform.processor() or 'unknown CPU'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return f'{model}, {os.cpu_count()} logical cores, torch threads {torch.get_num_threads()}, no GPU used'


def file_sha256(path: str | Path) -> str:
    """sha256 (hex) of a file's bytes (a checkpoint, a students file), read in 1 MiB pieces."""
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for chunk in iter(lambda: f.read(1 << 20), b''):
            h.update(chunk)
    return h.hexdigest()
