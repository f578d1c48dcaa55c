"""
``composed_node``: several of the package's nodes in one process, on one executor.

Usage::

    ros2 run beam_observer composed_node [plant] observer controller [monitor] --ros-args ...

The rclpy counterpart of manual composition: the nodes named before
``--ros-args`` (``plant``, ``observer``, ``controller``, ``monitor``; the
``_node`` suffix may be given) are built in one process and spun on one
executor (`beam_observer.ros.runner.run_nodes`: the ``executor``
parameter, SIGINT and SIGTERM as for one node).  Each keeps its own name
(``plant_node``, ...), parameters and topics, exactly as when run alone:
the ``--ros-args`` rules (``-r __ns:=``, ``--params-file``, ``-p``) are
the process's, and a parameter file's ``/**`` block applies to every node,
its ``/**/observer_node`` block to the observer only.  ``-r __node:=``
would rename every node of the process to one name: use per-node blocks
and leave the names alone.

The estimate without a DDS round trip.  With ``observer`` and
``controller`` in the process, and the controller's ``estimate`` the
topic the observer publishes (the same resolved name), the observer hands
each estimate it publishes, as the same serialized bytes, to the
controller's handler directly (`connect_estimate`: before it publishes
them on ``estimate`` for everyone else), and the controller's own
``estimate`` subscription is destroyed, so that each estimate reaches it
once (a controller configured later creates none: managed nodes,
`beam_observer.ros.managed`; an inactive controller ignores them).  The
estimate is then published over DDS only while someone else
subscribes (``monitor``, ``record``, ``ros2 topic echo``).  The controller
then hears only this observer: a second publisher on ``estimate`` (another
process's observer) no longer reaches it.

Bad command lines exit with status 2 and one line: an unknown node name, a
name given twice, no name, or nodes whose parameters name different
executors; an invalid parameter as for a single node.
"""

import sys
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from beam_observer.recorded.errors import one_line

PROG = 'composed_node'
#: The nodes composed_node can run: name -> (module, class).
NODES: Dict[str, Tuple[str, str]] = {
    'plant': ('beam_observer.ros.plant_node', 'PlantNode'),
    'observer': ('beam_observer.ros.observer_node', 'ObserverNode'),
    'controller': ('beam_observer.ros.controller_node', 'ControllerNode'),
    'monitor': ('beam_observer.ros.monitor_node', 'MonitorNode'),
}
#: Build order: the consumers first, the plant (which starts simulated time) last.
BUILD_ORDER = ('observer', 'controller', 'monitor', 'plant')
USAGE = (f'usage: {PROG} [plant] [observer] [controller] [monitor] --ros-args ... '
         '(one or more of ' + ', '.join(NODES) + ')')


class UsageError(ValueError):
    """A command line `composed_node` cannot run; ``str()`` is one line."""


def parse_names(argv: Sequence[str]) -> List[str]:
    """
    Return the node names given before ``--ros-args`` in `argv` (without the program).

    Parameters
    ----------
    argv : sequence of str
        ``sys.argv[1:]``.

    Returns
    -------
    list of str
        Names among `NODES`, in `BUILD_ORDER`.

    Raises
    ------
    UsageError
        An unknown or repeated name, or none.

    """
    argv = list(argv)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    names = []
    for arg in argv:
        name = arg.removesuffix('_node')
        if name not in NODES:
            raise UsageError(f'unknown node {one_line(arg, 60)!r}: expected one or more of '
                             + ', '.join(NODES))
        if name in names:
            raise UsageError(f'node {name!r} given twice')
        names.append(name)
    if not names:
        raise UsageError(USAGE)
    return [name for name in BUILD_ORDER if name in names]


def node_classes(names: Sequence[str]) -> Dict[str, type]:
    """Import and return the node classes of `names` (name -> class)."""
    import importlib
    return {name: getattr(importlib.import_module(NODES[name][0]), NODES[name][1])
            for name in names}


def connect_estimate(observer, controller) -> bool:
    """
    Hand the observer's estimates to the controller in process; drop its DDS subscription.

    Only when the controller's ``estimate`` subscription is on the topic the
    observer publishes (same resolved name, remappings and namespaces
    included); otherwise nothing changes.

    Parameters
    ----------
    observer : beam_observer.ros.observer_node.ObserverNode
        Its ``estimate_consumers`` get the controller's handler.
    controller : beam_observer.ros.controller_node.ControllerNode
        Its ``estimate`` subscription is destroyed.

    Returns
    -------
    bool
        Whether the two are now connected.

    """
    # (resolved names, remappings included: the nodes may not be configured yet
    # (autostart:=false), so their entities may not exist)
    topic = observer.resolve_topic_name('estimate')
    if controller.resolve_topic_name('estimate') != topic:
        return False
    for subscription in [s for s in controller.subscriptions if s.topic_name == topic]:
        controller.destroy_subscription(subscription)
    controller.estimate_in_process = True      # (configured again: no subscription)

    def consume(raw):
        if controller.lifecycle_active:        # an inactive controller takes no estimate
            controller.on_estimate(raw)
    consume.__wrapped__ = controller.on_estimate
    observer.estimate_consumers.append(consume)
    controller.get_logger().info(
        f'{topic} from {observer.get_fully_qualified_name()} in this process: taken '
        'directly, not over DDS (composed_node)')
    return True


def build(names: Sequence[str], nodes: List, context=None,
          classes: Optional[Dict[str, type]] = None,
          connect: Callable = connect_estimate) -> Dict[str, object]:
    """
    Construct the nodes of `names` into `nodes` (as built) and connect the estimate.

    Parameters
    ----------
    names : sequence of str
        From `parse_names`.
    nodes : list
        Each node is appended as soon as it exists (the runner destroys them).
    context : rclpy.Context, optional
        The default context if omitted; its arguments (``--ros-args``) give
        every node its parameters and remappings.
    classes : dict, optional
        From `node_classes` (imported here if omitted).
    connect : callable
        ``connect(observer, controller)`` when both are built.

    Returns
    -------
    dict
        name -> node.

    """
    classes = classes or node_classes(names)
    kwargs = {} if context is None else {'context': context}
    built = {}
    for name in names:
        node = classes[name](**kwargs)
        nodes.append(node)
        built[name] = node
    if 'observer' in built and 'controller' in built:
        connect(built['observer'], built['controller'])
    return built


def main(args: Optional[Sequence[str]] = None) -> int:
    """
    Run ``composed_node`` (module docstring); return the exit status.

    Parameters
    ----------
    args : sequence of str, optional
        The whole command line, program first (``sys.argv`` by default).

    """
    from beam_observer.ros.runner import run_nodes
    argv = list(sys.argv if args is None else args)
    try:
        names = parse_names(argv[1:])
    except UsageError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr, flush=True)
        return 2
    classes = node_classes(names)
    return run_nodes(lambda nodes: build(names, nodes, classes=classes), PROG, argv)


if __name__ == '__main__':
    raise SystemExit(main())
