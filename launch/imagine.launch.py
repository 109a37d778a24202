"""Start imagine_node with a parameters file, under a namespace, with its topics remapped; optionally RViz2.

    ros2 launch gdm_ros imagine.launch.py
    ros2 launch gdm_ros imagine.launch.py namespace:=/robot1 params_file:=my_params.yaml \
        path_topic:=/slam/path sparse_topic:=/ouster/points use_rviz:=true
    ros2 launch gdm_ros imagine.launch.py --show-args      # every argument with its default

The default parameters file is the installed ``share/gdm_ros/config/imagine_node.yaml``; it is keyed ``/**`` so it
applies under any namespace and node name. The topic arguments are remappings of the node's relative names
(``path``, ``odom``, ``sparse_points``, ``imagined_map``): a relative target resolves in ``namespace``, an absolute
one (leading ``/``) is taken as it is. Remapping ``imagined_map`` moves only the whole map; the per-tile topics stay
``imagined_map/tile`` and ``imagined_map/tile_replaced`` in the namespace (ROS 2 remaps whole names only).

``use_rviz:=true`` also starts ``rviz2`` (from a ROS install; not on PyPI) with ``rviz/imagine.rviz``, in the same
namespace, its ``/imagined_map`` and ``/path`` displays remapped to the node's topics.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'gdm_ros'

# (name, default, description) of every launch argument.
ARGUMENTS = [
    ('params_file', PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', 'imagine_node.yaml']),
     'parameters file of imagine_node (ROS 2 YAML; keyed /** or by the node name)'),
    ('namespace', '', 'namespace of the node (and of rviz2), e.g. /robot1'),
    ('node_name', 'imagine_node', 'name of the node'),
    ('path_topic', 'path', 'nav_msgs/Path input (path_source: path)'),
    ('odom_topic', 'odom', 'nav_msgs/Odometry input (path_source: odom)'),
    ('sparse_topic', 'sparse_points', 'sensor_msgs/PointCloud2 sparse returns (optional input)'),
    ('map_topic', 'imagined_map', 'sensor_msgs/PointCloud2 output: the whole map, latched'),
    ('log_level', 'info', 'log level of the node: debug, info, warn, error'),
    ('use_rviz', 'false', 'also start rviz2 with the rviz config'),
    ('rviz_config', PathJoinSubstitution([FindPackageShare(PACKAGE), 'rviz', 'imagine.rviz']),
     'RViz2 configuration used with use_rviz:=true'),
]


def generate_launch_description() -> LaunchDescription:
    """The launch description that ``ros2 launch gdm_ros imagine.launch.py`` runs."""
    arg = LaunchConfiguration
    declared = [DeclareLaunchArgument(name, default_value=default, description=text)
                for name, default, text in ARGUMENTS]
    node = Node(
        package=PACKAGE, executable='imagine_node', name=arg('node_name'), namespace=arg('namespace'),
        parameters=[arg('params_file')],
        remappings=[('path', arg('path_topic')), ('odom', arg('odom_topic')),
                    ('sparse_points', arg('sparse_topic')), ('imagined_map', arg('map_topic'))],
        ros_arguments=['--log-level', arg('log_level')],
        output='screen', emulate_tty=True)
    rviz = Node(
        package='rviz2', executable='rviz2', name='rviz2', namespace=arg('namespace'),
        arguments=['-d', arg('rviz_config')],
        # The config names absolute topics; these rules send them to where the node's remapped topics are.
        remappings=[('/imagined_map', arg('map_topic')), ('/path', arg('path_topic'))],
        condition=IfCondition(arg('use_rviz')), output='screen')
    return LaunchDescription([*declared, node, rviz])
