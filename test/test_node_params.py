"""imagine_node's parameters as the ROS command line sees them: the params file under any name and namespace, and
the descriptors, types and ranges through the parameter services of a real client node."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import rclpy
import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.parameter import Parameter

from conftest import wait_for
from gdm_ros.errors import ConfigError
from gdm_ros.ros.node import params
from gdm_ros.ros.node.imagine_node import ImagineNode

PARAMS_FILE = Path(__file__).resolve().parents[1] / 'config' / 'imagine_node.yaml'


def _call(client_node, srv_type, name: str, request):
    client = client_node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=5.0), name
    future = client.call_async(request)
    assert wait_for(future.done, 5.0), name
    return future.result()


@pytest.fixture
def robot1(ros_context, ros_executor, tmp_path):
    """The node renamed and namespaced, with a params file keyed ``/**`` (plus a client node)."""
    values = yaml.safe_load(PARAMS_FILE.read_text())['/**']['ros__parameters']
    values.update(model='none', tile_length=25.0, width=12.5, sensor_frames=['lidar'],
                  sensor_mountings=[0.5, 0.0, 1.8, 0.0, 0.0, 0.0])
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
    node = ImagineNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(path),
                                                      '-r', '__node:=imaginer', '-r', '__ns:=/robot1'])
    client = rclpy.create_node('param_client', context=ros_context)
    ros_executor.add_node(node)
    ros_executor.add_node(client)
    return node, client, values


def test_params_file_applies_under_a_remapped_name_and_namespace(robot1):
    node, _, values = robot1
    assert node.get_fully_qualified_name() == '/robot1/imaginer'
    for name, value in values.items():
        assert node.get_parameter(name).value == value, name
    cfg = node.session.config
    assert cfg.node.tile_length == 25.0 and cfg.corridor.width == 12.5 and cfg.node.sensor_frames == ('lidar',)


def test_describe_parameters_tells_types_ranges_constraints_and_read_only(robot1):
    _, client, _ = robot1
    names = ['width', 'mode', 'steps', 'tile_length', 'sampler', 'width_range', 'sensor_frames', 'seed',
             'save_on_shutdown']
    response = _call(client, DescribeParameters, '/robot1/imaginer/describe_parameters',
                     DescribeParameters.Request(names=names))
    got = {d.name: d for d in response.descriptors}
    assert got['width'].type == ParameterType.PARAMETER_DOUBLE and not got['width'].read_only
    r = got['width'].floating_point_range[0]
    assert (r.from_value, r.to_value) == (1.0, 100.0)
    assert got['mode'].type == ParameterType.PARAMETER_INTEGER and not got['mode'].read_only
    assert (got['mode'].integer_range[0].from_value, got['mode'].integer_range[0].to_value) == (1, 3)
    assert got['mode'].additional_constraints == 'one of 1, 2, 3'
    assert got['steps'].integer_range[0].from_value == 1 and not got['steps'].read_only
    assert got['tile_length'].read_only and got['tile_length'].floating_point_range[0].from_value == 1.0
    assert got['sampler'].type == ParameterType.PARAMETER_STRING and 'ddim' in got['sampler'].additional_constraints
    assert got['width_range'].type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert '0 < low <= high' in got['width_range'].additional_constraints
    assert got['sensor_frames'].type == ParameterType.PARAMETER_STRING_ARRAY
    assert got['seed'].integer_range[0].from_value == 0
    assert got['save_on_shutdown'].type == ParameterType.PARAMETER_BOOL
    assert all(d.description for d in got.values())
    # Every parameter is statically typed.
    everything = _call(client, DescribeParameters, '/robot1/imaginer/describe_parameters',
                       DescribeParameters.Request(names=list(params.PARAMETERS)))
    assert all(not d.dynamic_typing and d.type != ParameterType.PARAMETER_NOT_SET for d in everything.descriptors)


def _set(client, name: str, value: ParameterValue):
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)])
    return _call(client, SetParameters, '/robot1/imaginer/set_parameters', request).results[0]


def test_set_parameters_keeps_the_type_and_refuses_with_reasons(robot1):
    node, client, _ = robot1
    # `ros2 param set /robot1/imaginer width 25` sends an integer: taken as the double 25.0.
    result = _set(client, 'width', ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=25))
    assert result.successful, result.reason
    got = _call(client, GetParameters, '/robot1/imaginer/get_parameters', GetParameters.Request(names=['width']))
    assert got.values[0].type == ParameterType.PARAMETER_DOUBLE and got.values[0].double_value == 25.0
    assert node.session.config.corridor.width == 25.0
    for bad in (math.nan, math.inf, 150.0):
        result = _set(client, 'width', ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=bad))
        assert not result.successful and 'width' in result.reason and 'range' in result.reason, result.reason
    result = _set(client, 'steps', ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=4.0))
    assert not result.successful and 'type' in result.reason  # an integer parameter stays one
    result = _set(client, 'tile_length', ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=40.0))
    assert not result.successful and 'read-only' in result.reason
    result = _set(client, 'mode', ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=2))
    assert result.successful and node.session.config.corridor.mode == 2
    assert node.get_parameter('width').type_ == Parameter.Type.DOUBLE


@pytest.mark.parametrize('name, value, message', [
    ('width', float('nan'), 'must be finite'),
    ('sensor_mountings', [0.0, 0.0, float('inf'), 0.0, 0.0, 0.0], 'must be finite'),
    ('tile_length', 'long', 'expected a number'),
    ('mode', 5, 'not one of [1, 2, 3]'),
])
def test_bad_start_up_values_name_the_parameter(ros_context, name, value, message):
    overrides = [Parameter('model', value='none'), Parameter(name, value=value)]
    if name == 'sensor_mountings':
        overrides.append(Parameter('sensor_frames', value=['lidar']))
    with pytest.raises(ConfigError) as info:
        ImagineNode(context=ros_context, parameter_overrides=overrides)
    assert info.value.key == name and message in info.value.reason, info.value


def test_an_integer_given_at_start_up_for_a_double_is_that_double(ros_context):
    node = ImagineNode(context=ros_context, parameter_overrides=[
        Parameter('model', value='none'), Parameter('width', value=25), Parameter('width_range', value=[10, 30])])
    try:
        assert node.get_parameter('width').type_ == Parameter.Type.DOUBLE and node.get_parameter('width').value == 25.0
        assert node.get_parameter('width_range').type_ == Parameter.Type.DOUBLE_ARRAY
        assert node.session.config.corridor.width_range == (10.0, 30.0)
    finally:
        node.destroy_node()


#: issue 15's parameters (track faults, corrections, bounded work per tile) and their ranges in the config model
FAULT_PARAMETERS = {
    'max_gap': (0.01, 3600.0), 'reanchor_distance': (1.0, 100000.0), 'correction_tolerance': (1e-6, 1000.0),
    'correction_heading': (1e-6, 3.2), 'max_correction': (0.01, 100000.0), 'correction_bend': (0.001, 1000.0),
    'max_sparse_points': (1, 1_000_000),
}


def test_fault_parameters_are_typed_ranged_and_read_only(robot1):
    node, client, _ = robot1
    response = _call(client, DescribeParameters, '/robot1/imaginer/describe_parameters',
                     DescribeParameters.Request(names=list(FAULT_PARAMETERS)))
    for d in response.descriptors:
        lo, hi = FAULT_PARAMETERS[d.name]
        r = d.integer_range[0] if d.type == ParameterType.PARAMETER_INTEGER else d.floating_point_range[0]
        assert (r.from_value, r.to_value) == (lo, hi) and d.read_only and d.description, d.name
    # a run-time change of the track's rules would make the track judge its own past by other rules
    result = _set(client, 'max_gap', ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=60.0))
    assert not result.successful and 'read-only' in result.reason
    assert node.session.config.node.max_gap == 5.0


@pytest.mark.parametrize('name, value, message', [
    ('max_gap', float('nan'), 'must be finite'),
    ('reanchor_distance', float('inf'), 'must be finite'),
    ('correction_tolerance', float('nan'), 'must be finite'),
    ('correction_heading', 4.0, 'is outside [1e-06, 3.2]'),
    ('max_correction', float('nan'), 'must be finite'),
    ('correction_bend', 0.0, 'is outside'),
    ('max_sparse_points', 0, 'is outside'),
])
def test_bad_fault_parameters_at_start_up_name_the_parameter(ros_context, name, value, message):
    with pytest.raises(ConfigError) as info:
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('model', value='none'),
                                                              Parameter(name, value=value)])
    assert info.value.key == name and message in info.value.reason, info.value


def test_a_density_that_does_not_fit_in_memory_is_refused_with_the_reason(ros_context, ros_executor):
    # 4 joined tiles of 30 m: one generation of 120 m holds at most 29,826 points per metre in 2 GiB
    with pytest.raises(ConfigError) as info:
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('model', value='none'),
                                                              Parameter('points_per_meter', value=40000.0)])
    assert info.value.key == 'points_per_meter' and 'at most 29,826 fit in 2 GiB' in info.value.reason
    # fewer joined tiles: a 60 m generation takes that density
    node = ImagineNode(context=ros_context, parameter_overrides=[
        Parameter('model', value='none'), Parameter('points_per_meter', value=40000.0),
        Parameter('max_tiles_per_run', value=2)])
    ros_executor.add_node(node)
    assert node.session.config.imagine.points_per_meter == 40000.0
    # at run time the density is read-only: a change is refused with the reason, the density stays
    result = node.set_parameters([Parameter('points_per_meter', value=90000.0)])[0]
    assert not result.successful and 'read-only' in result.reason
    assert node.session.config.imagine.points_per_meter == 40000.0


def test_steps_above_the_checkpoints_schedule_are_refused_at_set_and_start_time(robot1, ros_context):
    """issue 27, item 5: 1001-100000 steps were accepted, and every tile failed in the sampler."""
    node, client, values = robot1
    described = _call(client, DescribeParameters, '/robot1/imaginer/describe_parameters',
                      DescribeParameters.Request(names=['steps'])).descriptors[0]
    r = described.integer_range[0]
    assert (r.from_value, r.to_value) == (1, 1000) and 'num_train_timesteps' in described.additional_constraints
    result = _set(client, 'steps', ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=1001))
    assert not result.successful and 'out of range' in result.reason and '1000' in result.reason, result.reason
    assert node.session.config.sampling.steps == values['steps']
    result = _set(client, 'steps', ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=1000))
    assert result.successful and node.session.config.sampling.steps == 1000
    with pytest.raises(ConfigError) as info:
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('model', value='none'),
                                                              Parameter('steps', value=5000)])
    assert info.value.key == 'steps' and "1000 timesteps of the checkpoint's noise schedule" in info.value.reason


def test_the_range_of_steps_follows_the_loaded_checkpoints_schedule(robot1):
    """A checkpoint trained on 50 timesteps: `ros2 param describe` says 50, and 60 is refused with the reason."""
    import dataclasses

    from gdm_ros.config import GdmConfig

    node, client, _ = robot1
    base = GdmConfig()
    base = base.replace(schedule=dataclasses.replace(base.schedule, num_train_timesteps=50))
    params.fit_to_checkpoint(node, base)
    node._base = base  # what the node validates changes against (the checkpoint's configuration)
    described = _call(client, DescribeParameters, '/robot1/imaginer/describe_parameters',
                      DescribeParameters.Request(names=['steps'])).descriptors[0]
    assert described.integer_range[0].to_value == 50
    result = _set(client, 'steps', ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=60))
    assert not result.successful and 'out of range' in result.reason, result.reason
    with pytest.raises(ConfigError) as info:
        params.build_config({**params.values(node), 'steps': 60}, base)
    assert info.value.key == 'steps' and 'more than the 50 timesteps' in info.value.reason
    result = _set(client, 'steps', ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=50))
    assert result.successful and node.session.config.sampling.steps == 50
    node.set_parameters([Parameter('steps', value=10)])
    with pytest.raises(ConfigError):  # a checkpoint whose schedule is shorter than the steps set
        params.fit_to_checkpoint(node, base.replace(schedule=dataclasses.replace(base.schedule,
                                                                                 num_train_timesteps=5)))


def test_the_distilled_sampler_takes_only_the_steps_of_the_checkpoints_students(ros_context, ros_executor):
    """issue 28: `steps` with the distilled sampler names a student; one the checkpoint lacks is refused, at start
    and when set, with the step counts it has."""
    from gdm_ros.training.checkpoints import load_checkpoint

    students = sorted(getattr(load_checkpoint().model, 'students', {}))
    assert students, 'the shipped checkpoint has its students beside it (make distill)'
    missing = next(n for n in range(1, 50) if n not in students)
    with pytest.raises(ConfigError) as info:
        ImagineNode(context=ros_context, parameter_overrides=[Parameter('sampler', value='distilled'),
                                                              Parameter('steps', value=missing)])
    assert info.value.key == 'sampling.steps' and f'not {missing}' in info.value.reason
    node = ImagineNode(context=ros_context, parameter_overrides=[Parameter('sampler', value='distilled'),
                                                                 Parameter('steps', value=students[-1])])
    ros_executor.add_node(node)
    result = node.set_parameters([Parameter('steps', value=missing)])[0]
    assert not result.successful and 'students take' in result.reason, result.reason
    assert node.session.config.sampling.steps == students[-1]
    result = node.set_parameters([Parameter('steps', value=students[0])])[0]
    assert result.successful and node.session.config.sampling.steps == students[0]
