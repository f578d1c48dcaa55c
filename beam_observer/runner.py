"""The ``main()`` shared by the node executables."""

import sys

from beam_observer.model.errors import ParameterError
import rclpy
from rclpy.executors import ExternalShutdownException


def run(node_class, prog, args=None):
    """
    Create and spin one node; invalid parameters exit with status 2 and one line.

    Parameters
    ----------
    node_class : type
        The node class, constructed without arguments.
    prog : str
        Executable name for messages.
    args : list of str, optional
        Command line (``--ros-args ...``); ``sys.argv`` by default.

    Returns
    -------
    int
        Exit status: 0 after a normal shutdown (SIGINT), 2 on invalid parameters.

    """
    rclpy.init(args=args)
    try:
        node = node_class()
    except ParameterError as err:
        print(f'{prog}: error: {err}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:          # noqa: B902
        # rclpy can fail inside a take or a wait set while SIGINT shuts the
        # context down (seen: 'Unable to convert call argument', 'context is
        # not valid'); that is a normal stop.  Anything else is a real error.
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
