"""
The rclpy floor of the observer's and the monitor's wire work: bare nodes with their topics.

Usage::

    python bench/floor_nodes.py observer|monitor [--ros-args ...]
    python bench/floor_nodes.py VARIANT TOPIC [--ros-args ...]   # `LEVERS`, or sink

Each is a plain ``rclpy`` node on the ``EventsExecutor`` (spun with timed
``spin_once``, as `beam_observer.ros.runner` spins the package's nodes) that
does on the wire exactly what the package's node does per sample at
``modes`` 40 and nothing else:

- **observer**: raw takes (``raw=True``) of ``outputs`` and ``inputs`` with
  the observer's QoS (``qos.samples``, ``qos.inputs`` and their depths at
  their defaults), empty callbacks, a 1 kHz wall-clock timer that publishes
  one pre-encoded 40-mode ``estimate`` (position and velocity) as bytes, on
  the observer's result QoS;
- **monitor**: raw takes of ``true_state`` and ``estimate``, empty callbacks.

The variants in `LEVERS` drop the inputs take (as if ``inputs`` were merged
into ``outputs``), the timer (publishing on each output instead), or both;
``bench_node_cpu.py levers`` runs them side by side, each publishing on
``estimate_<variant>`` (`lever_topic`) to one ``sink``.

`bench_node_cpu.py` runs them beside this checkout's ``plant_node`` (the
``floor`` case): the CPU of the package's node less that of its floor, in
the same round, is what the package's own Python costs per sample; the
floor itself is the least rclpy and Fast DDS charge for these topics.
"""

import sys

from beam_observer.config.schema import BY_NAME
from beam_observer.recorded.cdr import encode_joint_state
from beam_observer.ros.params import result_qos, sample_qos
import numpy as np
import rclpy
from rclpy.experimental import EventsExecutor
from sensor_msgs.msg import JointState

MODES = 40
RATE = 1000.0


def _defaults():
    """Return the QoS settings at their schema defaults (what the nodes use here)."""
    return {name: BY_NAME[name].default
            for name in ('qos.samples', 'qos.inputs', 'qos.depth', 'qos.inputs_depth')}


#: The observer-shaped variants (`LEVERS`): name -> (takes inputs, publishes from a timer).
LEVERS = {'observer': (True, True),                  # as the observer node: the floor
          'observer-on-sample': (True, False),       # no timer: publish on each output
          'observer-one-take': (False, True),        # outputs only (inputs merged into it)
          'observer-one-take-on-sample': (False, False)}


def lever_topic(name):
    """Return the estimate topic of variant `name` (``estimate_observer_on_sample``, ...)."""
    return 'estimate_' + name.replace('-', '_')


def build(kind, node, topic='estimate'):
    """Create `kind`'s subscriptions, timer and publisher on `node`; return the entities."""
    st = _defaults()
    keep = []
    if kind in LEVERS:
        inputs, timer = LEVERS[kind]
        pub = node.create_publisher(JointState, topic, result_qos(st))
        names = [f'mode_{j + 1}' for j in range(MODES)]
        raw = encode_joint_state(0, names, np.zeros(MODES), np.zeros(MODES), frame_id='corrected')
        keep.append(node.create_subscription(
            JointState, 'outputs', (lambda b: None) if timer else (lambda b: pub.publish(raw)),
            sample_qos(st), raw=True))
        if inputs:
            keep.append(node.create_subscription(JointState, 'inputs', lambda b: None,
                                                 sample_qos(st, 'qos.inputs'), raw=True))
        keep.append(pub)
        if timer:
            keep.append(node.create_timer(1.0 / RATE, lambda: pub.publish(raw)))
    elif kind == 'monitor':
        keep.append(node.create_subscription(JointState, 'true_state', lambda raw: None,
                                             sample_qos(st), raw=True))
        keep.append(node.create_subscription(JointState, 'estimate', lambda raw: None,
                                             result_qos(st), raw=True))
    elif kind == 'sink':          # takes every variant's estimate (`bench_node_cpu.py levers`)
        keep += [node.create_subscription(JointState, lever_topic(name), lambda raw: None,
                                          result_qos(st), raw=True) for name in LEVERS]
    else:
        raise SystemExit(f'floor_nodes.py: unknown kind {kind!r} (one of '
                         f'{", ".join(LEVERS)}, monitor, sink)')
    return keep


def main(argv=None):
    """Run one floor node until interrupted."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        raise SystemExit(__doc__.split('\n\n')[1])
    kind = argv[0]
    topic = argv[1] if len(argv) > 1 and not argv[1].startswith('-') else 'estimate'
    rclpy.init(args=argv)
    node = rclpy.create_node(f'floor_{kind}'.replace('-', '_'))
    keep = build(kind, node, topic)  # noqa: F841  (the entities live as long as the node)
    executor = EventsExecutor()
    executor.add_node(node)
    print(f'floor {kind} running', flush=True)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.05)      # spin() would busy-wait (runner.py)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
