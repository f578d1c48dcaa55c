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
    ros2 launch beam_observer beam_observer.launch.py overlay_file:=/path/to/calibrated.yaml
    ros2 launch beam_observer beam_observer.launch.py use_sim_time:=true publish_clock:=false
    ros2 launch beam_observer beam_observer.launch.py controller:=true
    ros2 launch beam_observer beam_observer.launch.py controller:=true damping_ratio:=0.005
    ros2 launch beam_observer beam_observer.launch.py controller:=true composed:=true
    ros2 launch beam_observer beam_observer.launch.py controller:=true monitor_nice:=0

With ``use_sim_time:=true`` the plant publishes ``/clock`` itself (``publish_clock``
follows ``use_sim_time`` unless given); set ``publish_clock:=false`` when something
else (a bag, a simulator) owns ``/clock``.

The arguments are checked before any node starts
(`beam_observer.config.launching.launch_plan`): a ``params_file`` that does not
exist or does not parse stops the launch at once with one line (the nodes would
otherwise run on their built-in defaults).  ``overlay_file`` is a second file
taken on top of it by every node (its values win), for example the
``calibrated.yaml`` that ``beam-observer identify`` writes; it is checked the same way.

With ``controller:=true`` a fourth node, ``controller_node``, closes the loop:
it reads ``estimate`` and publishes ``commands`` (u = -K zbar, the
``controller.*`` parameters of the same file), on simulated time unless
``use_sim_time`` is given (a plant behind the wall clock would make every
estimate stale to the controller), the observer publishes
each corrected estimate as its sample arrives (``observer.publish: sample``,
set here for the observer and the controller: the timer's reorder window
would delay every command by samples), and the plant (``plant.damping_ratio``)
and the model (``beam.damping_ratio`` of the observer and the controller, whose
design and spillover check use it) share one model damping: ``damping_ratio:=Z``,
else the first above 0 of the file's model damping for the observer, for the
controller, the file's plant damping, and 0.002 (the controller refuses every
design on the paper's lossless beam); a damped plant keeps its own damping, a
lossless one gets the model's.  If the controller cannot start (exit 2,
one line) the launch says so when it exits and again at the end.

``monitor_node`` runs ``monitor_nice`` steps nicer than the launch (default 10,
``nice -n 10`` as its launch prefix, before any ``--launch-prefix``): it is off the control loop,
and on a loaded machine it would otherwise take the core that a loop node needs
at each sample; ``monitor_nice:=0`` runs it as the others.

With ``composed:=true`` the same nodes, with the same parameters, run as one
``composed_node`` process on one executor (the estimate handed to the
controller in process): the file, then a generated file with each node's
overrides in its own ``/**/<node>`` block; if that process cannot start, the
launch says so as for the controller.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnShutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'beam_observer'
NAMESPACE = 'beam'


def _start(context, *args, **kwargs):
    """Check the arguments (one line and no node on a bad one) and return the nodes."""
    from beam_observer.config.launching import (
        ARGUMENTS, composed_exit_note, controller_exit_note, launch_plan, node_prefix,
        write_composed_parameters)
    plan = launch_plan({name: context.launch_configurations.get(name, '')
                        for name, _, _ in ARGUMENTS})
    actions = [LogInfo(msg=note) for note in plan.notes]
    exits = []

    def watch(node, exit_note):
        def on_exit(event, _context):
            note = exit_note(event.returncode)
            if note is None:
                return None
            exits.append(note)
            return [LogInfo(msg=note)]

        def on_shutdown(_event, _context):
            return [LogInfo(msg=note) for note in exits]

        actions.append(RegisterEventHandler(OnProcessExit(target_action=node,
                                                          on_exit=on_exit)))
        actions.append(RegisterEventHandler(OnShutdown(on_shutdown=on_shutdown)))

    if plan.composed:
        # one process; no name= (it would rename every node of it to one name)
        node = Node(package=PACKAGE, executable='composed_node', namespace=NAMESPACE,
                    arguments=list(plan.nodes),
                    parameters=[*plan.files, write_composed_parameters(plan)],
                    output='screen')
        actions.append(node)
        watch(node, composed_exit_note)
        return actions
    given = context.launch_configurations
    for executable, overrides in plan.nodes.items():
        # the monitor's nice -n N, then any --launch-prefix (None: launch's own rule)
        prefix = node_prefix(plan, executable, given.get('launch-prefix', ''),
                             given.get('launch-prefix-filter', ''))
        # (exec_name: launch names a process after cmd[0], which a prefix makes `nice`)
        extra = {} if prefix is None else {'prefix': prefix, 'exec_name': executable}
        node = Node(package=PACKAGE, executable=executable, name=executable,
                    namespace=NAMESPACE, parameters=[*plan.files, overrides],
                    output='screen', **extra)
        actions.append(node)
        if executable == 'controller_node':
            watch(node, controller_exit_note)
    return actions


def generate_launch_description():
    """Return the launch description: the arguments, then the checked nodes."""
    from beam_observer.config.launching import ARGUMENTS
    defaults = {
        'params_file': os.path.join(get_package_share_directory(PACKAGE), 'config',
                                    'beam.yaml'),
        'publish_clock': LaunchConfiguration('use_sim_time'),
    }
    actions = [DeclareLaunchArgument(name, default_value=defaults.get(name, default),
                                     description=description)
               for name, default, description in ARGUMENTS]
    actions.append(OpaqueFunction(function=_start))
    return LaunchDescription(actions)
