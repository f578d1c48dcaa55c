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
Launch the beam plant, the observer and the monitor (and the controller) in namespace /beam.

Usage (ROS 2 Jazzy)::

    ros2 launch beam_observer beam_observer.launch.py
    ros2 launch beam_observer beam_observer.launch.py use_sim_time:=true
    ros2 launch beam_observer beam_observer.launch.py params_file:=/path/to/beam.yaml
    ros2 launch beam_observer beam_observer.launch.py use_sim_time:=true publish_clock:=false
    ros2 launch beam_observer beam_observer.launch.py controller:=true

With ``use_sim_time:=true`` the plant publishes ``/clock`` itself (``publish_clock``
follows ``use_sim_time`` unless given); set ``publish_clock:=false`` when something
else (a bag, a simulator) owns ``/clock``.

With ``controller:=true`` a fourth node, ``controller_node``, closes the loop:
it reads ``estimate`` and publishes ``commands`` (u = -K zbar, the
``controller.*`` parameters of the same file), and the observer publishes
each corrected estimate as its sample arrives (``observer.publish: sample``,
set here for the observer and the controller: the timer's reorder window
would delay every command by samples).  The controller refuses to start
(exit 2, one line) a design whose predicted closed loop with
``controller.check_modes`` plant modes is unstable: on the paper's lossless
beam (``plant.damping_ratio: 0``) give the beam's damping, e.g.
``plant.damping_ratio: 0.002`` in the parameter file.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'beam_observer'
NAMESPACE = 'beam'
NODES = ('plant_node', 'observer_node', 'monitor_node', 'controller_node')


def generate_launch_description():
    """Return the launch description: four arguments, the three nodes and the controller."""
    default_params_file = os.path.join(
        get_package_share_directory(PACKAGE), 'config', 'beam.yaml')

    use_sim_time = LaunchConfiguration('use_sim_time')
    params_file = LaunchConfiguration('params_file')
    publish_clock = LaunchConfiguration('publish_clock')
    controller = LaunchConfiguration('controller')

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
        DeclareLaunchArgument(
            'controller',
            default_value='false',
            description='Also start controller_node: u = -K zbar on commands (true/false).'),
    ]
    for executable in NODES:
        overrides = {'use_sim_time': use_sim_time}
        if executable == 'plant_node':
            # Under sim time somebody must publish /clock: by default the plant.
            overrides['plant.publish_clock'] = publish_clock
        if executable == 'observer_node':
            # without the controller as the file says; with it, one estimate per sample
            variants = [(UnlessCondition(controller), overrides),
                        (IfCondition(controller), {**overrides, 'observer.publish': 'sample'})]
        elif executable == 'controller_node':
            # only with controller:=true (IfCondition reads 'true'/'false')
            variants = [(IfCondition(controller), {**overrides, 'observer.publish': 'sample'})]
        else:
            variants = [(None, overrides)]
        for condition, values in variants:
            actions.append(Node(
                package=PACKAGE,
                executable=executable,
                name=executable,
                namespace=NAMESPACE,
                # The value of use_sim_time is a substitution: launch_ros evaluates
                # it and loads it as YAML, so 'false'/'true' become booleans.
                parameters=[params_file, values],
                output='screen',
                **({'condition': condition} if condition is not None else {}),
            ))
    return LaunchDescription(actions)
