# Copyright 2026 beam_observer developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Launch the beam plant, the observer and the monitor in namespace /beam.

Usage (ROS 2 Jazzy)::

    ros2 launch beam_observer beam_observer.launch.py
    ros2 launch beam_observer beam_observer.launch.py use_sim_time:=true
    ros2 launch beam_observer beam_observer.launch.py params_file:=/path/to/beam.yaml
    ros2 launch beam_observer beam_observer.launch.py use_sim_time:=true publish_clock:=false

With ``use_sim_time:=true`` the plant publishes ``/clock`` itself (``publish_clock``
follows ``use_sim_time`` unless given); set ``publish_clock:=false`` when something
else (a bag, a simulator) owns ``/clock``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'beam_observer'
NAMESPACE = 'beam'
NODES = ('plant_node', 'observer_node', 'monitor_node')


def generate_launch_description():
    """Return the launch description: three arguments and three nodes."""
    default_params_file = os.path.join(
        get_package_share_directory(PACKAGE), 'config', 'beam.yaml')

    use_sim_time = LaunchConfiguration('use_sim_time')
    params_file = LaunchConfiguration('params_file')
    publish_clock = LaunchConfiguration('publish_clock')

    actions = [
        DeclareLaunchArgument(
            'use_sim_time',
            default_value='false',
            description='Use simulated time from /clock (true/false).'),
        DeclareLaunchArgument(
            'params_file',
            default_value=default_params_file,
            description='Parameter file for all nodes (ros__parameters under /**).'),
        DeclareLaunchArgument(
            'publish_clock',
            default_value=use_sim_time,
            description='The plant drives /clock (default: the value of use_sim_time).'),
    ]
    for executable in NODES:
        overrides = {'use_sim_time': use_sim_time}
        if executable == 'plant_node':
            # Under sim time somebody must publish /clock: by default the plant.
            overrides['plant.publish_clock'] = publish_clock
        actions.append(Node(
            package=PACKAGE,
            executable=executable,
            name=executable,
            namespace=NAMESPACE,
            # The value of use_sim_time is a substitution: launch_ros evaluates
            # it and loads it as YAML, so 'false'/'true' become booleans.
            parameters=[params_file, overrides],
            output='screen',
        ))
    return LaunchDescription(actions)
