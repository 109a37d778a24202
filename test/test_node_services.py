"""imagine_node's services called from a client node: ~/save_map and ~/finish, including the answers that say no."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from std_srvs.srv import Trigger

from conftest import wait_for
from node_helpers import Harness, straight_track

# real rclpy nodes in-process that wait for tiles and service answers: seconds a test here
pytestmark = pytest.mark.slow


def _trigger(h: Harness, service: str) -> Trigger.Response:
    client = h.client.create_client(Trigger, f'/imagine_node/{service}')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, 10.0)
    return future.result()


def test_save_map_answers_an_absolute_path_for_a_relative_output_dir(ros_context, ros_executor, tmp_path,
                                                                     monkeypatch):
    from gdm_ros.io.ply import read_ply

    monkeypatch.chdir(tmp_path)
    h = Harness(ros_context, ros_executor, output_dir='maps')
    positions, quats, stamps = straight_track(45.0, step=1.0)
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(1)
    response = _trigger(h, 'save_map')
    assert response.success, response.message
    path = Path(response.message)
    assert path.is_absolute() and path.parent == tmp_path / 'maps' and path.suffix == '.ply'
    points, _ = read_ply(path)
    np.testing.assert_allclose(points, h.node.session.snapshot()[0], atol=1e-3)


def test_save_map_fails_with_the_reason_on_an_empty_map_or_an_unwritable_folder(ros_context, ros_executor,
                                                                                tmp_path):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a folder')
    h = Harness(ros_context, ros_executor, output_dir=str(blocker / 'maps'))
    response = _trigger(h, 'save_map')
    assert not response.success and 'empty' in response.message, response.message
    positions, quats, stamps = straight_track(45.0, step=1.0)
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(1)
    response = _trigger(h, 'save_map')
    assert not response.success and 'could not save the map' in response.message, response.message
    assert str(blocker) in response.message
    assert not list(tmp_path.rglob('*.ply'))


def test_finish_says_what_it_will_do_and_when_nothing_is_left(ros_context, ros_executor):
    h = Harness(ros_context, ros_executor)
    first = _trigger(h, 'finish')
    assert first.success and 'no poses' in first.message, first.message
    positions, quats, stamps = straight_track(75.0, step=1.0)
    h.drive(positions, quats, stamps, every=15)
    assert h.wait_tiles(2)
    response = _trigger(h, 'finish')
    assert response.success and response.message == 'imagining the track up to 75 m', response.message
    assert h.wait_tiles(3) and h.node.session.wait_until_published(10.0)
    again = _trigger(h, 'finish')
    assert again.success and again.message.startswith('nothing left to imagine'), again.message
    assert '75 m' in again.message and len(h.tiles) == 3
