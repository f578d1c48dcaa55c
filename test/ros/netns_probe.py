"""
Probe run inside a network namespace by test_faults: log the error and staleness as JSON lines.

Usage: ``python netns_probe.py OUT.jsonl`` (subscribes in namespace ``/beam``).
"""

import json
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState


def main():
    """Spin until SIGINT, appending one JSON object per message to ``sys.argv[1]``."""
    rclpy.init()
    node = rclpy.create_node('netns_probe', namespace='/beam')
    out = open(sys.argv[1], 'w', buffering=1)

    def on_error(m):
        e2 = float(np.sum(np.square(m.position)) + np.sum(np.square(m.velocity)))
        out.write(json.dumps({'t': m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                              'e': e2, 'wall': time.time()}) + '\n')

    def on_diag(m):
        for s in m.status:
            if s.name.endswith('observer_node: inputs'):
                out.write(json.dumps({'diag': s.message, 'level': s.level[0],
                                      'wall': time.time()}) + '\n')

    node.create_subscription(JointState, 'error', on_error,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass


if __name__ == '__main__':
    main()
