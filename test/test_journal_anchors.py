"""The map journal's anchors (format 2): each tile's stations by stamp and its points per centroid come back after
a restart; a journal of format 1 (no stations) is still read, rewritten in format 2, and its tiles have none."""
from __future__ import annotations

import sys

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer
from rclpy.serialization import serialize_message

from gdm_ros.errors import JournalError
from gdm_ros.online.tile_records import TileAnchor
from gdm_ros.io.pointcloud2_cdr import serialize
from gdm_ros.online.journal.journal_cells import cells_message, packed_tile
from gdm_ros.online.journal.journal_format import LIBRARY, MSGTYPE, RECORD
from gdm_ros.online.journal.map_journal import CELLS_TOPIC, REPLACED_TOPIC, TILE_TOPIC, MapJournal, current_tiles
from gdm_ros.ros.bags.bagio import typestore
from gdm_ros.ros.node.journal import tile_message
from test_map_journal import CELL, T0, centroids, mcap_file, outside_readers, tile


def anchor(index: int) -> TileAnchor:
    """Tile ``index``'s anchor: 20 stations 50 ms apart, its points shared among its six centroids."""
    points = tile(index).width
    counts = np.full(6, points // 6)
    counts[0] += points - counts.sum()
    stamps = T0 + index * 10 ** 9 + 50_000_000 * np.arange(20, dtype=np.int64) + 123  # not whole milliseconds
    stations = np.stack([10.0 * index + np.arange(20.0), np.zeros(20), np.full(20, 0.25)], axis=1)
    return TileAnchor(index, T0 + index * 10 ** 9, stamps, stations, centroids(index), counts)


def test_a_tile_comes_back_with_its_anchor_and_a_replacement_with_the_moved_one(tmp_path):
    folder = tmp_path / 'journal'
    with MapJournal.open(folder, CELL, sync=False) as journal:
        for i in range(3):
            journal.append(tile(i), i, centroids(i), anchor=anchor(i))
        moved = anchor(1)
        moved = TileAnchor(1, moved.stamp, moved.station_stamps, moved.stations + 2.0, moved.centroids + 2.0,
                           moved.counts)
        journal.append(tile(1), 1, moved.centroids, replaced=True, anchor=moved)
    assert outside_readers(folder) == [(TILE_TOPIC, 0), (TILE_TOPIC, 1), (TILE_TOPIC, 2), (REPLACED_TOPIC, 1)]
    with MapJournal.open(folder, CELL, sync=False) as reopened:
        got = {t.index: t.read()[2] for t in current_tiles(reopened.recovered)}
    for i, want in ((0, anchor(0)), (1, moved), (2, anchor(2))):
        assert got[i] is not None and (got[i].index, got[i].stamp) == (i, want.stamp)
        np.testing.assert_array_equal(got[i].station_stamps, want.station_stamps)  # to the nanosecond
        np.testing.assert_array_equal(got[i].stations, want.stations)
        np.testing.assert_array_equal(got[i].centroids, want.centroids)
        np.testing.assert_array_equal(got[i].counts, want.counts)


def test_a_tile_without_an_anchor_comes_back_without_one(tmp_path):
    folder = tmp_path / 'journal'
    with MapJournal.open(folder, CELL, sync=False) as journal:
        journal.append(tile(0), 0, centroids(0))
    with MapJournal.open(folder, CELL, sync=False) as reopened:
        msg, keys, got = reopened.recovered[0].read()
    assert got is None and msg.width == tile(0).width and len(keys) == 6


def test_an_anchor_that_does_not_fit_its_centroids_is_refused(tmp_path):
    with MapJournal.open(tmp_path / 'journal', CELL, sync=False) as journal:
        bad = anchor(0)
        with pytest.raises(JournalError, match='point counts'):
            journal.append(tile(0), 0, centroids(0)[:4], anchor=bad)
        assert journal.tiles == 0


def write_format_1(folder, indices) -> None:
    """A journal as format 1 wrote it: each chunk holds the cells message and the tile, no stations."""
    folder.mkdir()
    with open(mcap_file(folder), 'wb') as stream:
        writer = Writer(stream, chunk_size=sys.maxsize, compression=CompressionType.NONE)
        writer.start(profile='ros2', library=LIBRARY)
        writer.add_metadata(RECORD, {'version': '1', 'cell': repr(CELL)})
        msgdef, _ = typestore().generate_msgdef(MSGTYPE, ros_version=2)
        schema = writer.register_schema(MSGTYPE, 'ros2msg', msgdef.encode())
        channels = {t: writer.register_channel(t, 'cdr', schema, {}) for t in (TILE_TOPIC, REPLACED_TOPIC,
                                                                            CELLS_TOPIC)}
        for i in indices:
            t = T0 + i
            cells = serialize(cells_message(centroids(i), None, packed_tile(tile(i))))
            writer.add_message(channels[CELLS_TOPIC], t, cells, t, sequence=i)
            # the tile as rclpy serializes it, as format 1 wrote it
            writer.add_message(channels[TILE_TOPIC], t, serialize_message(tile_message(tile(i))), t, sequence=i)
            writer.flush()
        writer.finish()


def test_a_journal_of_format_1_is_read_and_rewritten_in_format_2(tmp_path):
    folder = tmp_path / 'journal'
    write_format_1(folder, range(3))
    with MapJournal.open(folder, CELL, sync=False) as journal:
        assert journal.recovery.clean and journal.tiles == 3 and journal.next_index == 3
        read = [t.read() for t in journal.recovered]
        journal.append(tile(3), 3, centroids(3), anchor=anchor(3))
    assert [a for _, _, a in read] == [None, None, None]
    assert [m.width for m, _, _ in read] == [tile(i).width for i in range(3)]
    assert outside_readers(folder) == [(TILE_TOPIC, i) for i in range(4)]  # now a journal of format 2
    with MapJournal.open(folder, CELL, sync=False) as reopened:
        anchors = [t.read()[2] for t in reopened.recovered]
    assert anchors[:3] == [None, None, None] and anchors[3] is not None
