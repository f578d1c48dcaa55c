"""
The ``main()`` shared by the node executables: the executor and the signals.

`run` builds and spins one node; `run_nodes` several on one executor
(``composed_node``, `beam_observer.ros.composed`), with the same signal
handling and the same exit status 2 and one line on a bad parameter.

How a node stops
----------------
SIGINT and SIGTERM end a node with exit status 0, without a traceback, in
every phase of its life: while Python is still importing numpy and scipy
(which takes seconds on a loaded machine), while the node is being built,
while it spins, and while it is shutting down (a terminal running
``ros2 launch`` sends SIGINT to every node and launch then sends another:
the second one is ignored).

The mechanism: the executables' entry points (`plant_node`,
`observer_node`, `monitor_node` here) block SIGINT and SIGTERM in the main
thread before anything else is imported, so that every thread started later
(Fast DDS, rclpy, the events executor) inherits the mask, and one small
thread takes them with ``sigtimedwait``.  No signal handler ever runs inside
rclpy, DDS or a callback.  The first signal asks the node to stop: before
it spins, by interrupting the main thread (a ``KeyboardInterrupt`` that
`run` catches); while it spins, by waking the executor, which then returns.
Every later signal is ignored.  rclpy's own signal handlers are not
installed (``SignalHandlerOptions.NO``): they run rclpy's guard-condition
triggering and context shutdown on a second thread while the main thread
is destroying those guard conditions (``rcl_trigger_guard_condition()
failed`` in the log), and they chain to Python's handler, whose
``KeyboardInterrupt`` lands wherever the main thread happens to be, e.g. in
``destroy_node()`` of the old ``finally`` block.  If the node has not
finished its cleanup 1.8 s after the first signal, it says so on stderr and
exits at once (status 0), within the 2 s a launch file may wait.

Executors (the ``executor`` parameter, read once at start)
----------------------------------------------------------
``events`` (default): rclpy's C++ ``rclpy.experimental.EventsExecutor``.
In rclpy 7.1.6 its ``spin()``, ``spin_once()`` without a timeout and
``spin_until_future_complete()`` without a timeout dispatch no callback at
all (no timer, no subscription) and do not return on SIGINT (its SIGINT
handling is Python's ``KeyboardInterrupt``, raised only when the main
thread gets back to Python); with a timeout they work.  `spin` therefore
drives it through ``spin_until_future_complete(future, timeout_sec=...)``,
and a stop request completes that future.  It cannot serve guard conditions
created on a node (``node.create_guard_condition``; it raises ``Guard
conditions not supported``); these nodes create none.  It calls a
subscription callback that takes the message info with one argument, the
``(msg, info)`` tuple (``callback(msg_info)`` in its
``HandleSubscriptionReady``), where rclpy's own executors call
``callback(msg, info)``: a plain two-argument callback then raises a
``TypeError`` that surfaces as ``SystemError: null argument to internal
routine``.  `message_info_callback` makes a callback that both executors
can call (the monitor's).

``single``: rclpy's ``SingleThreadedExecutor``.
"""

import inspect
import os
import signal
import sys
import threading

EXECUTORS = ('events', 'single')
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# Seconds from the first signal to a forced exit if the cleanup hangs.
STOP_GRACE = 1.8
# Longest time one spin call blocks before the stop flag is checked again.
SPIN_SLICE = 1.0


class StopSignals:
    """
    Take SIGINT and SIGTERM on a thread of their own (see the module docstring).

    Parameters
    ----------
    prog : str
        Executable name for the one line printed on a forced exit.

    """

    def __init__(self, prog):
        self.prog = prog
        self.signal = None          # number of the first signal taken, or None
        self.requested = threading.Event()
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._phase = 'importing'   # importing | starting | spinning | stopping
        self._wake = None
        self._closed = False
        self._previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        self._thread = threading.Thread(target=self._take, name='stop-signals', daemon=True)
        self._thread.start()
        if threading.current_thread() is threading.main_thread():
            # For a thread that existed before the mask (``python -m``) and
            # for interrupt_main(): the same request, from the main thread.
            for signo in STOP_SIGNALS:
                signal.signal(signo, self._handler)

    def _handler(self, signo, frame):
        with self._lock:
            starting = self._phase in ('importing', 'starting')
        if starting:
            self._record(signo)
            raise KeyboardInterrupt
        self._request(signo)

    def _take(self):
        while not self._closed:
            info = signal.sigtimedwait(STOP_SIGNALS, 0.25)
            if info is not None:
                self._request(info.si_signo)

    def _record(self, signo):
        """Record the first signal and start the watchdog; False for a later one."""
        with self._lock:
            if self.signal is not None:
                return False
            self.signal = signo
            self.requested.set()
        threading.Thread(target=self._watchdog, name='stop-watchdog', daemon=True).start()
        return True

    def _request(self, signo):
        if not self._record(signo):
            return              # a second signal during shutdown: ignored
        with self._lock:
            if self._phase == 'importing':
                # Nothing to clean up yet, and an exception raised inside a C
                # extension's import comes out as an ImportError: just go.
                _quiet_exit()
            if self._phase == 'starting':
                import _thread
                _thread.interrupt_main(signal.SIGINT)
            elif self._phase == 'spinning' and self._wake is not None:
                self._wake()

    def _watchdog(self):
        if not self.done.wait(STOP_GRACE):
            name = signal.Signals(self.signal).name
            try:
                sys.stdout.flush()
                sys.stderr.write(f'{self.prog}: not stopped {STOP_GRACE:g} s after {name}; '
                                 'exiting without cleanup\n')
                sys.stderr.flush()
            finally:
                os._exit(0)

    def starting(self):
        """Enter the start-up phase (rclpy and the node): a signal now interrupts."""
        with self._lock:
            if self._phase == 'importing':
                self._phase = 'starting'

    def spinning(self, wake):
        """
        Enter the spinning phase; `wake` (thread-safe) makes the spin return.

        Returns
        -------
        bool
            False if a stop was already requested (do not spin).

        """
        with self._lock:
            if self.signal is not None:
                return False
            self._phase = 'spinning'
            self._wake = wake
            return True

    def stopping(self):
        """Enter the shutdown phase: from now on every signal is ignored."""
        with self._lock:
            self._phase = 'stopping'
            self._wake = None
        if threading.current_thread() is threading.main_thread():
            # A KeyboardInterrupt already scheduled by interrupt_main() is
            # dropped when the Python handler is SIG_IGN at delivery time.
            for signo in STOP_SIGNALS:
                signal.signal(signo, signal.SIG_IGN)

    def close(self, restore=False):
        """
        Mark the node stopped; with `restore`, put the mask and handlers back.

        The executables exit with the signals still blocked (a signal during
        interpreter finalisation is then never delivered); `restore` is for
        `run` called inside a longer-lived Python process.
        """
        self.done.set()
        if restore:
            self._closed = True
            self._thread.join()
            signal.signal(signal.SIGINT, signal.default_int_handler)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, self._previous_mask)


_STOP = None


def _quiet_exit():
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(0)


def _entry(module, prog):
    """Block the stop signals, then import the node module and run its ``main``."""
    global _STOP
    _STOP = StopSignals(prog)
    try:
        import importlib
        main = importlib.import_module(module).main
    except BaseException:      # noqa: B902
        if _STOP.requested.is_set():
            _STOP.stopping()
            _STOP.close()
            return 0
        raise
    return main()


def plant_node():
    """Console entry point of ``plant_node``."""
    return _entry('beam_observer.ros.plant_node', 'plant_node')


def observer_node():
    """Console entry point of ``observer_node``."""
    return _entry('beam_observer.ros.observer_node', 'observer_node')


def monitor_node():
    """Console entry point of ``monitor_node``."""
    return _entry('beam_observer.ros.monitor_node', 'monitor_node')


def controller_node():
    """Console entry point of ``controller_node``."""
    return _entry('beam_observer.ros.controller_node', 'controller_node')


def composed_node():
    """Console entry point of ``composed_node`` (`beam_observer.ros.composed`)."""
    return _entry('beam_observer.ros.composed', 'composed_node')


def _restore_python_handlers(saved):
    if threading.current_thread() is threading.main_thread():
        for signo, handler in saved.items():
            if handler is not None:
                signal.signal(signo, handler)


def make_executor(kind, context=None):
    """
    Build the executor that the ``executor`` parameter names.

    Parameters
    ----------
    kind : {'events', 'single'}
        ``events``: ``rclpy.experimental.EventsExecutor``; ``single``:
        ``rclpy.executors.SingleThreadedExecutor``.
    context : rclpy.Context, optional
        The default context if omitted.

    Returns
    -------
    rclpy.executors.Executor
        The executor (spin it with `spin` or `spin_for`, not ``spin()``).

    """
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    if kind != 'events':
        raise ValueError(f'executor: {kind!r} is not one of {" | ".join(EXECUTORS)}')
    from rclpy.experimental import EventsExecutor
    saved = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    executor = EventsExecutor(context=context)
    # Later EventsExecutors take SIGINT/SIGTERM with asio; keep Python's.
    _restore_python_handlers(saved)
    return executor


_MSG_INFO_SIGNATURE = inspect.Signature([
    inspect.Parameter('msg', inspect.Parameter.POSITIONAL_OR_KEYWORD),
    inspect.Parameter('info', inspect.Parameter.POSITIONAL_OR_KEYWORD)])


def message_info_callback(func):
    """
    Make a ``(msg, info)`` subscription callback that both executors can call.

    rclpy decides from the callback's signature whether to pass the message
    info: the returned function declares ``(msg, info)``, so rclpy takes
    each message with its info.  ``SingleThreadedExecutor`` then calls it
    with two arguments, rclpy 7.1.6's ``EventsExecutor`` with one, the
    ``(msg, info)`` tuple (see the module docstring); both reach
    ``func(msg, info)``.

    Parameters
    ----------
    func : callable
        ``func(msg, info)``; `info` is rclpy's message info dict
        (``source_timestamp``, ``publication_sequence_number``, ...).

    Returns
    -------
    callable
        The callback to pass to ``create_subscription``.

    """
    def callback(*args):
        if len(args) == 1:          # EventsExecutor: one (msg, info) tuple
            return func(*args[0])
        return func(*args)
    callback.__signature__ = _MSG_INFO_SIGNATURE
    callback.__wrapped_callback__ = func
    return callback


def effective_executor(kind, nodes):
    """
    Return the executor kind that can serve `nodes`: `kind`, or ``single`` where ``events`` cannot.

    rclpy 7.1.6's ``EventsExecutor`` fails (``SystemError: null argument to
    internal routine``) on a subscription whose callback takes the message
    info as a plain second argument; a node with such a callback says so
    with a true ``NEEDS_MESSAGE_INFO``, and for such nodes only ``events``
    falls back to ``single``.  The package's nodes wrap theirs with
    `message_info_callback` and set no such flag.  ``events`` also falls
    back to ``single`` for nodes that share the executor with a plant
    publishing ``/clock`` faster than real time (the harness's `Pipeline`):
    their sim-time timers would skip periods (`_fast_clock`).

    Parameters
    ----------
    kind : {'events', 'single'}
        The ``executor`` parameter.
    nodes : iterable of rclpy.node.Node
        The nodes the executor will spin.

    Returns
    -------
    str
        ``kind``, or ``'single'`` for the fallback.

    """
    if kind == 'events' and any(getattr(n, 'NEEDS_MESSAGE_INFO', False) or _fast_clock(n)
                                for n in nodes):
        return 'single'
    return kind


def _fast_clock(node):
    """
    Return True for a plant that publishes ``/clock`` faster than real time.

    The events executor takes every queued message of a subscription before
    it runs a timer, so at 50x real time the sim-time timers of the nodes
    in the same executor as such a plant see ``/clock`` jump by several
    periods and skip them (measured: 2501 observer ticks for 5000 simulated
    ms, against 5003 with ``single``); ``single`` runs a ready timer between
    two ``/clock`` messages.
    """
    settings = getattr(node, 'settings', None)
    try:
        return bool(settings['plant.publish_clock']) and settings['plant.real_time_factor'] > 1
    except (KeyError, TypeError):
        pass
    # not configured yet (``autostart: false``): what it will be given, else the defaults
    if getattr(node, 'owner', None) != 'plant':
        return False
    from beam_observer.config.settings import param
    overrides = getattr(node, '_parameter_overrides', None) or {}

    def value(name):
        given = overrides.get(name)
        return param(name).default if given is None else given.value
    try:
        return bool(value('plant.publish_clock')) and float(value('plant.real_time_factor')) > 1
    except (KeyError, TypeError, ValueError):
        return False


def is_events(executor):
    """Return True for an ``EventsExecutor`` (it needs timed spins, see the module)."""
    from rclpy.executors import Executor
    return not isinstance(executor, Executor)


def spin_for(executor, timeout_sec, future=None):
    """
    Dispatch callbacks for up to `timeout_sec` seconds (or until `future` is done).

    Works for both executors; the events executor is only ever spun with a
    timeout (see the module docstring).  The single-threaded executor returns
    after one callback, like ``spin_once``.
    """
    if is_events(executor):
        from rclpy.task import Future
        executor.spin_until_future_complete(future or Future(), timeout_sec=timeout_sec)
    else:
        executor.spin_once(timeout_sec=timeout_sec)


def spin(executor, stop, context):
    """
    Spin until `stop` is requested or `context` shuts down.

    Parameters
    ----------
    executor : rclpy.executors.Executor
        From `make_executor`, with the node added.
    stop : StopSignals
        Its `StopSignals.spinning` gets the wake-up function.
    context : rclpy.Context
        The node's context.

    """
    if is_events(executor):
        from rclpy.task import Future
        current = [Future()]

        def wake():
            # Completing the future makes spin_until_future_complete return.
            if not current[0].done():
                current[0].set_result(None)
        if not stop.spinning(wake):
            return
        while not stop.requested.is_set() and context.ok():
            current[0] = Future()
            if stop.requested.is_set():
                break
            executor.spin_until_future_complete(current[0], timeout_sec=SPIN_SLICE)
    else:
        if not stop.spinning(executor.wake):
            return
        while not stop.requested.is_set() and context.ok():
            executor.spin_once(timeout_sec=SPIN_SLICE)


def run(node_class, prog, args=None):
    """
    Create and spin one node; invalid parameters exit with status 2 and one line.

    The executor is the one the node's ``executor`` parameter names
    (``events`` or ``single``, read once here).  SIGINT and SIGTERM stop the
    node with status 0 in every phase (see the module docstring).

    Parameters
    ----------
    node_class : type
        The node class, constructed without arguments.
    prog, args
        As for `run_nodes`.

    Returns
    -------
    int
        As `run_nodes`.

    """
    return run_nodes(lambda nodes: nodes.append(node_class()), prog, args)


def run_nodes(build, prog, args=None):
    """
    Create several nodes and spin them on one executor; as `run` for one node.

    Parameters
    ----------
    build : callable
        ``build(nodes)`` constructs the nodes (after ``rclpy.init``) and
        appends each to the list `nodes` as soon as it exists, so that the
        ones already built are destroyed if a later one fails.  It may
        raise `ParameterError` (exit 2 and one line).
    prog : str
        Executable name for messages.
    args : list of str, optional
        Command line (``--ros-args ...``); ``sys.argv`` by default.

    Returns
    -------
    int
        0 after a normal shutdown (SIGINT, SIGTERM), 2 on invalid
        parameters (or nodes that ask for different executors).

    """
    own = _STOP is None
    stop = StopSignals(prog) if own else _STOP
    held = {'nodes': []}
    try:
        status = _start_and_spin(build, prog, args, stop, held)
    except BaseException:      # noqa: B902
        # Interrupted while the node was being built: a KeyboardInterrupt,
        # or whatever error it became inside a C extension.
        if not stop.requested.is_set():
            _cleanup(stop, held, own)
            raise
        status = 0
    _cleanup(stop, held, own)
    return status


def _cleanup(stop, held, own):
    global _STOP
    while True:
        try:
            stop.stopping()
            _shutdown(held)
            stop.close(restore=own)
            break
        except KeyboardInterrupt:
            # interrupt_main() scheduled just before stopping() took effect.
            if not stop.requested.is_set():
                raise
    if own:
        _STOP = None


def executor_kind(nodes):
    """
    Return the ``executor`` parameter that `nodes` agree on.

    Raises
    ------
    ParameterError
        Two nodes name different executors (one executor serves them all).

    """
    from beam_observer.core.errors import ParameterError
    kinds = {node.get_name(): node.settings['executor'] for node in nodes}
    if len(set(kinds.values())) > 1:
        said = ', '.join(f'{name}: {kind}' for name, kind in kinds.items())
        raise ParameterError('executor', said,
                             'one value for every node of the process (one executor serves '
                             'them all)')
    return next(iter(kinds.values()))


def _start_and_spin(build, prog, args, stop, held):
    stop.starting()
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    from beam_observer.core.errors import ParameterError
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    held['rclpy'] = rclpy
    nodes = held['nodes']
    try:
        build(nodes)
        wanted = executor_kind(nodes)
    except ParameterError as err:
        print(f'{prog}: error: {err}', file=sys.stderr, flush=True)
        return 2
    node = nodes[0]
    kind = effective_executor(wanted, nodes)
    if kind != wanted:
        node.get_logger().info(
            f'executor: {kind} (the events executor of rclpy 7.1.6 cannot serve this node: '
            'a plain (msg, info) callback, or /clock published faster than real time)')
    held['executor'] = executor = make_executor(kind, node.context)
    for each in nodes:
        executor.add_node(each)
    try:
        spin(executor, stop, node.context)
    except ExternalShutdownException:
        pass
    except Exception:          # noqa: B902
        # A stop request or a shut-down context can surface as an error from
        # rclpy (a wait set on an invalid context); anything else is a real
        # error.
        if not stop.requested.is_set() and node.context.ok():
            raise
    return 0


def _shutdown(held):
    """Shut the executor down, destroy the nodes, shut rclpy down (each once)."""
    if 'executor' in held:
        try:
            held['executor'].shutdown(timeout_sec=1.0)
        except Exception:          # noqa: B902
            pass
        del held['executor']
    while held.get('nodes'):
        try:
            held['nodes'].pop().destroy_node()       # the last built first
        except Exception:          # noqa: B902
            pass
    if 'rclpy' in held:
        held['rclpy'].try_shutdown()
        del held['rclpy']
