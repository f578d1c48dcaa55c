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

The loop without DDS round trips.  Where a node of the process publishes a
topic that another node of it takes (the same resolved name: remappings
and namespaces included), the publisher hands each message, as the same
serialized bytes, to the taker's handler directly, before it publishes them
over DDS for everyone else, and the taker's own DDS subscription on that
topic is destroyed, so that each message reaches it once (`connect`,
`LINKS`):

- ``plant`` -> ``observer``: ``inputs``, then ``outputs`` (the observer holds
  the input from its stamp on);
- ``observer`` -> ``controller``: ``estimate``;
- ``controller`` -> ``plant``: ``commands``.

So ``composed_node plant observer controller`` runs a sample, its estimate
and its command in one call of the plant's timer, with no take.  A node
configured later creates no subscription on a topic it is handed (managed
nodes, `beam_observer.ros.managed`); an inactive taker ignores them.  A
handed-over topic is published over DDS only while someone else subscribes
(``monitor``, ``record``, ``ros2 topic echo``, a plant of another process).
The taker then hears only this publisher: a second publisher on the topic
(another process's observer) no longer reaches it.

Bad command lines exit with status 2 and one line: an unknown node name, a
name given twice, no name, or nodes whose parameters name different
executors; an invalid parameter as for a single node.
"""

import sys
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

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


#: What composed_node hands over in process: (publisher, topic, taker, taker's handler),
#: in the order a sample flows.
LINKS: Tuple[Tuple[str, str, str, str], ...] = (
    ('plant', 'inputs', 'observer', 'on_inputs'),
    ('plant', 'outputs', 'observer', 'on_outputs'),
    ('observer', 'estimate', 'controller', 'on_estimate'),
    ('controller', 'commands', 'plant', 'on_command'),
)


def connect(publisher, topic: str, taker, handler: str) -> bool:
    """
    Hand `publisher`'s messages on `topic` to `taker`'s `handler` in process.

    Only when both resolve `topic` to the same name (remappings and
    namespaces included); otherwise nothing changes.  The taker's DDS
    subscriptions on it are destroyed and it creates none when configured
    again (`ManagedNode.in_process`); the publisher calls the handler with the
    serialized bytes before it publishes them (`ManagedNode.hand_over`), and
    an inactive taker ignores them.

    Parameters
    ----------
    publisher, taker : beam_observer.ros.managed.ManagedNode
        Two nodes of this process.
    topic : str
        The local topic name (``outputs``, ``estimate``, ...).
    handler : str
        The taker's raw-bytes callback (``on_outputs``, ...).

    Returns
    -------
    bool
        Whether the two are now connected.

    """
    # (resolved names: the nodes may not be configured yet (autostart:=false), so
    # their entities may not exist)
    name = publisher.resolve_topic_name(topic)
    if taker.resolve_topic_name(topic) != name:
        return False
    for subscription in [s for s in taker.subscriptions if s.topic_name == name]:
        taker.destroy_subscription(subscription)
        for attr, value in list(vars(taker).items()):    # (e.g. the plant's sub_commands)
            if value is subscription:
                setattr(taker, attr, None)
    taker.in_process.add(topic)
    callback = getattr(taker, handler)

    def consume(raw):
        if taker.lifecycle_active:         # an inactive node takes nothing
            callback(raw)
    consume.__wrapped__ = callback
    consume.taker = taker
    publisher.consumers.setdefault(topic, []).append(consume)
    taker.get_logger().info(
        f'{name} from {publisher.get_fully_qualified_name()} in this process: taken '
        'directly, not over DDS (composed_node)')
    return True


def connect_clock(plant, observer) -> bool:
    """
    Give the observer the plant's simulated time as the plant publishes ``/clock``.

    With the samples handed over in process, ``y_k`` reaches the observer in
    the plant's callback that published ``/clock`` at ``t_k``, before the
    observer's time source has taken it: its clock would say ``t_(k-1)``, and
    ``y_k``, not yet due, would be folded in (and answered) a sample late
    (`ObserverNode.follow_clock`).  The observer's ``/clock`` subscription
    stays: it still follows any other source of ``/clock``.
    """
    if plant.resolve_topic_name('/clock') != observer.resolve_topic_name('/clock'):
        return False
    plant.consumers.setdefault('clock', []).append(observer.follow_clock)
    return True


def connect_nodes(built: Mapping[str, object]) -> List[str]:
    """
    Connect every pair of `LINKS` among the nodes `built` (name -> node); the topics connected.

    With the plant's samples handed to the observer, its ``/clock`` too
    (`connect_clock`).
    """
    topics = [topic for publisher, topic, taker, handler in LINKS
              if publisher in built and taker in built
              and connect(built[publisher], topic, built[taker], handler)]
    if 'outputs' in topics:
        connect_clock(built['plant'], built['observer'])
    return topics


def build(names: Sequence[str], nodes: List, context=None,
          classes: Optional[Dict[str, type]] = None,
          connect: Callable = connect_nodes) -> Dict[str, object]:
    """
    Construct the nodes of `names` into `nodes` (as built) and connect them (`LINKS`).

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
        ``connect(built)`` once all are built (`connect_nodes`).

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
    connect(built)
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
