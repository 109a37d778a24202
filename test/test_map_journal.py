"""The map journal: round trip, a file cut at every record boundary and inside records, real kill -9s, the two
outside readers (mcap + mcap_ros2, rosbags) after a clean close and after a recovery, and files that are refused."""
from __future__ import annotations

import hashlib
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import HistoryPolicy
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from gdm_ros.voxels import cell_keys
from gdm_ros.errors import JournalError
from gdm_ros.io.pointcloud2_cdr import serialize
from gdm_ros.online.journal.journal_cells import cells_message, packed_tile, stations_message
from gdm_ros.online.journal.map_journal import (CELLS_TOPIC, REPLACED_TOPIC, STATIONS_TOPIC, TILE_TOPIC, MapJournal,
                                                TileCloud, current_tiles)
from gdm_ros.ros.messages.pointcloud2 import from_pointcloud2
from gdm_ros.ros.node.journal import tile_message
from gdm_ros.ros.bags.replay import qos_from_bag

T0 = 1_700_000_000 * 1_000_000_000
CELL = 1.0

# The child of the kill tests: appends tile after tile, going on from what it recovered, and reports each one.
CHILD = '''
import sys
from pathlib import Path
sys.path.insert(0, {test_dir!r})
from test_map_journal import centroids, tile
from gdm_ros.online.journal.map_journal import MapJournal
journal = MapJournal.open(Path({folder!r}))
print('recovered', len(journal.recovered), flush=True)
index = len(journal.recovered)
while True:
    journal.append(tile(index), index, centroids(index))
    print('appended', index, flush=True)
    index += 1
'''


def tile(index: int, n: int | None = None) -> TileCloud:
    """A deterministic tile: tile ``index`` always has the same points, confidence and stamp."""
    rng = np.random.default_rng(index)
    n = 40 + 7 * (index % 5) if n is None else n
    points = rng.normal(size=(n, 3)) * 5.0 + [10.0 * index, 0.0, 0.0]
    return TileCloud(points, rng.random(n).astype(np.float32), 'map', T0 + index * 10 ** 9)


def centroids(index: int) -> np.ndarray:
    """The cells of tile ``index``: a few centroids inside distinct cells along its stretch."""
    rng = np.random.default_rng(1000 + index)
    cells = np.stack([10 * index + np.arange(6), rng.integers(-3, 4, 6)], axis=1).astype(np.float64)
    return np.concatenate([cells + rng.uniform(0.05, 0.95, (6, 2)), rng.normal(size=(6, 1))], axis=1)


def assert_same_tile(got, index: int, replaced: bool = False) -> None:
    want, got_tile = tile_message(tile(index)), tile_message(got.tile)  # as the node publishes them
    assert (got.index, got.replaced, got.stamp_ns) == (index, replaced, T0 + index * 10 ** 9)
    assert got_tile.header.frame_id == 'map' and got_tile.fields == want.fields
    (p_got, v_got), (p_want, v_want) = (from_pointcloud2(m, ['confidence']) for m in (got_tile, want))
    np.testing.assert_array_equal(p_got, p_want)
    np.testing.assert_array_equal(v_got['confidence'], v_want['confidence'])
    np.testing.assert_array_equal(got.centroids, centroids(index))
    np.testing.assert_array_equal(got.keys, cell_keys(centroids(index), CELL))


def write_journal(folder: Path, indices, replaced=()) -> None:
    with MapJournal.open(folder, CELL, sync=False) as journal:
        for i in indices:
            journal.append(tile(i), i, centroids(i), replaced=i in replaced)


def mcap_file(folder: Path) -> Path:
    return folder / f'{folder.name}_0.mcap'


def outside_readers(folder: Path) -> list[tuple[str, int]]:
    """Read the journal with mcap + mcap_ros2 and with rosbags; check they and metadata.yaml agree.

    Returns:
        ``(topic, tile index)`` of every tile message, in log-time order.
    """
    with open(mcap_file(folder), 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        decoded = [(c.topic, m.sequence, m.log_time, ros.width)
                   for _, c, m, ros in reader.iter_decoded_messages(log_time_order=True)]
    cells = [(s, t) for topic, s, t, _ in decoded if topic == CELLS_TOPIC]
    stations = [(s, t) for topic, s, t, _ in decoded if topic == STATIONS_TOPIC]
    tiles = [(topic, s, t, w) for topic, s, t, w in decoded if topic not in (CELLS_TOPIC, STATIONS_TOPIC)]
    # every tile with its cells and its stations, same index and log time
    assert [(s, t) for _, s, t, _ in tiles] == cells == stations
    assert all(w == tile(s).width for _, s, _, w in tiles)

    meta = yaml.load((folder / 'metadata.yaml').read_text(), Loader=yaml.CSafeLoader)['rosbag2_bagfile_information']
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(folder) as bag:
        read = [(conn.topic, store.deserialize_cdr(data, conn.msgtype), stamp) for conn, stamp, data in bag.messages()]
        # a player offers what the node offers: replacements come in bursts, so keep all of them
        offered = {c.topic: qos_from_bag(c.ext.offered_qos_profiles) for c in bag.connections}
        assert offered[REPLACED_TOPIC].history == HistoryPolicy.KEEP_ALL
        assert offered[TILE_TOPIC].history == HistoryPolicy.KEEP_LAST and offered[TILE_TOPIC].depth == 10
        assert bag.message_count == len(read) == len(decoded) == meta['message_count']
        counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
        assert counts == {topic: sum(1 for t, _, _ in read if t == topic) for topic in (TILE_TOPIC, REPLACED_TOPIC,
                                                                                       CELLS_TOPIC, STATIONS_TOPIC)}
        if read:
            assert meta['starting_time']['nanoseconds_since_epoch'] == bag.start_time == read[0][2]
            assert meta['duration']['nanoseconds'] == read[-1][2] - read[0][2] == bag.duration - 1
    assert [(t, int(m.header.stamp.sec)) for t, m, _ in read if t not in (CELLS_TOPIC, STATIONS_TOPIC)] == \
        [(t, T0 // 10 ** 9 + s) for t, s, _, _ in tiles]
    return [(topic, s) for topic, s, _, _ in tiles]


def folder_digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def record_spans(path: Path) -> list[tuple[int, int, int]]:
    """``(opcode, start, end)`` of the top-level mcap records (an independent walk of the framing)."""
    data = path.read_bytes()
    spans, at = [], 8
    while at < len(data) - 8:
        opcode, length = struct.unpack_from('<BQ', data, at)
        spans.append((opcode, at, at + 9 + length))
        at += 9 + length
    return spans


# ------------------------------------------------------------------------------------------------ round trip
def test_round_trip_with_replaced_tiles(tmp_path):
    folder = tmp_path / 'drive'
    write_journal(folder, [0, 1, 2, 3], replaced=())
    with MapJournal.open(folder, CELL) as journal:
        assert journal.recovery.clean and journal.recovery.tiles == 4
        journal.append(tile(1), 1, centroids(1), replaced=True)
        journal.append(tile(4), 4, centroids(4))
    assert sorted(os.listdir(folder)) == ['drive_0.mcap', 'metadata.yaml']
    assert outside_readers(folder) == [(TILE_TOPIC, 0), (TILE_TOPIC, 1), (TILE_TOPIC, 2), (TILE_TOPIC, 3),
                                       (REPLACED_TOPIC, 1), (TILE_TOPIC, 4)]
    with MapJournal.open(folder, CELL) as journal:
        got = journal.recovered
        assert [t.index for t in got] == [0, 1, 2, 3, 1, 4] and journal.recovery.describe().startswith('6 tile(s)')
        for t, (index, replaced) in zip(got, [(0, 0), (1, 0), (2, 0), (3, 0), (1, 1), (4, 0)]):
            assert_same_tile(t, index, bool(replaced))
            assert t.topic == (REPLACED_TOPIC if replaced else TILE_TOPIC)
        assert [t.log_time for t in got] == sorted({t.log_time for t in got})  # strictly increasing
        current = current_tiles(got)
        assert [(t.index, t.replaced) for t in current] == [(0, False), (1, True), (2, False), (3, False), (4, False)]


def test_empty_journal_and_new_folder(tmp_path):
    folder = tmp_path / 'a' / 'b' / 'empty'
    with MapJournal.open(folder) as journal:
        assert journal.recovered == [] and journal.recovery.clean
    assert outside_readers(folder) == []
    (tmp_path / 'given').mkdir()
    write_journal(tmp_path / 'given', [0])
    assert outside_readers(tmp_path / 'given') == [(TILE_TOPIC, 0)]


def test_bytes_per_tile(tmp_path):
    """What the journal costs on disk beyond the two CDR messages of a tile: the chunk, its indexes, its summary."""
    folder = tmp_path / 'cost'
    sizes = []
    with MapJournal.open(folder) as journal:
        for i in range(4):
            before = journal.path.stat().st_size
            msg = tile(i, n=20_000)
            journal.append(msg, i, centroids(i))
            packed = packed_tile(msg)
            payload = sum(len(serialize(m)) for m in (packed, cells_message(centroids(i), None, packed),
                                                      stations_message(None, None, packed)))
            sizes.append(journal.path.stat().st_size - before - payload)
    # The first chunk also carries the schema (~1.5 kB of message definition) and the four channels.
    assert max(sizes[1:]) < 250, sizes


# ------------------------------------------------------------------------------------------------ cut files
@pytest.mark.slow
def test_cut_at_every_boundary_and_inside_records(tmp_path):
    source = tmp_path / 'whole'
    write_journal(source, range(4), replaced=())
    data = mcap_file(source).read_bytes()
    spans = record_spans(mcap_file(source))
    chunk_ends = [end for opcode, _, end in spans if opcode == 0x06]
    assert len(chunk_ends) == 4
    data_end = next(end for opcode, _, end in spans if opcode == 0x0F)
    cuts = {0, 1, 5, 8, len(data) - 1, len(data)}
    for _, start, end in spans:
        cuts |= {start, start + 1, start + 8, start + 9, (start + end) // 2, end - 1} if end <= data_end else {start}
    rng = random.Random(7)
    for k in sorted(cuts):
        folder = tmp_path / f'cut{k}'
        folder.mkdir()
        mcap_file(folder).write_bytes(data[:k])
        expected = sum(end <= k for end in chunk_ends)
        with MapJournal.open(folder, CELL, sync=False) as journal:
            assert [t.index for t in journal.recovered] == list(range(expected)), k
            for t in journal.recovered:
                assert_same_tile(t, t.index)
            assert journal.recovery.clean == (k == len(data)), k
            assert journal.recovery.dropped_bytes <= len(data) - (chunk_ends[expected - 1] if expected else 0)
            journal.append(tile(expected), expected, centroids(expected))
        if rng.random() < 0.15 or k in (0, len(data) - 1):  # the outside readers on a sample (they are slow)
            assert outside_readers(folder) == [(TILE_TOPIC, i) for i in range(expected + 1)]
        else:
            with MapJournal.open(folder, CELL, sync=False) as journal:
                assert journal.recovery.clean and [t.index for t in journal.recovered] == list(range(expected + 1))
        shutil.rmtree(folder)


def test_torn_writes_of_a_power_loss(tmp_path):
    source = tmp_path / 'whole'
    write_journal(source, range(3))
    data = mcap_file(source).read_bytes()
    chunks = [(start, end) for opcode, start, end in record_spans(mcap_file(source)) if opcode == 0x06]
    last_start, last_end = chunks[-1]
    damaged = bytearray(data[:last_end])
    damaged[last_end - 10] ^= 0xFF  # inside the last tile's data: its chunk CRC fails
    torn = {'zeros after a cut': data[:last_start + 30] + bytes(5000),
            'zeros after a whole tile': data[:last_end] + bytes(100),
            'last chunk damaged': bytes(damaged),
            'last chunk damaged, its index half written': bytes(damaged) + data[last_end:last_end + 20]}
    for name, content in torn.items():
        folder = tmp_path / name.replace(' ', '_').replace(',', '')
        folder.mkdir()
        mcap_file(folder).write_bytes(content)
        want = 3 if name == 'zeros after a whole tile' else 2
        with MapJournal.open(folder) as journal:
            assert [t.index for t in journal.recovered] == list(range(want)), name
            assert not journal.recovery.clean and journal.recovery.detail, name
        assert outside_readers(folder) == [(TILE_TOPIC, i) for i in range(want)]


# ------------------------------------------------------------------------------------------------ kill -9
@pytest.mark.slow
@pytest.mark.multiprocess
def test_kill_9_while_appending_loses_at_most_the_tile_in_flight(tmp_path):
    folder = tmp_path / 'killed'
    script = CHILD.format(test_dir=str(Path(__file__).parent), folder=str(folder))
    rng = random.Random(15)
    reported = -1
    for round_ in range(3):
        child = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True, env=dict(os.environ))
        try:
            first = child.stdout.readline().split()
            assert first[:1] == ['recovered'], child.stderr.read()
            assert int(first[1]) >= reported + 1  # every tile reported appended before the kill came back
            goal = int(first[1]) + rng.randint(3, 12)
            while reported < goal - 1:
                line = child.stdout.readline().split()
                assert line[:1] == ['appended'], child.stderr.read() if not line else line
                reported = int(line[1])
            time.sleep(rng.uniform(0.0, 0.02))  # land anywhere inside the next append
            child.send_signal(signal.SIGKILL)
        finally:
            child.kill()
            child.wait(timeout=10)
        assert child.returncode == -signal.SIGKILL
    with MapJournal.open(folder) as journal:
        got = [t.index for t in journal.recovered]
        assert got == list(range(len(got))) and len(got) >= reported + 1  # no gap, no double, nothing reported lost
        for t in journal.recovered:
            assert_same_tile(t, t.index)
    assert outside_readers(folder) == [(TILE_TOPIC, i) for i in range(len(got))]


# ------------------------------------------------------------------------------------------------ refused
def _foreign_mcap(path: Path, profile: str, topic: str, schema_name: str, record: str = 'gdm_ros.map_journal'):
    with open(path, 'wb') as f:
        writer = Writer(f)
        writer.start(profile=profile, library='someone else')
        writer.add_metadata(record, {'version': '1', 'cell': '1.0'})
        schema = writer.register_schema(schema_name, 'ros2msg', b'string data')
        channel = writer.register_channel(topic, 'cdr', schema)
        writer.add_message(channel, 1, b'\x00\x01\x00\x00\x00\x00\x00\x00', 1)
        writer.finish()


@pytest.mark.parametrize('case', ['garbage', 'profile', 'topic', 'schema', 'no journal record', 'other cell',
                                  'foreign file', 'sqlite bag', 'missing mcap', 'damage before more tiles',
                                  'not a folder', 'locked'])
def test_what_is_not_a_journal_is_refused_and_left_alone(tmp_path, case):
    folder = tmp_path / 'journal'
    folder.mkdir()
    path = mcap_file(folder)
    holder = None
    if case == 'garbage':
        path.write_bytes(b'#!/bin/sh\necho this is not an mcap file\n' * 20)
    elif case in ('profile', 'topic', 'schema', 'no journal record'):
        _foreign_mcap(path, 'ros1' if case == 'profile' else 'ros2',
                      '/chatter' if case == 'topic' else '/imagined_map/tile',
                      'std_msgs/msg/String' if case == 'schema' else 'sensor_msgs/msg/PointCloud2',
                      'rosbag2' if case == 'no journal record' else 'gdm_ros.map_journal')
    elif case == 'other cell':
        write_journal(folder, [0])
    elif case == 'foreign file':
        write_journal(folder, [0])
        (folder / 'notes.txt').write_text('mine')
    elif case == 'sqlite bag':
        (folder / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
            'version': 9, 'storage_identifier': 'sqlite3', 'relative_file_paths': ['journal_0.db3']}}))
        path.write_bytes(b'')
    elif case == 'missing mcap':
        write_journal(folder, [0])
        path.unlink()
    elif case == 'damage before more tiles':
        write_journal(folder, range(3))
        data = bytearray(path.read_bytes())
        first_chunk = next(start for opcode, start, _ in record_spans(path) if opcode == 0x06)
        data[first_chunk + 200] ^= 0xFF
        path.write_bytes(bytes(data))
    elif case == 'not a folder':
        shutil.rmtree(folder)
        folder.write_text('a file')
    elif case == 'locked':
        holder = MapJournal.open(folder)
    before = folder_digest(folder) if folder.is_dir() else folder.read_bytes()
    try:
        with pytest.raises(JournalError) as caught:
            MapJournal.open(folder, 0.5 if case == 'other cell' else CELL)
    finally:
        if holder is not None:
            holder.close()
            before = folder_digest(folder)
    assert str(folder) in str(caught.value) and caught.value.reason
    assert (folder_digest(folder) if folder.is_dir() else folder.read_bytes()) == before


def test_bad_appends_are_refused(tmp_path):
    journal = MapJournal.open(tmp_path / 'j')
    with pytest.raises(JournalError, match='centroids'):
        journal.append(tile(0), 0, np.zeros((4, 2)))
    with pytest.raises(JournalError, match='centroids'):
        journal.append(tile(0), 0, np.full((1, 3), np.nan))
    with pytest.raises(JournalError, match='index'):
        journal.append(tile(0), -1, centroids(0))
    journal.append(tile(0), 0, centroids(0))
    with pytest.raises(JournalError, match='already'):
        journal.append(tile(0), 0, centroids(0))
    journal.append(tile(0), 0, centroids(0), replaced=True)
    assert journal.next_index == 1 and journal.tiles == 2
    journal.close()
    journal.close()
    with pytest.raises(JournalError, match='closed'):
        journal.append(tile(1), 1, centroids(1))
    assert outside_readers(tmp_path / 'j') == [(TILE_TOPIC, 0), (REPLACED_TOPIC, 0)]
    with MapJournal.open(tmp_path / 'j') as journal:
        assert journal.next_index == 1
        with pytest.raises(JournalError, match='already'):
            journal.append(tile(0), 0, centroids(0))
