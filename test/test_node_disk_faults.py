"""imagine_node processes on a full disk and on journal folders they may not use (issue 27, items 6 and 7): a
failed ``~/save_map`` answers why and leaves no file; a journal fault at start is one ``error: imagine_node:`` line
that says what to do, never a traceback, and the journal is left as it was; a copied journal folder opens.

A full disk is the process's file size limit (``RLIMIT_FSIZE``, set by a tiny launcher that then execs the node:
a ``preexec_fn`` is not safe beside this process's executor threads): every write past it fails with EFBIG, as
one on a full disk fails with ENOSPC, and the node reports both alike. Shared-memory transport is off in those
processes (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``): Fast DDS's segments are files the limit refuses too.

Folder permissions do not stop root, and these tests run as root here: there the node process is started with
the same ``EACCES`` injected into its ``os.listdir`` or ``open`` for the journal folder alone (what a user without
the permission gets); as any other user the folder is really ``chmod``-ed.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from conftest import wait_for
from gdm_ros.online.journal.map_journal import MapJournal
from gdm_ros.ros.messages.poses import to_path
from gdm_ros.ros.node import qos
from node_helpers import node_script, straight_track
from test_map_journal import CELL, centroids, folder_digest, tile

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

ROOT = os.geteuid() == 0
# Starts the node with a file size limit: the limit survives exec.
LIMITED = ('import os, resource, sys\n'
           'limit = int(sys.argv[1])\n'
           'resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))\n'
           'os.execv(sys.argv[2], sys.argv[2:])\n')
# Runs the node as its launcher does, with EACCES for the journal folder (argv[1]): reading it ('read') or
# creating files in it ('write').
DENIED = ('import builtins, errno, os, sys\n'
          'from pathlib import Path\n'
          'folder, what = Path(sys.argv[1]), sys.argv[2]\n'
          'sys.argv = [sys.argv[0], *sys.argv[3:]]\n'
          'def denied(path):\n'
          '    return PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))\n'
          'real_listdir, real_open = os.listdir, builtins.open\n'
          'def listdir(path="."):\n'
          '    if what == "read" and Path(path) == folder:\n'
          '        raise denied(path)\n'
          '    return real_listdir(path)\n'
          'def open_(file, mode="r", *args, **kwargs):\n'
          '    if what == "write" and "w" in mode and isinstance(file, (str, Path)) and Path(file).parent == folder:\n'
          '        raise denied(file)\n'
          '    return real_open(file, mode, *args, **kwargs)\n'
          'os.listdir, builtins.open = listdir, open_\n'
          'from gdm_ros.ros.node.spin import imagine_node\n'
          'imagine_node()\n')


def _params(tmp_path: Path, **values: object) -> Path:
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'model': 'none', 'map_frame': 'map', 'tile_length': 20.0, 'lookahead': 5.0, 'save_on_shutdown': False,
        **values}}}))
    return path


def _start(params: Path, *, size_limit: int | None = None, denied: tuple[Path, str] | None = None,
           ) -> subprocess.Popen:
    node = [str(node_script()), '--ros-args', '--params-file', str(params)]
    env = dict(os.environ)
    if size_limit is not None:
        command = [sys.executable, '-c', LIMITED, str(size_limit), *node]
        env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
    elif denied is not None:
        command = [sys.executable, '-c', DENIED, str(denied[0]), denied[1], *node]
    else:
        command = node
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _killed_journal(folder: Path, tiles: int = 5, points: int = 3000) -> None:
    """A journal of ``tiles`` tiles whose node was killed (no summary): the next start repairs it."""
    journal = MapJournal.open(folder, CELL, sync=False)
    for index in range(tiles):
        journal.append(tile(index, points), index, centroids(index))
    journal._abandon()  # closed as a kill leaves it: no summary, no final metadata.yaml


def _error_line(proc: subprocess.Popen) -> str:
    """The one line a failed start printed on stderr (its exit status is 1)."""
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, (out, err)
    assert 'Traceback' not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('error: imagine_node: '), err
    return lines[0]


# ------------------------------------------------------------------------------------------------ journal at start
def test_a_restart_on_a_still_full_disk_is_one_error_line_and_the_journal_is_left_as_it_was(tmp_path):
    folder = tmp_path / 'journal'
    _killed_journal(folder)
    size = (folder / 'journal_0.mcap').stat().st_size
    before = folder_digest(folder)
    line = _error_line(_start(_params(tmp_path, journal=str(folder)), size_limit=size // 2))
    assert 'rewriting the journal at start' in line and 'File too large' in line, line
    assert 'free space on its disk' in line and 'nothing was changed' in line, line
    assert folder_digest(folder) == before  # no half-written .rewrite file left, the journal whole


@pytest.mark.parametrize('what', ['read', 'write'], ids=['an unreadable folder', 'a killed journal, read-only'])
def test_a_journal_folder_the_node_may_not_use_is_one_error_line_saying_what_to_do(tmp_path, what):
    folder = tmp_path / 'journal'
    _killed_journal(folder, points=100)
    before = folder_digest(folder)
    params = _params(tmp_path, journal=str(folder))
    if ROOT:
        proc = _start(params, denied=(folder, what))
        line = _error_line(proc)
    else:
        folder.chmod(0o000 if what == 'read' else 0o555)
        try:
            line = _error_line(_start(params))
        finally:
            folder.chmod(0o755)
    assert 'Permission denied' in line and 'readable and writable for the user running the node' in line, line
    assert ('reading the journal folder' if what == 'read' else 'rewriting the journal at start') in line, line
    assert folder_digest(folder) == before


def _stderr_lines(proc: subprocess.Popen) -> list[str]:
    """stderr of ``proc``, read line by line in a thread as it comes (the list grows)."""
    lines: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)

    threading.Thread(target=read, daemon=True).start()
    return lines


def _stop(proc: subprocess.Popen, lines: list[str]) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    time.sleep(0.2)  # the reader thread takes the last lines
    return ''.join(lines)


def test_a_copied_journal_folder_opens_and_its_map_is_restored(tmp_path):
    original = tmp_path / 'journal'
    _killed_journal(original, tiles=3, points=200)
    copy = tmp_path / 'journal_copy'
    shutil.copytree(original, copy)
    proc = _start(_params(tmp_path, journal=str(copy)))
    lines = _stderr_lines(proc)
    try:
        assert wait_for(lambda: any('imagining with' in line for line in lines) or proc.poll() is not None, 60.0)
    finally:
        err = _stop(proc, lines)
    assert proc.returncode == 0 and 'Traceback' not in err, err
    assert 'map journal: 3 tile(s)' in err and 'restored and republished' in err, err
    assert sorted(os.listdir(copy)) == ['journal_0.mcap', 'metadata.yaml']
    with MapJournal.open(copy, CELL, sync=False) as journal:
        assert [t.index for t in journal.recovered] == [0, 1, 2] and journal.recovery.clean


# ------------------------------------------------------------------------------------------------ save_map
def test_a_save_on_a_full_disk_answers_why_and_leaves_no_file(ros_context, ros_executor, tmp_path):
    out = tmp_path / 'out'
    proc = _start(_params(tmp_path, output_dir=str(out)), size_limit=16_000)
    lines = _stderr_lines(proc)
    try:
        client = rclpy.create_node('save_client', context=ros_context)
        tiles: list[PointCloud2] = []
        sub = client.create_subscription(PointCloud2, 'imagined_map/tile', tiles.append, qos.TILE)
        pub = client.create_publisher(PathMsg, 'path', qos.PATH_INPUT)
        save = client.create_client(Trigger, '/imagine_node/save_map')
        ros_executor.add_node(client)
        matched = lambda: pub.get_subscription_count() > 0 and sub.get_publisher_count() > 0  # noqa: E731
        assert wait_for(lambda: matched() or proc.poll() is not None, 60.0)
        assert proc.poll() is None, ''.join(lines)
        positions, quats, stamps = straight_track(70.0, step=1.0)
        for end in range(10, 71, 10):
            pub.publish(to_path(positions[:end], quats[:end], stamps[:end], frame_id='map'))
            time.sleep(0.05)
        assert wait_for(lambda: len(tiles) >= 3, 30.0)  # about 40 kB of PLY: more than the disk takes
        assert save.wait_for_service(timeout_sec=10.0)
        future = save.call_async(Trigger.Request())
        assert wait_for(future.done, 20.0)
        response = future.result()
    finally:
        err = _stop(proc, lines)
    assert not response.success, response.message
    assert response.message.startswith('could not save the map: ') and 'File too large' in response.message
    assert 'nothing was saved' in response.message, response.message
    assert list(out.iterdir()) == []  # no partial PLY that reads as a map, no empty one, no temporary file
    assert proc.returncode == 0 and 'Traceback' not in err, err
    errors = [line for line in err.splitlines() if line.startswith('[ERROR]')]
    assert len(errors) == 1 and 'could not save the map' in errors[0] and 'File too large' in errors[0], err
