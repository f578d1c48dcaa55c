"""
The closed loop in the harness (issue 14): plant, observer, monitor and controller.

What a user does to test their gains in pytest: ``Pipeline(..., nodes=('plant',
'observer', 'monitor', 'controller'))``.  The plant is richer than the
controller's model (100 modes against N = 16, lightly damped), judged by its
own ``true_state``; everything is measured in simulated time (stamps), so a
loaded machine only makes the test slower.
"""

from beam_observer.testing import Pipeline
import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

FOUR = ('plant', 'observer', 'monitor', 'controller')
# Free vibration from the paper's start on a lightly damped 100-mode beam (zeta = 0.002:
# bare aluminium), the default controller (modes 1-4 weighted), 1/4 real time.
LOOP = {'modes': 16, 'plant.modes': 100, 'plant.damping_ratio': 0.002, 'beam.damping_ratio': 0.002,
        'plant.input.kind': 'command', 'observer.publish': 'sample'}
HORIZON = 2.0


def _energies(ros_context, namespace, nodes, **controller):
    """Run until true_state reaches HORIZON s; return (t, E, E of modes 1-4, pipeline facts)."""
    with Pipeline(ros_context, LOOP, namespace=namespace, nodes=nodes,
                  plant={'plant.real_time_factor': 0.25}, controller=controller) as pipe:
        rec = pipe.record('true_state', JointState, QoSProfile(
            depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT), transform=lambda m: (
                m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                0.5 * float(np.dot(m.position, m.position) + np.dot(m.velocity, m.velocity)),
                0.5 * float(np.dot(m.position[:4], m.position[:4])
                            + np.dot(m.velocity[:4], m.velocity[:4]))))
        assert pipe.spin_until(lambda: len(rec) and rec[-1][0] >= HORIZON, 300), \
            f'sim time reached {rec[-1][0] if len(rec) else None}'
        facts = {'commands': 0, 'clipped': 0}
        if 'controller' in pipe.nodes:
            ctl = pipe.controller
            facts = {'commands': ctl.commands, 'clipped': ctl.clipped,
                     'stale_events': ctl.stale_events, 'verdict': ctl.design.verdict()}
        facts['plant_commands_clipped'] = pipe.plant.clipped_commands
    t, e, low = (np.array(x) for x in zip(*rec.messages))
    return t, e, low, facts


def _at(t, e, second):
    return e[np.searchsorted(t, second)]


def test_controller_on_makes_the_energy_fall_much_faster_than_off(ros_context):
    t, e, low, off = _energies(ros_context, 'loop_off', FOUR, **{'controller.enabled': False})
    assert off['commands'] == 0
    tc, ec, lowc, on = _energies(ros_context, 'loop_on', FOUR)
    # the start is the same (the paper's start, all 100 modes)
    assert abs(ec[0] - e[0]) <= 1e-9 * e[0] and tc[0] == t[0] == 0.0
    fell_off = e[0] / _at(t, e, HORIZON)
    fell_on = ec[0] / _at(tc, ec, HORIZON)
    fell_on_low = lowc[0] / _at(tc, lowc, HORIZON)
    print(f'energy over {HORIZON:g} s: controller off fell {fell_off:.3g}x, on {fell_on:.3g}x '
          f'(modes 1-4: {fell_on_low:.3g}x); controller: {on}')
    # off: only the structural damping, wired from plant.damping_ratio through the plant
    # node: mode 1 (nearly all the energy) keeps exp(-2 zeta omega_1 t) = 0.86 in 2 s,
    # 1.16x down (lossless: 1x)
    assert 1.1 < fell_off < 1.3, fell_off
    # on: the LQR takes modes 1-4 down by orders (offline, class-level: about 1.9e3x);
    # 30x asked, and 20x more than with the controller off
    assert fell_on > 30 and fell_on > 20 * fell_off, (fell_on, fell_off)
    assert on['commands'] > 1000


def test_controller_true_with_the_shipped_config_closes_a_working_loop(ros_context):
    """
    Issue 23.5: what ``ros2 launch ... controller:=true`` starts, with ``config/beam.yaml``.

    Each node gets the shipped file's view for it and the launch's overrides for it
    (`beam_observer.config.launching.launch_plan`: the observer on ``sample``, the plant
    and the controller's check on one damping).  Before, the controller refused to start
    (exit 2: the lossless beam's spillover check).  Now it starts, commands, and the
    loop damps modes 1-4 (the shipped 1 N sine still drives the beam): their energy
    falls at least tenfold in the first simulated second and a half.
    """
    import os
    from beam_observer.config.launching import ARGUMENTS, launch_plan
    from beam_observer.config.settings import load_parameter_file
    config = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
        os.path.abspath(__file__)))), 'config', 'beam.yaml')
    arguments = {name: default for name, default, _ in ARGUMENTS}
    arguments.update(params_file=config, controller='true', use_sim_time='true',
                     publish_clock='true')
    plan = launch_plan(arguments)
    views = {}
    for executable, overrides in plan.nodes.items():
        values = load_parameter_file(config, executable)
        values.update({k: v for k, v in overrides.items() if k != 'use_sim_time'})
        views[executable.removesuffix('_node')] = values
    views['plant']['plant.real_time_factor'] = 0.25
    horizon = 1.5
    with Pipeline(ros_context, {}, namespace='loop_shipped', nodes=FOUR, **views) as pipe:
        assert pipe.plant.settings['plant.damping_ratio'] == 0.002
        assert pipe.controller.settings['beam.damping_ratio'] == 0.002
        rec = pipe.record('true_state', JointState, QoSProfile(
            depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT), transform=lambda m: (
                m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                0.5 * float(np.dot(m.position[:4], m.position[:4])
                            + np.dot(m.velocity[:4], m.velocity[:4]))))
        assert pipe.spin_until(lambda: len(rec) and rec[-1][0] >= horizon, 300), \
            f'sim time reached {rec[-1][0] if len(rec) else None}'
        commands, verdict = pipe.controller.commands, pipe.controller.design.verdict()
    t, low = (np.array(x) for x in zip(*rec.messages))
    print(f'modes 1-4: {low[0]:.3g} J at {t[0]:g} s, {_at(t, low, horizon):.3g} J at '
          f'{horizon:g} s; {commands} commands; {verdict}')
    assert commands > 100, commands
    assert _at(t, low, horizon) < 0.1 * low[0], (low[0], _at(t, low, horizon))
