"""A full disk, a folder the node may not read or write, and a copied journal folder, in the ROS-free core: a
failed ``save_map`` leaves no file, a journal that cannot be rewritten at start is refused with one line that says
what to do and left as it was, and a journal folder copied or renamed opens (issue 27, items 6 and 7).

A full disk is an ``OSError(ENOSPC)`` injected into the file the code writes, after a byte budget: the bytes that
fit are written, as a disk that fills up takes them. The node processes under the same faults are in
test_node_disk_faults.py."""
from __future__ import annotations

import dataclasses
import errno
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from gdm_ros.config import GdmConfig
from gdm_ros.errors import DataFormatError, GdmError, JournalError
from gdm_ros.io import ply
from gdm_ros.io.ply import read_ply, write_ply
from gdm_ros.online.journal import journal_format, map_journal
from gdm_ros.online.journal.map_journal import MapJournal
from gdm_ros.online.session import OnlineSession
from test_map_journal import CELL, assert_same_tile, centroids, folder_digest, tile, write_journal

T0 = 1_700_000_000 * 1_000_000_000
ROOT = os.geteuid() == 0
AS_ROOT = 'runs as root, whom file permissions do not stop (the injected PermissionError cases show the same)'


class _FillingDisk:
    """A file whose disk takes ``budget`` more bytes, then refuses every write with ENOSPC."""

    def __init__(self, raw: Any, budget: int, error: int = errno.ENOSPC):
        self._raw, self._budget, self._error = raw, budget, error

    def write(self, data: Any) -> int:
        text = isinstance(data, str)
        size = len(data.encode()) if text else memoryview(data).nbytes
        if size > self._budget:
            self._raw.write(data[:self._budget] if text else memoryview(data).cast('B')[:self._budget])
            self._budget = 0  # what still fitted reached the file
            raise OSError(self._error, os.strerror(self._error))
        self._budget -= size
        return self._raw.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._raw, name)

    def __enter__(self) -> _FillingDisk:
        return self

    def __exit__(self, *exc: object) -> None:
        self._raw.close()


def _full_disk(budget: int, error: int = errno.ENOSPC):
    """An ``open`` whose files for writing fill the disk after ``budget`` bytes (reading is untouched)."""
    def fake_open(path, mode='r', *args, **kwargs):
        raw = open(path, mode, *args, **kwargs)
        return _FillingDisk(raw, budget, error) if 'w' in mode else raw
    return fake_open


# ------------------------------------------------------------------------------------------------ save_map
def _session_with_a_map(tiles: int = 3) -> OnlineSession:
    """A session whose map covers ``tiles`` tile lengths of a straight path (imagined in as many jobs as it
    joins them into)."""
    base = GdmConfig()
    session = OnlineSession(base.replace(node=dataclasses.replace(base.node, map_frame='map')))
    n = int(base.node.tile_length * tiles + base.node.lookahead) + 2
    positions = np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], axis=1)
    session.add_poses(T0 + 50_000_000 * np.arange(n, dtype=np.int64), positions, None, 'map', 'path')
    while (job := session.next_job()) is not None:
        session.complete(job, session.run(job, None))
    assert session.map_points > 0
    return session


@pytest.mark.parametrize('budget', [0, 100, 20_000], ids=['at the header', 'inside the header', 'inside the rows'])
def test_a_save_on_a_full_disk_fails_with_the_reason_and_leaves_no_file(tmp_path, monkeypatch, budget):
    session = _session_with_a_map()
    folder = tmp_path / 'maps'
    earlier = session.save_map(folder)  # a save that worked before the disk filled up stays as it was
    earlier_bytes = earlier.read_bytes()
    assert len(earlier_bytes) > 20_000
    monkeypatch.setattr(ply, 'open', _full_disk(budget), raising=False)
    with pytest.raises(DataFormatError, match='No space left on device') as caught:
        session.save_map(folder)
    assert 'nothing was saved' in str(caught.value) and str(folder) in str(caught.value)
    assert sorted(os.listdir(folder)) == [earlier.name]  # no partial PLY, no empty one, no temporary file
    assert earlier.read_bytes() == earlier_bytes


@pytest.mark.parametrize('step', ['fsync', 'rename'])
def test_a_save_that_fails_at_its_last_step_leaves_no_file(tmp_path, monkeypatch, step):
    session = _session_with_a_map(1)

    def fail(*args: object) -> None:
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(os, 'fsync' if step == 'fsync' else 'replace', fail)
    with pytest.raises(DataFormatError, match='Input/output error'):
        session.save_map(tmp_path / 'maps')
    assert os.listdir(tmp_path / 'maps') == []


def test_a_save_is_written_under_a_hidden_temporary_name_and_renamed_complete(tmp_path, monkeypatch):
    session = _session_with_a_map(2)
    renames: list[tuple[str, str, list[str]]] = []
    real_replace = os.replace

    def spy(src: str | Path, dst: str | Path) -> None:
        renames.append((Path(src).name, Path(dst).name, sorted(os.listdir(Path(dst).parent))))
        real_replace(src, dst)

    monkeypatch.setattr(os, 'replace', spy)
    path = session.save_map(tmp_path)
    assert len(renames) == 1
    src, dst, before = renames[0]
    assert dst == path.name and src.startswith(f'.{path.name}.') and src.endswith('.tmp') and before == [src]
    assert os.listdir(tmp_path) == [path.name]
    points, confidence = session.snapshot()
    write_ply(tmp_path / 'one.ply', points, {'confidence': confidence})
    assert path.read_bytes() == (tmp_path / 'one.ply').read_bytes()  # the header written once, in its final form


def test_chunks_that_do_not_hold_the_count_leave_no_file(tmp_path):
    points, confidence = np.zeros((5, 3)), np.zeros(5, dtype=np.float32)
    for count in (4, 6):
        with pytest.raises(DataFormatError, match='changed while it was saved'):
            ply.write_ply_chunks(tmp_path / 'm.ply', [(points, confidence)], count)
    assert os.listdir(tmp_path) == []
    assert ply.write_ply_chunks(tmp_path / 'm.ply', [(points, confidence)] * 2, 10) == tmp_path / 'm.ply'
    assert len(read_ply(tmp_path / 'm.ply')[0]) == 10


def test_a_save_into_a_folder_under_a_file_says_so(tmp_path):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a folder')
    with pytest.raises(GdmError, match='cannot create its folder') as caught:
        _session_with_a_map(1).save_map(blocker / 'maps')
    assert str(blocker) in str(caught.value)
    assert sorted(os.listdir(tmp_path)) == ['a_file']


# ------------------------------------------------------------------------------------------------ journal at start
def _killed_journal(folder: Path, tiles: int = 4) -> None:
    """A journal whose node was killed: its tiles, no summary (the next open repairs it)."""
    write_journal(folder, range(tiles))
    path = folder / f'{folder.name}_0.mcap'
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - 300])  # the summary cut off, as a kill leaves it


def _one_line(exc: JournalError) -> str:
    line = str(exc)
    assert '\n' not in line
    return line


@pytest.mark.parametrize('killed', [False, True], ids=['closed cleanly', 'killed'])
@pytest.mark.parametrize('error', [errno.ENOSPC, errno.EFBIG], ids=['disk full', 'file size limit'])
@pytest.mark.parametrize('share', [0.0, 0.1, 0.5], ids=['at once', 'in its first records', 'in its tiles'])
def test_a_restart_on_a_full_disk_is_refused_with_what_to_do_and_the_journal_left_as_it_was(
        tmp_path, monkeypatch, killed, error, share):
    folder = tmp_path / 'journal'
    if killed:
        _killed_journal(folder)
    else:
        write_journal(folder, range(4))
    before = folder_digest(folder)
    budget = int(share * (folder / 'journal_0.mcap').stat().st_size)  # bytes the disk takes of the fresh copy
    monkeypatch.setattr(map_journal, 'open', _full_disk(budget, error), raising=False)
    with pytest.raises(JournalError) as caught:
        MapJournal.open(folder, CELL, sync=False)
    line = _one_line(caught.value)
    assert os.strerror(error) in line and 'free space on its disk' in line and 'nothing was changed' in line, line
    assert 'MB beside it' in line, line  # how much room a start needs
    assert folder_digest(folder) == before  # nothing half-written left: no .rewrite file, the old file whole
    monkeypatch.undo()
    with MapJournal.open(folder, CELL, sync=False) as journal:  # once there is room, every tile is back
        assert [t.index for t in journal.recovered] == [0, 1, 2, 3]
        assert journal.recovery.clean is not killed


def test_a_metadata_yaml_that_the_full_disk_refuses_leaves_no_temporary_file(tmp_path, monkeypatch):
    folder = tmp_path / 'journal'
    _killed_journal(folder)
    monkeypatch.setattr(journal_format, 'open', _full_disk(10), raising=False)  # only metadata.yaml is written there
    with pytest.raises(JournalError) as caught:
        MapJournal.open(folder, CELL, sync=False)
    line = _one_line(caught.value)
    assert 'No space left on device' in line and 'its tiles are intact' in line, line
    assert sorted(os.listdir(folder)) == ['journal_0.mcap', 'metadata.yaml']
    monkeypatch.undo()
    with MapJournal.open(folder, CELL, sync=False) as journal:
        assert [t.index for t in journal.recovered] == [0, 1, 2, 3]


def _denied(path: object) -> PermissionError:
    return PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))


def test_a_journal_folder_the_node_may_not_read_is_refused_with_what_to_do(tmp_path, monkeypatch):
    folder = tmp_path / 'journal'
    write_journal(folder, range(2))
    before = folder_digest(folder)
    real_listdir = os.listdir

    def listdir(path: Any = '.') -> list[str]:
        if Path(path) == folder:
            raise _denied(path)
        return real_listdir(path)

    monkeypatch.setattr(os, 'listdir', listdir)
    with pytest.raises(JournalError) as caught:
        MapJournal.open(folder, CELL, sync=False)
    monkeypatch.undo()
    line = _one_line(caught.value)
    assert line.startswith(f'{folder}: reading the journal folder failed (Permission denied): make the journal '
                           f'folder and its files readable and writable'), line
    assert folder_digest(folder) == before


def test_a_killed_journal_in_a_folder_that_cannot_be_written_is_refused_and_left_as_it_was(tmp_path, monkeypatch):
    folder = tmp_path / 'journal'
    _killed_journal(folder)
    before = folder_digest(folder)

    def read_only_folder(path: Any, mode: str = 'r', *args: Any, **kwargs: Any) -> Any:
        if 'w' in mode and Path(path).parent == folder:
            raise _denied(path)
        return open(path, mode, *args, **kwargs)

    monkeypatch.setattr(map_journal, 'open', read_only_folder, raising=False)
    with pytest.raises(JournalError) as caught:
        MapJournal.open(folder, CELL, sync=False)
    line = _one_line(caught.value)
    assert 'rewriting the journal at start' in line and 'Permission denied' in line and 'writable' in line, line
    assert folder_digest(folder) == before


@pytest.mark.skipif(ROOT, reason=AS_ROOT)
@pytest.mark.parametrize('mode', [0o000, 0o555], ids=['unreadable', 'read-only'])
def test_journal_folders_without_permissions_are_refused(tmp_path, mode):
    folder = tmp_path / 'journal'
    _killed_journal(folder)
    before = folder_digest(folder)
    folder.chmod(mode)
    try:
        with pytest.raises(JournalError, match='Permission denied') as caught:
            MapJournal.open(folder, CELL, sync=False)
    finally:
        folder.chmod(0o755)
    assert 'readable and writable' in _one_line(caught.value)
    assert folder_digest(folder) == before


# ------------------------------------------------------------------------------------------------ copied folders
@pytest.mark.parametrize('how', ['copied', 'renamed'])
def test_a_copied_or_renamed_journal_folder_opens_and_keeps_its_file_name(tmp_path, how):
    original = tmp_path / 'journal'
    _killed_journal(original, tiles=3)
    folder = tmp_path / 'drive_2024'
    (shutil.copytree if how == 'copied' else os.rename)(original, folder)
    with MapJournal.open(folder, CELL, sync=False) as journal:
        assert journal.path == folder / 'journal_0.mcap'
        for index, got in enumerate(journal.recovered):
            assert_same_tile(got, index)
        journal.append(tile(3), 3, centroids(3))
    assert sorted(os.listdir(folder)) == ['journal_0.mcap', 'metadata.yaml']
    meta = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['relative_file_paths'] == ['journal_0.mcap'] and meta['files'][0]['path'] == 'journal_0.mcap'
    assert [index for _, index in outside_readers_of(folder)] == [0, 1, 2, 3]  # bag tools read it too
    if how == 'copied':  # the original is untouched by the copy's use
        with MapJournal.open(original, CELL, sync=False) as journal:
            assert [t.index for t in journal.recovered] == [0, 1, 2]


def outside_readers_of(folder: Path) -> list[tuple[str, int]]:
    from rosbags.rosbag2 import Reader

    with Reader(folder) as bag:  # the tile index is the mcap sequence, which rosbags does not give: count them
        tiles = [conn.topic for conn, _, _ in bag.messages() if conn.topic == '/imagined_map/tile']
    return [(topic, index) for index, topic in enumerate(tiles)]


def test_a_renamed_journal_folder_without_metadata_opens_its_only_mcap_file(tmp_path):
    write_journal(tmp_path / 'journal', range(2))
    (tmp_path / 'journal' / 'metadata.yaml').unlink()
    os.rename(tmp_path / 'journal', tmp_path / 'moved')
    with MapJournal.open(tmp_path / 'moved', CELL, sync=False) as journal:
        assert [t.index for t in journal.recovered] == [0, 1] and journal.path.name == 'journal_0.mcap'
    assert sorted(os.listdir(tmp_path / 'moved')) == ['journal_0.mcap', 'metadata.yaml']
    assert [index for _, index in outside_readers_of(tmp_path / 'moved')] == [0, 1]


@pytest.mark.parametrize('listed', [['../journal_0.mcap'], ['sub/journal_0.mcap'], ['a_0.mcap', 'b_0.mcap'],
                                    ['journal_0.db3'], []])
def test_metadata_that_lists_anything_but_one_plain_mcap_file_is_refused(tmp_path, listed):
    folder = tmp_path / 'journal'
    write_journal(folder, range(1))
    meta = folder / 'metadata.yaml'
    info = yaml.safe_load(meta.read_text())
    info['rosbag2_bagfile_information']['relative_file_paths'] = listed
    meta.write_text(yaml.safe_dump(info))
    before = folder_digest(folder)
    with pytest.raises(JournalError, match='not a map journal'):
        MapJournal.open(folder, CELL, sync=False)
    assert folder_digest(folder) == before


def test_a_renamed_folder_that_holds_two_mcap_files_is_refused(tmp_path):
    folder = tmp_path / 'moved'
    folder.mkdir()
    for name in ('a_0.mcap', 'b_0.mcap'):
        (folder / name).write_bytes(b'')
    with pytest.raises(JournalError, match='no map journal has'):
        MapJournal.open(folder, CELL, sync=False)
    assert sorted(os.listdir(folder)) == ['a_0.mcap', 'b_0.mcap']


def test_a_journal_in_a_hidden_folder_opens_again(tmp_path):
    write_journal(tmp_path / '.journal', range(2))  # its file is .journal_0.mcap, hidden too
    with MapJournal.open(tmp_path / '.journal', CELL, sync=False) as journal:
        assert [t.index for t in journal.recovered] == [0, 1] and journal.recovery.clean
