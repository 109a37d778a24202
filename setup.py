"""ament_python package definition for gdm_ros (works with colcon and with plain pip)."""
from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = 'gdm_ros'


def _tree(src: str, dst: str) -> list[tuple[str, list[str]]]:
    """Map every file under ``src`` to ``share/gdm_ros/<dst>/...``, keeping sub-folders."""
    entries = []
    for folder, _, files in os.walk(src):
        paths = [os.path.join(folder, f) for f in sorted(files) if not f.startswith('.')]
        if paths:
            rel = os.path.relpath(folder, src)
            entries.append((os.path.normpath(os.path.join('share', PACKAGE, dst, rel)), paths))
    return entries


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['resources/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + PACKAGE + '/launch', sorted(glob('launch/*.launch.py'))),
        ('share/' + PACKAGE + '/rviz', sorted(glob('rviz/*.rviz'))),
        ('share/' + PACKAGE + '/models', sorted(glob('gdm_ros/resources/*.pt'))),
        *_tree('bags', 'bags'),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='gdm_ros maintainers',
    maintainer_email='gdm-ros@example.com',
    description='Group diffusion map imagination for ROS 2 Jazzy',
    license='Apache-2.0',
    # The rule (README, "Entry points"): an executable that needs ROS (rclpy, ROS messages or rosbags) is the
    # main() of a module in gdm_ros/ros/, every other one of a module in gdm_ros/cli/. Tools a ROS user runs with
    # `ros2 run gdm_ros <name>` keep ROS-style names; the package's own pipeline steps are gdm_<step>.
    entry_points={
        'console_scripts': [
            # gdm_ros/ros/: need ROS
            'imagine_node = gdm_ros.ros.node.spin:imagine_node',  # signal handlers before the heavy imports
            'replay = gdm_ros.ros.bags.replay:main',
            'kitti360_to_bag = gdm_ros.ros.bags.kitti360_to_bag:main',
            'gdm_demo = gdm_ros.ros.demo:main',
            # gdm_ros/cli/: no ROS
            'gdm_imagine = gdm_ros.cli.imagine:main',
            'gdm_synth = gdm_ros.cli.synth:main',
            'gdm_blocks = gdm_ros.cli.blocks:main',
            'gdm_train = gdm_ros.cli.train:main',
            'gdm_distill = gdm_ros.cli.distill:main',
            'gdm_benchmark = gdm_ros.cli.benchmark:main',
        ],
    },
)
