"""
Declare a node's parameters from the schema and validate changes.

Each node declares only the `beam_observer.config.settings.SCHEMA` entries it owns
(`beam_observer.config.settings.owned`), statically typed: a ``ros2 param set`` of
another type, or out of range, is refused with the words of
`beam_observer.config.settings.coerce` and leaves value and type alone.  Integers for a
float and lists of integers for a float list are converted (``rate: 1000``
in a YAML file, ``gains: [6, 6, 6, 6, 6]``), both in the overrides before
declaration and in a pre-set callback at run time, so the declared type
stays.  The descriptor shows the range (``FloatingPointRange`` /
``IntegerRange``), the unit and ``read_only`` for parameters that cannot
change at run time.  Values are checked by `beam_observer.config.settings.coerce`
(one value) and `beam_observer.config.settings.Settings` (across parameters),
which raise a `ParameterError` naming the parameter, its value and what is
allowed.
"""

import copy
import math
import time
import warnings

from beam_observer.config.settings import (
    coerce, FLOATS, NODES, owned, runtime_names, Settings, shorten)
from beam_observer.core.errors import ParameterError
import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult)
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.parameter import Parameter
from rclpy.qos import (
    HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions

ROS_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
             float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING,
             FLOATS: Parameter.Type.DOUBLE_ARRAY}
_ARRAYS = (Parameter.Type.BYTE_ARRAY, Parameter.Type.BOOL_ARRAY, Parameter.Type.INTEGER_ARRAY,
           Parameter.Type.DOUBLE_ARRAY, Parameter.Type.STRING_ARRAY)


def descriptor(p) -> ParameterDescriptor:
    """
    Return the `ParameterDescriptor` of schema entry `p`.

    Statically typed; ``read_only`` unless `p` changes at run time; a
    ``FloatingPointRange`` or ``IntegerRange`` for a bounded number (for a
    float list the per-element range is in ``additional_constraints``); the
    unit, the range and the nodes in the description.
    """
    unit = f' [{p.unit}]' if p.unit else ''
    rng = p.range_text().replace(' \\| ', ' | ')
    constraints = f'range {rng}{unit}' if p.numeric else (
        f'one of {rng}' if p.choices else '')
    if p.why:
        constraints += f' ({p.why})'
    if not p.runtime:
        constraints += ('; ' if constraints else '') + 'read-only: restart the node to change it'
    d = ParameterDescriptor(
        name=p.name, type=ROS_TYPES[p.kind].value, description=p.description + unit,
        additional_constraints=constraints, read_only=not p.runtime, dynamic_typing=False)
    # (a NaN 'off' value, plant.beam.*: inherit, lies outside any ROS range)
    if p.kind in (int, float) and p.low is not None and p.high is not None and (
            p.off is None or p.off == p.off):
        low = p.low if p.off is None else min(p.low, p.off)
        high = p.high if p.off is None else max(p.high, p.off)
        if p.kind is int:
            d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                         to_value=float(high), step=0.0)]
    return d


def _value(value):
    """Plain Python value of a parameter (arrays come back as array or list)."""
    if isinstance(value, (list, tuple)) or hasattr(value, 'typecode'):
        return list(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def convert(p, param):
    """
    Return `param` converted to the declared type of schema entry `p`, or unchanged.

    An integer for a float becomes a double; a list of integers (or an
    empty list of any type) or a single number for a float list a double
    array; anything else is returned as it is (and refused for its type).
    """
    t = param.type_
    if p.kind is float and t == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
    if p.kind is FLOATS and t in (Parameter.Type.INTEGER, Parameter.Type.DOUBLE):
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, [float(param.value)])
    if p.kind is FLOATS and t in _ARRAYS and t != Parameter.Type.DOUBLE_ARRAY:
        values = list(param.value)
        if t == Parameter.Type.INTEGER_ARRAY or not values:
            return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in values])
    return param


def _to_ros(p, value):
    return Parameter(p.name, ROS_TYPES[p.kind], [float(v) for v in value] if p.kind is FLOATS
                     else value)


def declare_settings(node, owner: str = None, only=None) -> Settings:
    """
    Declare the parameters `owner` owns on `node` and return the validated `Settings`.

    Each override (``--ros-args -p``, a params file, ``parameter_overrides``)
    is converted to the declared type and checked before it is declared, so
    an invalid one raises `ParameterError` (and the runner exits with status
    2 and one line) instead of an rclpy exception.

    Parameters
    ----------
    node : rclpy.node.Node
        The node (its overrides come from ``--ros-args`` and params files).
    owner : str, optional
        ``plant``, ``observer`` or ``monitor`` (`beam_observer.config.settings.NODES`);
        by default the node's name without ``_node``.
    only : set of str, optional
        Declare only these (``autostart`` before configure) and return their
        values as a dict, adding no callbacks.

    Returns
    -------
    Settings
        The checked values (parameters `owner` does not own keep their defaults).

    Raises
    ------
    ParameterError
        The first invalid value, by name.

    """
    if owner is None:
        owner = node.get_name().removesuffix('_node')
    if owner not in NODES:
        raise ValueError(f'declare_settings: owner {owner!r} is not one of {NODES}')
    overrides = getattr(node, '_parameter_overrides', {})
    values = {}
    for p in owned(owner):
        if only is not None and p.name not in only:
            continue
        if node.has_parameter(p.name):
            # declared before (``autostart``; a managed node configured again
            # after cleanup): its value in force, checked again
            values[p.name] = coerce(p.name, _value(node.get_parameter(p.name).value))
            continue
        override = overrides.get(p.name)
        raw = p.default
        if override is not None and override.type_ != Parameter.Type.NOT_SET:
            raw = _value(convert(p, override).value)
        value = coerce(p.name, raw)
        values[p.name] = value
        if p.kind not in ROS_TYPES:       # a kind this module does not know: as before
            node.declare_parameter(p.name, raw, ParameterDescriptor(
                description=p.description, dynamic_typing=True), ignore_override=True)
            continue
        typed = _to_ros(p, value)
        desc = descriptor(p)
        declare_typed = getattr(node, '_declare_parameter_common', None)
        if declare_typed is not None and not node.has_parameter(p.name):
            # declare_parameter infers the type of an empty list as a byte array.
            declare_typed([typed], {p.name: desc})
        else:
            node.declare_parameter(p.name, typed.value, desc, ignore_override=True)
    if only is not None:
        return values
    settings = Settings(values, node=owner)
    pre_set = _PreSet(node, owner)

    def held_back(params):
        return _held_back(node, params)
    node.add_pre_set_parameters_callback(pre_set)
    node.add_on_set_parameters_callback(held_back)
    _callbacks(node).extend([('pre_set', pre_set), ('on_set', held_back)])
    return settings


def _callbacks(node):
    """Return the parameter callbacks this module added (`release_settings` removes them)."""
    if not hasattr(node, '_beam_param_callbacks'):
        node._beam_param_callbacks = []
    return node._beam_param_callbacks


def release_settings(node) -> None:
    """
    Remove the parameter callbacks `declare_settings` and `set_parameters_callback` added.

    A managed node's cleanup (`beam_observer.ros.managed`): the parameters
    stay declared with their values (rclpy cannot undeclare a read-only
    one); the next configure declares nothing again and checks those
    values anew.
    """
    remove = {'pre_set': node.remove_pre_set_parameters_callback,
              'on_set': node.remove_on_set_parameters_callback,
              'post_set': node.remove_post_set_parameters_callback}
    for kind, callback in _callbacks(node):
        try:
            remove[kind](callback)
        except ValueError:
            pass
    _callbacks(node).clear()


def _held_back(node, params):
    """Return the refusal `_PreSet` kept for one of `params`, else success."""
    refusals = getattr(node, '_beam_refusals', {})
    for q in params:
        if q.name in refusals:
            err = refusals.pop(q.name)
            node.get_logger().warning(f'parameter change refused: {err}')
            return SetParametersResult(successful=False, reason=str(err))
    return SetParametersResult(successful=True)


class _PreSet:
    """
    The pre-set callback: convert integers, and hold back values `coerce` refuses.

    rclpy checks the type and the descriptor's range before the on-set
    callback runs and refuses with its own words (no unit, no parameter
    name for a type).  A value of the wrong type or outside the range is
    therefore replaced here by the parameter's current value, and the
    refusal (`coerce`'s, naming the parameter, the value and what is
    allowed) is kept for the on-set callback, which returns it.  Nothing is
    set and the descriptor is untouched.
    """

    def __init__(self, node, owner):
        self.node = node
        self.by_name = {p.name: p for p in owned(owner)}
        node._beam_refusals = {}

    def __call__(self, params):
        refusals = self.node._beam_refusals
        refusals.clear()
        out = []
        for q in params:
            p = self.by_name.get(q.name)
            if p is None or not self.node.has_parameter(q.name):
                out.append(q)
                continue
            q = convert(p, q)
            try:
                if q.type_ != ROS_TYPES.get(p.kind, q.type_):
                    raise ParameterError(p.name, shorten(_value(q.value)), _expected_type(p))
                coerce(p.name, _value(q.value))
            except ParameterError as err:
                refusals[q.name] = err
                q = self.node.get_parameter(q.name)
            out.append(q)
        return out


def _expected_type(p):
    names = {bool: 'true or false', str: 'a string'}
    return names.get(p.kind) or p.allowed()


def candidate_settings(settings: Settings, params, mutable=None) -> Settings:
    """
    Return the `Settings` that a parameter change would produce, or raise.

    Parameters
    ----------
    settings : Settings
        The values in force.
    params : list of rclpy.parameter.Parameter
        The requested changes.
    mutable : set of str, optional
        Names that may change at run time; others are refused.  Default:
        from the schema, for the node of `settings`.

    Returns
    -------
    Settings
        The new, validated values.

    Raises
    ------
    ParameterError
        Naming the refused parameter and why.

    """
    if mutable is None:
        mutable = runtime_names(settings.node)
    values = dict(settings.values)
    changed = []
    known = settings.values if settings.node is None else {p.name for p in owned(settings.node)}
    for param in params:
        if param.name not in known:     # use_sim_time, or declared by someone else
            continue
        values[param.name] = coerce(param.name, _value(param.value))
        changed.append(param)
    try:
        new = Settings(values, node=settings.node)   # an invalid value is refused for what it is
    except ParameterError as err:
        names = [param.name for param in changed]
        if not names or err.name in names:
            raise
        # a check across parameters names another one: say which request it refuses
        first = changed[0]
        raise ParameterError(first.name, shorten(_value(first.value)),
                             f'a value that fits {err}') from None
    for param in changed:                        # ... a valid one for being structural
        if param.name not in mutable and values[param.name] != settings.values[param.name]:
            raise ParameterError(param.name, shorten(_value(param.value)),
                                 'no change at run time (restart the node to change it)')
    return new


def set_parameters_callback(node, get_settings, apply=None, mutable=None, prepare=None):
    """
    Validate parameter changes in the on-set callback; apply them in the post-set callback.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    get_settings : callable
        Returns the `Settings` in force.
    apply : callable, optional
        Called with the new `Settings` once the change is set (the post-set
        callback); it must not fail.  Give either `apply` or `prepare`.
    mutable : set of str, optional
        Parameters that may change at run time (default: from the schema).
    prepare : callable, optional
        Called with the new `Settings` in the on-set callback: it checks and
        builds everything the change needs, raising `ParameterError` having
        changed nothing, and returns the call (no arguments, cannot fail)
        that applies it, which the post-set callback runs.

    Notes
    -----
    The on-set callback only validates (rclpy may still refuse the change
    after it: another on-set callback); the node changes only in the
    post-set callback, after the parameter itself is set, so the node and
    its parameters never disagree.

    A refusal always names a parameter of the request: when building the
    new state fails on a value the request did not change (the Kalman
    filter's Riccati equation depends on both noise levels), the refusal
    names the changed one and says what else was involved.

    """
    if (apply is None) == (prepare is None):
        raise TypeError('set_parameters_callback: give apply or prepare')
    if prepare is None:
        def prepare(new):
            return lambda: apply(new)
    pending = []                   # the call that applies what the on-set callback checked

    def on_set(params):
        pending.clear()
        held = _held_back(node, params)
        if not held.successful:
            return held
        try:
            new = candidate_settings(get_settings(), params, mutable)
            try:
                pending.append(prepare(new))
            except ParameterError as err:
                raise _as_request_error(err, params, new) from None
        except ParameterError as err:
            node.get_logger().warning(f'parameter change refused: {err}')
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def post_set(params):
        if pending:
            pending.pop()()

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    _callbacks(node).extend([('on_set', on_set), ('post_set', post_set)])


def _as_request_error(err, params, new):
    names = [q.name for q in params if q.name in new.values]
    if err.name in names or not names:
        return err
    name = names[0]
    return ParameterError(name, new[name],
                          f'{err.allowed} (with {err.name} = {err.value!r})')


def result_qos(settings):
    """
    Return the QoS of results: estimate, innovation, error, error_norm_sq.

    Reliable, keep-last ``qos.depth``: a reliable publisher serves both
    reliable (the ROS default) and best-effort subscribers.
    """
    return QoSProfile(depth=settings['qos.depth'], reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)


def sample_qos(settings, key='qos.samples'):
    """Return the QoS of the sample topics (`key`): sensor data or reliable, ``qos.depth``."""
    depth = settings['qos.inputs_depth' if key == 'qos.inputs' else 'qos.depth']
    if settings[key] == 'sensor_data':
        qos = QoSProfile(depth=depth)
        qos.history = HistoryPolicy.KEEP_LAST
        qos.reliability = qos_profile_sensor_data.reliability
        qos.durability = qos_profile_sensor_data.durability
        return qos
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)


def qos_overrides() -> QoSOverridingOptions:
    """
    Return the standard QoS overrides of a hot topic (issue 23.9): history, depth, reliability.

    Given to ``create_publisher`` / ``create_subscription`` as
    ``qos_overriding_options``, rclpy declares the read-only parameters
    ``qos_overrides.<fully qualified topic>.<publisher|subscription>.<policy>``
    with the profile the package computed (``qos.samples``, ``qos.inputs``,
    ``qos.depth``, ``qos.inputs_depth``) as their defaults, and a value given
    at start (``--ros-args -p``, a params file, the launch file) replaces that
    policy: ``ros2 param describe`` lists them.
    """
    return QoSOverridingOptions.with_default_policies(callback=_check_overridden)


#: The depth an override may give (the bound of ``qos.depth`` and ``qos.inputs_depth``).
MAX_DEPTH = 100_000


def _check_overridden(qos):
    """Validate the overridden profile (rclpy's callback): a keep-last depth in range."""
    if qos.history == HistoryPolicy.KEEP_LAST and not 1 <= qos.depth <= MAX_DEPTH:
        return SetParametersResult(successful=False, reason=(
            f'depth {qos.depth}: expected 1 .. {MAX_DEPTH} with keep_last (the range of '
            'qos.depth)'))
    return SetParametersResult(successful=True)


def create_subscription(node, msg_type, topic, callback, qos, raw=False):
    """
    Create a subscription of a hot topic: `qos`, overridable (`qos_overrides`).

    `raw`: the callback gets the serialized bytes (rclpy's raw take; decoded
    by `beam_observer.recorded.cdr`).
    """
    # rclpy applies the overrides to the profile in place: a copy, or they leak into the
    # other topics the caller gives the same profile
    return _overridden(node, topic, 'subscription', lambda: node.create_subscription(
        msg_type, topic, callback, copy.copy(qos), qos_overriding_options=qos_overrides(),
        raw=raw))


def _overridden(node, topic, entity, create):
    """
    Return ``create()``; a bad ``qos_overrides`` value is a `ParameterError` (one line).

    rclpy raises a RuntimeError (an unknown policy name), an RCLError (a
    negative depth), a TypeError (a depth past 32 bits) or an
    InvalidParameterTypeException, most of them several lines long; its
    UserWarning on a zero keep-last depth is silenced (that depth is refused).
    """
    try:
        with warnings.catch_warnings():
            # rclpy warns (two lines on stderr) when an override sets a zero keep-last depth,
            # before `_check_overridden` refuses it in one line: that line alone
            warnings.filterwarnings('ignore', message='A zero depth with KEEP_LAST',
                                    category=UserWarning)
            return create()
    except ParameterError:
        raise
    except Exception as err:          # noqa: B902 (rclpy's kinds, see above)
        from beam_observer.recorded.errors import one_line
        try:
            name = node.resolve_topic_name(topic)
        except Exception:             # noqa: B902
            name = topic
        reason = next((ln for ln in str(err).splitlines() if ln.strip()), type(err).__name__)
        reason = reason.split(', are not valid: ')[-1]      # (rclpy's InvalidQosOverridesError)
        raise ParameterError(f'qos_overrides.{name}.{entity}', one_line(reason, 160),
                             f'history keep_last or keep_all, depth 1 .. {MAX_DEPTH}, '
                             'reliability reliable or best_effort') from None


class Subscribed:
    """
    Whether a publisher has a subscriber, for skipping unsubscribed publishes cheaply.

    ``Publisher.get_subscription_count()`` costs 0.7 us per call here (0.1
    us for this check), taken several times per sample.  A "yes" is kept for
    `period` seconds (a subscriber that leaves is noticed that late; the
    messages published meanwhile reach no one); a "no" is never kept, so a
    subscriber that joins (``record``, ``ros2 topic echo``) gets the very
    next message.

    Not the publisher's ``matched`` event: in rclpy 7.1.6 the events executor
    may still take a queued event of a publisher that a lifecycle cleanup
    has just destroyed, and the node dies (``InvalidHandle``, then a
    segmentation fault; ros2/rclpy#1644), which a subscriber that joins or
    leaves during cleanup triggers within a few cycles here.

    Parameters
    ----------
    publisher : rclpy.publisher.Publisher
        The publisher.
    period : float
        Seconds a positive answer is reused.

    """

    def __init__(self, publisher, period=0.2):
        self.publisher = publisher
        self.period = period
        self._until = -math.inf

    def __call__(self) -> bool:
        """Return True if the publisher has (or had within `period`) a subscriber."""
        now = time.monotonic()
        if now < self._until:
            return True
        if self.publisher.get_subscription_count():
            self._until = now + self.period
            return True
        return False


def create_publisher(node, msg_type, topic, qos, overridable=False, managed=False):
    """
    Create a publisher; a reliable one without rclpy's default QoS event handlers.

    rclpy gives every publisher two event handlers (incompatible QoS,
    incompatible type) that only log, and the executor polls each one on
    every wake-up: about 8 us per handler per wake-up here, which at 1 kHz
    and a few publishers is a large part of a node's CPU.  A reliable,
    volatile publisher is compatible with every subscriber's reliability and
    durability, so its QoS warning can never fire for those; it keeps no
    handlers.  A best-effort publisher (``qos.samples: sensor_data``) keeps
    them: a reliable subscriber to it is a real mistake that they report.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    msg_type : type
        Message class.
    topic : str
        Topic name.
    qos : QoSProfile or int
        As for ``Node.create_publisher`` (an int is a reliable keep-last depth).
    overridable : bool
        A hot topic: the standard QoS overrides apply (`qos_overrides`).  A
        reliable profile overridden to best effort keeps no handlers either
        (the handlers are chosen on `qos`, before the override).
    managed : bool
        A lifecycle publisher of a managed node (`beam_observer.ros.managed`):
        it publishes only while the node is active.

    """
    profile = copy.copy(qos) if isinstance(qos, QoSProfile) else QoSProfile(depth=qos)
    # (a copy: rclpy applies the overrides to the profile in place)
    extra = {'qos_overriding_options': qos_overrides()} if overridable else {}
    create = node.create_lifecycle_publisher if managed else node.create_publisher
    if profile.reliability == ReliabilityPolicy.RELIABLE:
        return _overridden(node, topic, 'publisher', lambda: create(
            msg_type, topic, profile,
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False), **extra))
    return _overridden(node, topic, 'publisher',
                       lambda: create(msg_type, topic, profile, **extra))


class AppliedLog:
    """
    Log one "parameters applied" line per parameter-service call, not one per parameter.

    rclpy's ``set_parameters`` (the service behind ``ros2 param set`` and
    ``ros2 param load``) sets a list one parameter at a time, each through
    the on-set and post-set callbacks: a node that logged in its post-set
    callback logged once per parameter of a loaded dump.  `note` collects
    what each post-set callback changed and arms a one-shot timer of period
    zero; it fires on the executor's next turn, after the service call has
    set the whole list, and logs one line naming the changed parameters.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose logger says it.
    summary : callable, optional
        ``summary(settings) -> str``, appended to the line (e.g. the gains
        and the method in force).

    """

    def __init__(self, node, summary=None):
        from rclpy.clock import Clock, ClockType
        self.node = node
        self.summary = summary
        self._clock = Clock(clock_type=ClockType.STEADY_TIME)
        self._changed = []
        self._settings = None
        self._timer = None
        self.lines = 0          # lines logged (one per call)

    def note(self, old: Settings, new: Settings) -> None:
        """Record the change from `old` to `new`; the line follows on the next executor turn."""
        for name, value in new.values.items():
            if repr(old.values.get(name)) != repr(value) and name not in self._changed:
                self._changed.append(name)
        self._settings = new
        if self._timer is None:
            self._timer = self.node.create_timer(0.0, self.flush, clock=self._clock)

    def flush(self) -> None:
        """Log the collected change in one line (the timer's callback; also callable)."""
        timer, self._timer = self._timer, None
        if timer is not None:
            timer.cancel()
            self.node.destroy_timer(timer)
        new, changed = self._settings, self._changed
        self._settings, self._changed = None, []
        if new is None:
            return
        what = ', '.join(f'{name} = {shorten(new.values[name])}' for name in changed[:8])
        if len(changed) > 8:
            what += f' and {len(changed) - 8} more'
        if self.summary is not None:
            what = f'{what or "no value changed"}; {self.summary(new)}'
        self.lines += 1
        self.node.get_logger().info(f'parameters applied: {what or "no value changed"}')
