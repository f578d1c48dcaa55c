"""The entries of every node: QoS, markers, diagnostics, the executor, the monitor's log."""

from beam_observer.config.schema.param import OBSERVER, Param, PERIOD, PLANT

# The nodes with a beam to draw and inputs to take.
_BEAM = (PLANT, OBSERVER)

SCHEMA = (
    Param('qos.samples', 'sensor_data', str, 'QoS of outputs and true_state',
          ('sensor_data', 'reliable')),
    Param('qos.inputs', 'reliable', str,
          'QoS of inputs: a lost input corrupts the estimate (a lost output does not)',
          ('sensor_data', 'reliable'), owners=_BEAM),
    Param('qos.depth', 1000, int, 'history depth of sample and result topics', low=1,
          high=100_000, why='at most 100 s of samples at 1 kHz kept per topic'),
    Param('qos.inputs_depth', 10000, int,
          'history depth of inputs (reliable: covers a link outage this many samples long)',
          low=1, high=100_000, owners=_BEAM,
          why='at most 100 s of samples at 1 kHz kept per topic'),
    Param('monitor.log_period', 1.0, float, 'time between ||e||^2 log lines', runtime=True,
          **PERIOD),
    Param('marker.rate', 20.0, float, 'deflection marker publish rate; 0 = off', unit='Hz',
          low=0.01, high=1000.0, off=0.0, owners=_BEAM, runtime=True),
    Param('marker.points', 64, int, 'points along the beam in the deflection marker', low=2,
          high=10_000, owners=_BEAM),
    Param('diagnostics.period', 1.0, float, 'time between /diagnostics messages (wall time)',
          runtime=True, rebuilds='the diagnostics timer', **PERIOD),
    Param('executor', 'events', str,
          'what spins the node (beam_observer.ros.runner), read once at start: events: '
          'rclpy.experimental.EventsExecutor (C++); single: SingleThreadedExecutor',
          ('events', 'single')),
    Param('autostart', True, bool,
          'managed node (beam_observer.ros.managed): configure and activate at start; '
          'false: wait unconfigured for ros2 lifecycle set (~/change_state)'),
)
