"""Simulator + recognizer (+ recorder) with their YAML parameters, for ROS-native users.

    ros2 launch cf_recognition demo.launch.py model_path:=/path/to/model.npz [task:=A seed:=2]

The embedded default (no ROS distro, the pip wheels) runs without launch: ``make demo``
starts the same three processes itself.
"""
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory('cf_recognition')) / 'config'
    model_path = LaunchConfiguration('model_path')
    task = LaunchConfiguration('task')
    seed = LaunchConfiguration('seed')
    record = LaunchConfiguration('bag')
    return LaunchDescription([
        DeclareLaunchArgument('model_path', description='trained model file (.npz)'),
        DeclareLaunchArgument('task', default_value='A', description='simulated task: A, B or a YAML file'),
        DeclareLaunchArgument('seed', default_value='2', description='seed of the simulated run'),
        DeclareLaunchArgument('bag', default_value='live_run', description='recorder output bag'),
        Node(package='cf_recognition', executable='lwr_sim', name='lwr_sim', output='screen',
             parameters=[str(config / 'lwr_sim.yaml'),
                         {'task': task, 'seed': seed, 'wait_for_subscribers': 2}]),
        Node(package='cf_recognition', executable='recognizer', name='recognizer',
             output='screen',
             parameters=[str(config / 'recognizer.yaml'), {'model_path': model_path}]),
        Node(package='cf_recognition', executable='recorder', name='recorder', output='screen',
             parameters=[str(config / 'recorder.yaml'), {'output_path': record}]),
    ])
