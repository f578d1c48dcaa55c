"""
A test publisher that drives an observer-only pipeline: /clock (simulated time) and samples.

Shared by test_bad_input.py and test_observer_node_faults.py (the `feeding`
context gives the pipeline both use).
"""

import contextlib
import itertools

from beam_observer.ros.messages import joint_state, ns_to_stamp
from beam_observer.testing import Pipeline
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

NS = 1_000_000_000
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
# observer-only pipeline: reliable samples, no reorder window, short timeouts
OVERRIDES = {'modes': 8, 'qos.samples': 'reliable', 'observer.reorder_window': 0.0,
             'observer.max_future': 0.1, 'observer.sensor_timeout': 0.05}
_COUNTER = itertools.count()


class Feeder:
    """Publish /clock, outputs and inputs to the pipeline's observer; record /diagnostics."""

    def __init__(self, pipe):
        self.pipe = pipe
        self.obs = pipe.observer
        probe = pipe.probe
        self.clock = probe.create_publisher(Clock, '/clock', 10)
        self.outputs = probe.create_publisher(JointState, 'outputs', RELIABLE)
        self.inputs = probe.create_publisher(JointState, 'inputs', RELIABLE)
        self.diag = []
        probe.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, 100)
        assert pipe.spin_until(lambda: self.outputs.get_subscription_count() > 0, 5)
        self.now = 1 * NS

    def tick(self, t_ns):
        """
        Publish /clock at `t_ns`; return once the observer's timer has ticked at `t_ns` or later.

        The event waited for is the estimator's own record of its last tick
        (`StreamingEstimator.last_now_ns`; for a clock that goes back, the
        reset by the node's jump handler), not a span of wall time: on a
        loaded machine the timer callback can run well after the clock
        message arrived, and a test that reads the estimator before that
        tick sees the previous step.
        """
        self.now = t_ns
        before = self.obs.estimator.last_now_ns
        self.clock.publish(Clock(clock=ns_to_stamp(t_ns)))

        def ticked():
            last = self.obs.estimator.last_now_ns
            if before is not None and t_ns < before:
                # backwards (a restarted clock): the node's jump handler has reset the
                # estimator (no tick yet) or its timer has ticked at the earlier time
                return self.obs.get_clock().now().nanoseconds >= t_ns and (
                    last is None or t_ns <= last < before)
            return last is not None and last >= t_ns

        assert self.pipe.spin_until(ticked, 10), (
            f'the observer did not tick at {t_ns} ns within 10 s')

    def _seen(self):
        est = self.obs.estimator
        return est.pending + est.processed + sum(self.obs.rejected.values())

    def send(self, msg, topic='outputs'):
        """Publish `msg` on `topic` and wait until the observer has taken or refused it."""
        seen = self._seen()
        (self.outputs if topic == 'outputs' else self.inputs).publish(msg)
        assert self.pipe.spin_until(lambda: self._seen() > seen, 5)

    def send_sample(self, t_ns, y=None):
        """Send outputs `y` (default zero) stamped `t_ns`."""
        self.send(joint_state(t_ns, self.obs.output_names, np.zeros(5) if y is None else y))

    def stream(self, n=30):
        """Send `n` zero samples 1 ms apart, the clock following; then one more tick."""
        for _ in range(n):
            t = self.now + 1_000_000
            self.tick(t)
            self.send_sample(t)
        self.tick(self.now + 1_000_000)

    def publish_diagnostics(self):
        """Publish the node's diagnostics now; return the index of that message in `diag`."""
        n = len(self.diag)
        self.obs.publish_diagnostics()
        assert self.pipe.spin_until(lambda: any(
            s.name.endswith('observer_node: rate') for d in self.diag[n:] for s in d.status), 5)
        return next(i for i in range(n, len(self.diag))
                    if any(s.name.endswith('observer_node: rate') for s in self.diag[i].status))

    def statuses(self, index):
        """``{status name tail: DiagnosticStatus}`` of ``diag[index]``."""
        return {s.name.rsplit(': ', 1)[-1]: s for s in self.diag[index].status}


@contextlib.contextmanager
def feeding(ros_context, prefix):
    """Yield a `Feeder` on an observer-only pipeline in a fresh namespace ``<prefix>_<n>``."""
    with Pipeline(ros_context, OVERRIDES, nodes=('observer',),
                  namespace=f'{prefix}_{next(_COUNTER)}') as pipe:
        yield Feeder(pipe)
