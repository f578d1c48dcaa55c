"""The beam's deflection ``w(x, t)`` as an RViz line strip (visualization_msgs/Marker)."""

from geometry_msgs.msg import Point
import numpy as np
from visualization_msgs.msg import Marker


class DeflectionMarker:
    """
    Precomputed map from modal state to deflection, and the Marker it fills.

    ``w(x) = sum_j q_j W_j(x)`` with ``q_j = xi_j / omega_j``: one matrix
    product per marker.

    Parameters
    ----------
    system : ModalSystem
        Must carry its spectrum (built from a beam).
    points : int
        Points along the beam.
    namespace : str
        Marker namespace (``true`` or ``estimate``).
    color : tuple of float
        RGBA in 0..1.
    frame_id : str
        TF frame of the beam (x along the beam, z the deflection, m).

    """

    def __init__(self, system, points, namespace, color, frame_id='beam'):
        length = system.spectrum.params.length
        self.x = np.linspace(0.0, length, points)
        self.shape = (system.spectrum.shapes(self.x) / system.omega[:, None]).T
        self.msg = Marker()
        self.msg.header.frame_id = frame_id
        self.msg.ns = namespace
        self.msg.id = 0
        self.msg.type = Marker.LINE_STRIP
        self.msg.action = Marker.ADD
        self.msg.pose.orientation.w = 1.0
        self.msg.scale.x = 0.01
        self.msg.color.r, self.msg.color.g, self.msg.color.b, self.msg.color.a = color
        # The points are built once; `fill` only writes their z.
        self.msg.points = [Point(x=float(a), y=0.0, z=0.0) for a in self.x]
        self._points = self.msg.points

    def deflection(self, xi):
        """``w(x)`` at the marker points (m) for modal displacements `xi`."""
        return self.shape @ xi

    def fill(self, stamp, xi):
        """Return the Marker for state `xi`, stamped `stamp`."""
        w = self.deflection(xi)
        self.msg.header.stamp = stamp
        for point, z in zip(self._points, w.tolist()):
            point.z = z
        return self.msg
