"""
Managed (lifecycle) nodes: the transitions shared by the package's nodes.

`ManagedNode` is an ``rclpy.lifecycle.Node``.  A node subclass says what
to build in `ManagedNode.configure_node` (declare and check the
parameters, build the model and checks, create publishers, subscriptions,
timers and services: everything its constructor did before) and,
optionally, what to do on activation, deactivation and release.  The
rules per state are `beam_observer.core.lifecycle`:

``configure``
    `configure_node`; everything it creates is recorded.  Its
    subscription and timer callbacks are gated: they do nothing until the
    node is active (the timers are not cancelled: on rclpy 7.1.6's events
    executor an observer whose timer was cancelled at configure and reset
    at activate never ticked).  A `ParameterError` is a
    FAILURE (back to unconfigured, the reason logged and in
    ``/diagnostics``); any other exception an ERROR (``on_error``).
``activate``
    `activate_node`, then the lifecycle publishers are enabled and the
    callbacks let through.
``deactivate``
    Callbacks gated (messages that arrive now are taken and dropped:
    never used later; timer ticks do nothing), lifecycle publishers disabled,
    then `deactivate_node`; the model is kept.
``cleanup``, ``shutdown``
    `release_node`, then everything recorded at configure is destroyed and
    the parameter callbacks removed (the parameters stay declared with
    their values: rclpy cannot undeclare a read-only one; the next
    configure checks them again).
``on_error``
    The reason logged and in ``/diagnostics``; released as by cleanup
    (back to unconfigured).

Every transition publishes one ``<node>: lifecycle`` status on
``/diagnostics`` (a plain publisher, so that a failure is reported in any
state).  ``autostart`` (default true, declared in the constructor with
``executor``) configures and activates the node at the end of its
constructor, as before lifecycle: a bad parameter then raises its
`ParameterError` from the constructor (the runner exits 2 with one line)
and nothing is logged twice.  With ``autostart:=false`` the node waits
unconfigured for ``ros2 lifecycle set <node> configure`` (its
``~/change_state`` service) or a lifecycle manager.
"""

import functools

from beam_observer.core.errors import ParameterError
from beam_observer.core.lifecycle import lifecycle_status, takes_samples
from beam_observer.ros import diagnostics
from beam_observer.ros.params import declare_settings, release_settings
from diagnostic_msgs.msg import DiagnosticArray
from rclpy._rclpy_pybind11 import InvalidHandle
from rclpy.lifecycle import Node as LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node

SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE
ERROR = TransitionCallbackReturn.ERROR
# Declared in the constructor, before configure (the runner reads ``executor``).
AT_START = frozenset(('autostart', 'executor'))


class _DestroyedMachine:
    """Stands for a finalized lifecycle state machine: any use raises ``InvalidHandle``."""

    def __getattr__(self, name):
        raise InvalidHandle(f'lifecycle state machine used after destroy_node ({name})')


def _gated(node, callback):
    """Return `callback` that runs only while `node` is active (same signature for rclpy)."""
    def gated(*args):
        if node.lifecycle_active:
            return callback(*args)
        return None
    return functools.update_wrapper(gated, callback)


def clock_reader(clock):
    """
    Return a function that reads `clock` as integer nanoseconds.

    ``Clock.now()`` builds a ``Time`` (about 1.8 us); the clock's handle
    gives the same reading (simulated time included) in about 0.4 us.  The
    handle is rclpy's own object, so fall back to ``now()`` if it changes.
    """
    get_now = getattr(getattr(clock, 'handle', None), 'get_now', None)
    if get_now is None or not isinstance(getattr(get_now(), 'nanoseconds', None), int):
        return lambda: clock.now().nanoseconds
    return lambda: get_now().nanoseconds


class ManagedNode(LifecycleNode):
    """
    A lifecycle node whose transitions follow the module docstring.

    Parameters
    ----------
    node_name : str
        The node's name.
    owner : str
        Its section of the schema (``plant``, ``observer``, ``monitor``, ``controller``).
    **kwargs
        As for ``rclpy.node.Node``.

    """

    _building = False            # (class defaults: rclpy's constructor creates entities)
    lifecycle_active = False

    def __init__(self, node_name, owner, **kwargs):
        #: In-process consumers of what this node publishes (composed_node,
        #: `beam_observer.ros.composed.connect`): local topic name -> callables that
        #: take the serialized bytes, called before (or instead of) the DDS publish;
        #: kept across cleanup and configure.
        self.consumers = {}
        #: Local topic names this node is handed in process: configure creates no
        #: DDS subscription on them.
        self.in_process = set()
        super().__init__(node_name, **kwargs)
        #: The node clock (simulated time included) in integer ns (`clock_reader`).
        self.clock_ns = clock_reader(self.get_clock())
        self.owner = owner
        self.lifecycle_active = False
        self.lifecycle_state = 'unconfigured'
        self.lifecycle_failure = ''
        self._built = []             # (kind, entity) created while configuring
        self._building = False
        self._autostarting = False
        self._failure = None         # exception of the last failed transition
        self._pub_lifecycle = Node.create_publisher(self, DiagnosticArray, '/diagnostics', 10)
        try:
            # the values in force before configure; `configure_node` replaces them
            self.settings = declare_settings(self, owner, only=AT_START)
            self.autostart = self.settings['autostart']
            if self.autostart:
                self.start()
        except BaseException:
            # no one holds a node whose constructor raised: out of the graph now, not
            # at a garbage collection (`destroy_node`)
            self.destroy_node()
            raise

    def hand_over(self, topic, raw):
        """
        Give the serialized `raw` of `topic` to its in-process consumers; whether it has any.

        The consumers copy what they keep: `raw` is a template buffer that the
        next publish overwrites.
        """
        consumers = self.consumers.get(topic)
        if not consumers:
            return False
        for consume in consumers:
            consume(raw)
        return True

    # -- what a node says ----------------------------------------------------------
    def configure_node(self):
        """Declare and check the parameters, build the model, the publishers, ... (override)."""

    def activate_node(self):
        """Prepare to take samples again (override; before the publishers are enabled)."""

    def stop_outputs(self):
        """
        Send what must go out before the node stops (override; publishers still enabled).

        Called on deactivate, and on shutdown or an error while active, before
        anything is gated or released: the controller commands zero here, as
        the plant holds the last command it received.
        """

    def deactivate_node(self):
        """Note the deactivation (override; after the publishers are disabled)."""

    def release_node(self):
        """Release what `configure_node` built that is not a ROS entity (override)."""

    # -- autostart -----------------------------------------------------------------
    def start(self):
        """
        Configure and activate now (``autostart``); raise what made configure fail.

        Raises
        ------
        ParameterError
            A bad parameter (nothing logged: the caller reports it).

        """
        self._autostarting = True
        try:
            if self.trigger_configure() == SUCCESS:
                self.trigger_activate()
        finally:
            self._autostarting = False
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise failure

    # -- entities created while configuring ------------------------------------------
    def _record(self, kind, entity):
        if self._building:
            self._built.append((kind, entity))
        return entity

    def create_publisher(self, *args, **kwargs):
        """Create a publisher (recorded while configuring: cleanup destroys it)."""
        return self._record('publisher', super().create_publisher(*args, **kwargs))

    def create_lifecycle_publisher(self, *args, **kwargs):
        """Create a lifecycle publisher (publishes only while active; recorded)."""
        return self._record('lifecycle_publisher',
                            super().create_lifecycle_publisher(*args, **kwargs))

    def create_subscription(self, msg_type, topic, callback, *args, gated=True, **kwargs):
        """
        Create a subscription; while configuring, its callback gated on the active state.

        ``gated=False`` for a subscription that only follows state the node
        needs when it is active again (the controller's ``/parameter_events``).
        """
        if self._building and gated:
            callback = _gated(self, callback)
        return self._record('subscription', super().create_subscription(
            msg_type, topic, callback, *args, **kwargs))

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        """Create a timer; while configuring, its callback gated on the active state."""
        if not self._building:
            return super().create_timer(timer_period_sec, callback, *args, **kwargs)
        return self._record('timer', super().create_timer(
            timer_period_sec, _gated(self, callback), *args, **kwargs))

    def create_service(self, *args, **kwargs):
        """Create a service (recorded while configuring)."""
        return self._record('service', super().create_service(*args, **kwargs))

    def _destroy_built(self):
        destroy = {'publisher': Node.destroy_publisher,
                   'lifecycle_publisher': LifecycleNode.destroy_lifecycle_publisher,
                   'subscription': Node.destroy_subscription, 'timer': Node.destroy_timer,
                   'service': Node.destroy_service}
        while self._built:
            kind, entity = self._built.pop()
            try:
                destroy[kind](self, entity)
            except Exception:          # noqa: B902 (already gone with the node)
                pass

    def _release(self):
        """Release everything configure built (cleanup, shutdown, error, a failed configure)."""
        self.lifecycle_active = False
        try:
            self.release_node()
        finally:
            self._destroy_built()
            release_settings(self)

    def destroy_node(self):
        """
        Destroy the node, its lifecycle state machine included, now.

        rclpy 7.1.6's ``LifecycleNode`` leaves its state machine to the
        garbage collector, and the machine holds the rcl node: a destroyed
        managed node stayed in the graph, with its five lifecycle services,
        until a collection happened to run, at any point of any later code
        and with the middleware's threads busy (one such collection, in the
        middle of another node's configure, finalized a service while a
        Fast DDS thread held the lock it needed, and never returned).  Here
        the machine is finalized with the node, in the caller's thread (as for
        any rclpy node, no other thread may be spinning it then).  A lifecycle
        call on the destroyed node raises ``InvalidHandle`` (rclpy would read
        the finalized machine through a null pointer: a segfault).
        """
        super().destroy_node()
        machine = getattr(self, '_state_machine', None)
        if machine is not None and not isinstance(machine, _DestroyedMachine):
            machine.destroy_when_not_in_use()
            self._state_machine = _DestroyedMachine()

    # -- transitions ---------------------------------------------------------------------
    def _report(self, state, failure=''):
        self.lifecycle_state = state
        self.lifecycle_failure = failure
        level, message = lifecycle_status(state, failure)
        name = self.get_fully_qualified_name()
        try:
            self._pub_lifecycle.publish(diagnostics.array(
                self.get_clock().now().to_msg(),
                [diagnostics.status(name, 'lifecycle', diagnostics.LEVELS[level], message,
                                    {'state': state})]))
        except Exception:          # noqa: B902 (the context shutting down)
            pass

    def _fail(self, transition, state, err):
        """Report `err` (log and /diagnostics); return FAILURE for a bad parameter, else ERROR."""
        from beam_observer.recorded.errors import one_line
        reason = one_line(f'{type(err).__name__}: {err}' if not isinstance(err, ParameterError)
                          else str(err), 300)
        if self._autostarting:
            self._failure = err             # raised by start(); logged by the runner
        else:
            self.get_logger().error(f'{transition} failed: {reason}')
        self._report(state, f'{transition}: {reason}')
        return FAILURE if isinstance(err, ParameterError) else ERROR

    def on_configure(self, state):
        """Run `configure_node`; a bad parameter: FAILURE, anything else: ERROR."""
        self._failure = None
        self._building = True
        try:
            self.configure_node()
        except Exception as err:          # noqa: B902 (reported: _fail)
            self._building = False
            try:
                self._release()
            except Exception:             # noqa: B902 (half built)
                pass
            return self._fail('configure', 'unconfigured', err)
        finally:
            self._building = False
        self._report('inactive')
        return SUCCESS

    def on_activate(self, state):
        """`activate_node`, then publishers enabled, callbacks let through."""
        try:
            self.activate_node()
            result = super().on_activate(state)       # the lifecycle publishers
        except Exception as err:          # noqa: B902 (reported: _fail)
            return self._fail('activate', 'inactive', err)
        self.lifecycle_active = takes_samples('active')
        self._report('active')
        return result

    def on_deactivate(self, state):
        """`stop_outputs`, callbacks gated, publishers disabled, then `deactivate_node`."""
        try:
            self.stop_outputs()
        except Exception as err:          # noqa: B902 (reported: _fail)
            self.lifecycle_active = takes_samples('inactive')
            return self._fail('deactivate', 'inactive', err)
        self.lifecycle_active = takes_samples('inactive')
        try:
            result = super().on_deactivate(state)
            self.deactivate_node()
        except Exception as err:          # noqa: B902 (reported: _fail)
            return self._fail('deactivate', 'inactive', err)
        self._report('inactive')
        return result

    def _stop_if_active(self):
        """`stop_outputs` once if the node was active, then gate its callbacks."""
        if self.lifecycle_active:
            try:
                self.stop_outputs()
            except Exception:             # noqa: B902 (stopping anyway)
                pass
        self.lifecycle_active = False

    def on_cleanup(self, state):
        """Release the model and everything configure built."""
        try:
            self._release()
        except Exception as err:          # noqa: B902 (reported: _fail)
            return self._fail('cleanup', 'unconfigured', err)
        self._report('unconfigured')
        return SUCCESS

    def on_shutdown(self, state):
        """`stop_outputs` if active, then release as cleanup does; the node is finalized."""
        self._stop_if_active()
        try:
            self._release()
        except Exception:                 # noqa: B902 (shutting down anyway)
            pass
        self._report('finalized')
        return SUCCESS

    def on_error(self, state):
        """Log and report the failure, release everything: back to unconfigured."""
        failure = self.lifecycle_failure or 'an error in a transition'
        self._stop_if_active()
        if not self._autostarting:
            self.get_logger().error(f'lifecycle error processing: {failure}; released, '
                                    'now unconfigured')
        try:
            self._release()
        except Exception:                 # noqa: B902 (half built)
            pass
        self._report('unconfigured', failure)
        return SUCCESS
