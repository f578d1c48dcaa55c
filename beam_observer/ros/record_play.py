"""
``beam-observer record`` and ``play``: rosbag2 bags to and from live ROS topics.

The only users of rclpy among the recorded-data modules: reading is
`beam_observer.recorded.reader`, writing `beam_observer.recorded.writer`
(docs/recorded.md).
"""

from collections import deque
import importlib
import importlib.machinery
import importlib.util
import os
from pathlib import Path
import site
import sys
import sysconfig
import time

from beam_observer.recorded.codec import NS
from beam_observer.recorded.errors import BagError, one_line
from beam_observer.recorded.msgtypes import installed_interface
from beam_observer.recorded.playback import MAX_GAP, Pacer
from beam_observer.recorded.reader import iter_messages, open_bag
from beam_observer.recorded.writer import BagWriter, RECORD_TOPICS

HOLD_MAX = 100_000           # messages held before the first /clock (record --use-sim-time)


def _trusted_paths(prefix):
    """Where an installed interface package's Python modules may lie (no cwd, no user site)."""
    ver = f'python{sys.version_info[0]}.{sys.version_info[1]}'
    paths = [os.path.join(prefix, 'lib', ver, 'site-packages'),
             os.path.join(prefix, 'local', 'lib', ver, 'dist-packages'),
             os.path.join(prefix, 'lib', ver, 'dist-packages')]
    paths += site.getsitepackages() + [sysconfig.get_paths()[k] for k in ('purelib', 'platlib')]
    return [os.path.realpath(p) for p in dict.fromkeys(paths) if os.path.isdir(p)]


def _origin(spec):
    where = spec.origin if spec.origin not in (None, 'namespace') else (
        list(spec.submodule_search_locations or [''])[0])
    return os.path.realpath(where) if where else ''


def message_class(msgtype):
    """
    Return the rclpy message class of ``package/msg/Name``, imported only if installed.

    The name must pass `beam_observer.recorded.msgtypes.installed_interface`
    (``package/msg/Name`` of identifier characters, the package one of the
    installed ROS interface packages that declares the message); its module
    is then looked up in that install only (the prefix's or this Python's
    site-packages), never in the working directory or another ``sys.path``
    entry, and imported only if an import by name loads that same module.
    Nothing a bag or a command line names is imported otherwise.

    Raises
    ------
    BagError
        One line, the name shown with its control characters escaped.

    """
    pkg, cls_name, prefix = installed_interface(msgtype)
    spec = importlib.machinery.PathFinder.find_spec(pkg, _trusted_paths(prefix))
    if spec is None:
        raise BagError(f'message type {msgtype}: the Python module of {pkg} is not installed')
    loaded = sys.modules.get(pkg)
    normal = getattr(loaded, '__spec__', None) if loaded is not None else \
        importlib.util.find_spec(pkg)        # (a top-level find runs no code)
    if normal is None or _origin(normal) != _origin(spec):
        where = one_line(_origin(normal) if normal is not None else '?', 120)
        raise BagError(f'message type {msgtype}: {pkg} would be imported from {where}, not '
                       'from the installed package: refused')
    try:
        cls = getattr(importlib.import_module(f'{pkg}.msg'), cls_name)
    except (ImportError, AttributeError):
        raise BagError(f'message type {msgtype} is not installed here') from None
    if not (isinstance(cls, type) and hasattr(cls, 'get_fields_and_field_types')):
        raise BagError(f'message type {msgtype}: not a ROS message class')
    return cls


def _resolve(topic, namespace):
    return topic if topic.startswith('/') else f'{namespace.rstrip("/")}/{topic}'


def check_topic(name):
    r"""
    Refuse a topic name from a bag or a command line that is not a full ROS topic name.

    rclpy raises a multi-line exception for those, echoing the name
    (control characters and all), and cuts a name at a NUL (a bag's
    ``/beam/commands\0x`` would be published on ``/beam/commands``).

    Raises
    ------
    BagError
        One line, the name escaped and cut short.

    """
    from rclpy.validate_full_topic_name import validate_full_topic_name
    shown = one_line(repr(name), 80)
    if not isinstance(name, str) or '\x00' in name:
        raise BagError(f'topic {shown}: not a valid ROS topic name (a NUL inside)')
    try:
        validate_full_topic_name(name)
    except Exception as err:
        reason = str(err).split('\n')[0].rstrip(':') or type(err).__name__  # (the name follows)
        raise BagError(f'topic {shown}: not a valid ROS topic name '
                       f'({one_line(reason, 120)})') from None


def record(path, topics=None, namespace='/beam', duration=None, context=None, executor=None,
           use_sim_time=False, stop=None, log=print, discover=1.0, hold_max=HOLD_MAX):
    """
    Subscribe `topics` (serialised, no decoding) and write them to a rosbag2 bag.

    Parameters
    ----------
    path : str
        The bag directory to create (``<name>/<name>.mcap``, and
        ``metadata.yaml`` at the end), written by
        `beam_observer.recorded.writer.BagWriter`: there from the start,
        every chunk on the disk as it closes, ``beam-observer recover`` for
        what a killed recorder leaves.
    topics : dict, optional
        ``{topic: msgtype}``; relative names are under `namespace`
        (`RECORD_TOPICS` by default).  Each type is checked by
        `message_class` before anything is created.
    namespace : str
        Of the relative topic names.
    duration : float, optional
        Seconds to record (None: until `stop` or Ctrl-C): wall seconds, or
        with `use_sim_time` seconds of the recording's clock (``/clock``)
        from its first valid time.
    context : rclpy.Context, optional
        An initialised context (a new one otherwise).
    executor : rclpy.executors.Executor, optional
        Spin the recorder in this executor (beside other nodes, e.g. a
        `beam_observer.testing.Pipeline`); a new one by default.
    use_sim_time : bool
        Receive times from ``/clock`` instead of the system clock.  Messages
        that arrive before the clock reads more than 0 are held (up to
        `hold_max`; the oldest dropped beyond, counted) and written at the
        clock's first valid time, in their order of arrival; if no clock
        comes they are dropped, and the end line says so.
    stop : callable, optional
        Returns True when recording must end.
    log : callable
        Takes the start line (and the account of held or dropped messages).
    discover : float
        Wall seconds to wait for the topics' publishers, whose QoS the
        subscriptions follow (reliable only if every publisher is).
    hold_max : int
        See `use_sim_time`.

    Returns
    -------
    dict
        Messages written per topic.

    Raises
    ------
    BagError
        A bad type or an existing `path` (nothing created);
        `beam_observer.recorded.writer.DiskFull` when the disk fills (the
        complete chunks are kept, the file named, its messages counted).

    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    wanted = {_resolve(t, namespace): ty for t, ty in (topics or RECORD_TOPICS).items()}
    for topic in wanted:
        check_topic(topic)
    classes = {topic: message_class(msgtype) for topic, msgtype in wanted.items()}
    if Path(path).exists():
        raise BagError(f'{path} exists already: not overwriting it')
    own = context is None
    if own:
        context = rclpy.Context()
        context.init()
    node = rclpy.create_node('beam_bag_recorder', context=context,
                             parameter_overrides=[Parameter('use_sim_time',
                                                            value=use_sim_time)])
    own_executor = executor is None
    if own_executor:
        executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    clock = node.get_clock()
    writer = None
    conns = {}
    held, state = deque(), {'dropped': 0, 'start': None, 'error': None}

    def valid_now():
        """Return the clock's time, or None before it is valid (no /clock yet)."""
        now = clock.now().nanoseconds
        if use_sim_time and now <= 0:
            return None
        if state['start'] is None:
            state['start'] = now
        while held:                          # what came before the first /clock
            topic, raw = held.popleft()
            writer.write(conns[topic], now, raw)
        return now

    try:
        wait = time.monotonic() + discover
        while time.monotonic() < wait and not all(
                node.get_publishers_info_by_topic(t) for t in wanted):
            executor.spin_once(timeout_sec=0.02)
        writer = BagWriter(path)
        for topic, msgtype in wanted.items():
            infos = node.get_publishers_info_by_topic(topic)
            # reliable only if every publisher is (a best-effort reader matches any)
            reliable = bool(infos) and all(
                i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            conns[topic] = writer.add_connection(topic, msgtype, reliable)

            def on_message(raw, topic=topic):
                if state['error'] is not None:
                    return
                try:
                    now = valid_now()
                    if now is not None:
                        writer.write(conns[topic], now, raw)
                        return
                except BagError as err:          # DiskFull: ends the recording
                    state['error'] = err
                    return
                if len(held) >= hold_max:
                    held.popleft()
                    state['dropped'] += 1
                held.append((topic, raw))

            qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE if reliable
                             else ReliabilityPolicy.BEST_EFFORT)
            node.create_subscription(classes[topic], topic, on_message, qos, raw=True)
        if duration:
            span = f' for {duration:g} s' + (' of /clock time' if use_sim_time else '')
        else:
            span = ' (Ctrl-C to stop)'
        log(f'recording {len(wanted)} topics to {path}{span}')
        deadline = None if duration is None or use_sim_time else time.monotonic() + duration
        try:
            while context.ok() and state['error'] is None:
                if deadline is not None and time.monotonic() >= deadline:
                    break
                if duration is not None and use_sim_time and state['start'] is not None \
                        and clock.now().nanoseconds - state['start'] >= duration * NS:
                    break
                if stop is not None and stop():
                    break
                executor.spin_once(timeout_sec=0.05)
                try:
                    if held:
                        valid_now()
                    writer.tick()                # a chunk open for CHUNK_SECONDS: to disk
                except BagError as err:
                    state['error'] = err
        except KeyboardInterrupt:
            pass
        if state['error'] is not None:
            raise state['error']
        if held or state['dropped']:
            log(f'{len(held) + state["dropped"]} messages received before the first /clock '
                'dropped' + (' (no /clock came)' if held else f' (more than {hold_max} held)'))
        return writer.close()
    finally:
        if writer is not None and not writer.closed:
            try:
                writer.close()           # an error on the way: what was recorded is kept
            except Exception:            # (a second error: the file stays recoverable)
                pass
        executor.remove_node(node)
        node.destroy_node()
        if own_executor:
            executor.shutdown()
        if own:
            context.try_shutdown()


def _clock_publisher(node):
    """Return a function that publishes ``/clock`` at integer nanoseconds."""
    from rosgraph_msgs.msg import Clock
    from beam_observer.ros.messages import ns_to_stamp
    pub = node.create_publisher(Clock, '/clock', 10)

    def publish(t_ns):
        pub.publish(Clock(clock=ns_to_stamp(t_ns)))
    return publish


def play(path, rate=1.0, clock=False, clock_hz=40.0, topics=None, context=None, log=print,
         start_wait=0.5, max_gap=MAX_GAP):
    """
    Publish a bag's messages at their recorded receive times (scaled by `rate`).

    Messages are published as recorded (serialised bytes: stamps unchanged),
    paced by `beam_observer.recorded.playback.Pacer`: with `clock`,
    ``/clock`` carries the bag's time in integer nanoseconds, exactly each
    message's time before it and at `clock_hz` in between, never going back
    (``ros2 bag play --clock``); a jump of more than `max_gap` seconds of
    bag time between two messages is reported and skipped.

    Parameters
    ----------
    path : str
        The bag (a rosbag2 directory or a ``.mcap`` file).
    rate : float
        Speed factor, within `beam_observer.recorded.playback.RATE_RANGE`.
    clock : bool
        Publish ``/clock``.
    clock_hz : float
        Rate of the ``/clock`` messages between two message times.
    topics : collection of str, optional
        Only these topics (all by default).
    context : rclpy.Context, optional
        An initialised context (a new one otherwise).
    log : callable
        Takes the start line and the lines of skipped jumps.
    start_wait : float
        Wall seconds to wait for subscribers to match before the first message.
    max_gap : float
        Seconds of bag time; see above.

    Returns
    -------
    int
        Messages published.

    Raises
    ------
    BagError
        `rate` or `max_gap` out of range, no such topics, a message type that
        `message_class` refuses, a topic name that `check_topic` refuses.

    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    pacer = Pacer(rate, max_gap, clock_hz, log=log)        # checks rate and max_gap first
    own = context is None
    with open_bag(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            raise BagError(f'{path}: none of the topics {sorted(topics or [])} is in the bag')
        for topic in {c.topic for c in conns}:
            check_topic(topic)
        classes = {c.msgtype: message_class(c.msgtype) for c in conns}
        if own:
            context = rclpy.Context()
            context.init()
        node = rclpy.create_node('beam_bag_player', context=context)
        sent = [0]
        try:
            pubs = {}
            for c in conns:
                if c.topic not in pubs:
                    pubs[c.topic] = node.create_publisher(
                        classes[c.msgtype], c.topic,
                        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            clock_out = _clock_publisher(node) if clock else None
            time.sleep(start_wait)         # let subscribers match
            log(f'playing {sum(c.msgcount for c in conns)} messages on {len(pubs)} topics '
                f'at {rate:g}x' + (', publishing /clock' if clock else ''))

            def publish(item):
                topic, raw = item
                pubs[topic].publish(bytes(raw))
                sent[0] += 1
            pacer.run(((t_ns, (conn.topic, raw))
                       for conn, t_ns, raw in iter_messages(reader, conns, path)),
                      publish, clock_out)
            return sent[0]
        except KeyboardInterrupt:
            return sent[0]
        finally:
            node.destroy_node()
            if own:
                context.try_shutdown()
