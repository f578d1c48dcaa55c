"""
``plant_node``: the beam simulated exactly, publishing what sensors would see.

At ``plant.rate`` it publishes, all stamped with the sample time ``t_k``:
``outputs`` (y in ``position``), ``inputs`` (u in ``effort``, held until the
next sample), ``true_state`` (xi in ``position``, eta in ``velocity``) and,
at ``marker.rate``, the true deflection on ``deflection``
(visualization_msgs/Marker).  The input comes from the signal generator
(``plant.input.*``) or, once a publisher appears on ``commands``
(std_msgs/Float64MultiArray, one value per input, the ros2_control
convention), from the latest valid command, held until the next.

With ``plant.publish_clock: true`` the plant owns simulated time: it
publishes ``/clock`` at ``t_k`` before each sample, at
``plant.real_time_factor`` simulated seconds per wall second (all nodes then
run with ``use_sim_time: true``).  Otherwise its samples follow the node
clock, stamped ``t_0 + k h`` exactly.
"""

from beam_observer import diagnostics
from beam_observer.estimator import NS
from beam_observer.markers import DeflectionMarker
from beam_observer.messages import JointStateWriter, ns_to_stamp
from beam_observer.model.analysis import paper_initial_error
from beam_observer.model.plant import input_vector, MeasurementNoise, ModalPlant
from beam_observer.params import (
    create_publisher, declare_settings, sample_qos, set_parameters_callback)
from beam_observer.runner import run
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker


class PlantNode(Node):
    """The plant simulator node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('plant_node', **kwargs)
        self.settings = declare_settings(self, 'plant')
        st = self.settings
        self.system = st.system()
        self.dt_ns = int(round(NS / st['plant.rate']))
        dt = self.dt_ns / NS
        z0 = paper_initial_error(self.system) if st['plant.initial_condition'] == 'paper' \
            else None
        sigma = st['plant.noise.sigma']
        noise = MeasurementNoise(sigma, self.system.n_outputs, st['plant.noise.seed']) \
            if any(s > 0 for s in sigma) else None
        self.plant = ModalPlant(self.system, dt, z0, noise)
        self.signals = [st.input_signal()]
        self.command = None
        self.rejected_commands = 0
        self.output_names = list(self.system.output_names)
        self.input_names = list(self.system.input_names)
        self.mode_names = list(self.system.mode_names)
        # Built once, filled in place per sample (no per-message allocation).
        self._inputs_msg = JointStateWriter(self.input_names, ('effort',))
        self._outputs_msg = JointStateWriter(self.output_names)
        self._true_msg = JointStateWriter(self.mode_names, ('position', 'velocity'))
        self.step_index = 0
        self.t0_ns = None
        self.rate = diagnostics.RateMeter()

        qos = sample_qos(st)
        self.pub_outputs = create_publisher(self, JointState, 'outputs', qos)
        self.pub_inputs = create_publisher(self, JointState, 'inputs',
                                           sample_qos(st, 'qos.inputs'))
        self.pub_true = create_publisher(self, JointState, 'true_state', qos)
        self.pub_marker = create_publisher(self, Marker, 'deflection', 10)
        self.pub_diag = create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        self.sub_commands = self.create_subscription(Float64MultiArray, 'commands',
                                                     self.on_command, 10)
        self.marker = DeflectionMarker(self.system, st['marker.points'], 'true',
                                       (0.1, 0.5, 0.9, 1.0))
        self._next_marker_ns = 0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if st['plant.publish_clock']:
            self.pub_clock = create_publisher(
                self, ClockMsg, '/clock',
                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            self.t0_ns = 0
            period = dt / st['plant.real_time_factor']
            # A steady timer: under use_sim_time a sim-time timer would wait for
            # the very clock this node is meant to publish.
            self.timer = self.create_timer(period, self.on_timer, clock=steady)
        else:
            self.pub_clock = None
            self.timer = self.create_timer(dt, self.on_timer)
        self.diag_timer = self.create_timer(st['diagnostics.period'], self.publish_diagnostics,
                                            clock=steady)
        set_parameters_callback(self, lambda: self.settings, self.apply_settings)
        self.get_logger().info(
            f'plant: {self.system.n_modes} modes at {st["plant.rate"]:g} Hz, input '
            f'{st["plant.input.kind"]} on {self.input_names[st["plant.input.channel"]]}, '
            f'initial condition {st["plant.initial_condition"]}'
            + (f', publishing /clock at {st["plant.real_time_factor"]:g}x real time'
               if st['plant.publish_clock'] else ''))

    def apply_settings(self, new):
        """Apply validated run-time changes (the input signal, the diagnostics period)."""
        self.signals = [new.input_signal()]
        if new['diagnostics.period'] != self.settings['diagnostics.period']:
            self.diag_timer.timer_period_ns = int(round(new['diagnostics.period'] * NS))
        self.settings = new

    def on_command(self, msg):
        """Take a command vector u (one value per input), held until the next."""
        u = np.asarray(msg.data, dtype=float)
        if u.shape != (self.system.n_inputs,) or not np.all(np.isfinite(u)):
            self.rejected_commands += 1
            if self.rejected_commands in (1, 10, 100) or self.rejected_commands % 1000 == 0:
                self.get_logger().warning(
                    f'rejected command {list(msg.data)[:8]}: expected '
                    f'{self.system.n_inputs} finite values {self.input_names}; '
                    'holding the previous input')
            return
        self.command = u

    def current_input(self, t):
        """Return u at time `t` (s): the latest command if commanded, else the generator."""
        if self.command is not None and self.sub_commands.get_publisher_count() > 0:
            return self.command
        return input_vector(self.signals, self.system.n_inputs, t)

    def on_timer(self):
        """Publish the sample at ``t_k`` and advance the plant to ``t_{k+1}``."""
        if self.t0_ns is None:
            self.t0_ns = self.get_clock().now().nanoseconds
        t_ns = self.t0_ns + self.step_index * self.dt_ns
        stamp = ns_to_stamp(t_ns)
        if self.pub_clock is not None:
            self.pub_clock.publish(ClockMsg(clock=stamp))
        plant = self.plant
        u = self.current_input(plant.time)
        self.pub_inputs.publish(self._inputs_msg.fill(t_ns, u))
        self.pub_outputs.publish(self._outputs_msg.fill(t_ns, plant.output()))
        self.pub_true.publish(self._true_msg.fill(t_ns, plant.xi, plant.eta))
        rate = self.settings['marker.rate']
        if rate > 0 and t_ns >= self._next_marker_ns:
            self._next_marker_ns = t_ns + int(NS / rate)
            self.pub_marker.publish(self.marker.fill(stamp, plant.xi))
        plant.step(u)
        self.step_index += 1
        self.rate.tick()

    def publish_diagnostics(self):
        """Publish the achieved rate and the input source."""
        name = self.get_fully_qualified_name()
        st = self.settings
        t_sim = (self.step_index * self.dt_ns) / NS
        rate, wall_rate = self.rate.take(t_sim)
        wanted_wall = st['plant.rate'] * (st['plant.real_time_factor']
                                          if st['plant.publish_clock'] else 1.0)
        level = diagnostics.WARN if np.isfinite(wall_rate) and wall_rate < 0.9 * wanted_wall \
            else diagnostics.OK
        source = 'commands' if (self.command is not None and
                                self.sub_commands.get_publisher_count() > 0) else 'generator'
        statuses = [
            diagnostics.status(name, 'rate', level,
                               f'{wall_rate:.1f} samples per wall second of {wanted_wall:g} '
                               'requested',
                               {'requested_hz': st['plant.rate'], 'achieved_wall_hz':
                                f'{wall_rate:.3f}', 'sim_time': f'{t_sim:.6f}',
                                'steps': self.step_index, 'energy': f'{self.plant.energy():.6g}'}),
            diagnostics.status(name, 'commands',
                               diagnostics.WARN if self.rejected_commands else diagnostics.OK,
                               f'input from {source}; {self.rejected_commands} commands rejected',
                               {'source': source, 'rejected': self.rejected_commands}),
        ]
        self.pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(), statuses))


def main(args=None):
    """Run ``plant_node`` (``ros2 run beam_observer plant_node``)."""
    return run(PlantNode, 'plant_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
