"""
Declare the shared parameter schema on a ROS node and validate changes.

Every entry of `beam_observer.settings.SCHEMA` becomes a ROS parameter with
dynamic typing (so ``rate: 1000`` in a YAML file is accepted for a float and
``gains: [6, 6, 6, 6, 6]`` for a float list); the values are then checked
by `beam_observer.settings.Settings`, which raises a `ParameterError` that
names the parameter, its value and what is allowed.
"""

from beam_observer.model.errors import ParameterError
from beam_observer.settings import coerce, SCHEMA, Settings
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import (
    HistoryPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy)


def declare_settings(node):
    """
    Declare every schema parameter on `node` and return the validated `Settings`.

    Parameters
    ----------
    node : rclpy.node.Node
        The node (its overrides come from ``--ros-args`` and params files).

    Returns
    -------
    Settings
        The checked values.

    Raises
    ------
    ParameterError
        The first invalid value, by name.

    """
    values = {}
    for p in SCHEMA:
        desc = ParameterDescriptor(description=p.description, dynamic_typing=True)
        param = node.declare_parameter(p.name, p.default, desc)
        values[p.name] = _value(param.value)
    return Settings(values)


def _value(value):
    """Plain Python value of a parameter (arrays come back as array or list)."""
    if isinstance(value, (list, tuple)) or hasattr(value, 'typecode'):
        return list(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def candidate_settings(settings, params, mutable):
    """
    Return the `Settings` that a parameter change would produce, or raise.

    Parameters
    ----------
    settings : Settings
        The values in force.
    params : list of rclpy.parameter.Parameter
        The requested changes.
    mutable : set of str
        Names that may change at run time; others are refused.

    Returns
    -------
    Settings
        The new, validated values.

    Raises
    ------
    ParameterError
        Naming the refused parameter and why.

    """
    values = dict(settings.values)
    changed = []
    for param in params:
        if param.name == 'use_sim_time':
            continue
        values[param.name] = coerce(param.name, _value(param.value))
        changed.append(param)
    new = Settings(values)             # an invalid value is refused for what it is ...
    for param in changed:              # ... a valid one for being structural
        if param.name not in mutable and values[param.name] != settings.values[param.name]:
            raise ParameterError(param.name, _value(param.value),
                                 'no change at run time (restart the node to change it)')
    return new


def set_parameters_callback(node, get_settings, apply, mutable):
    """
    Install an on-set-parameters callback that validates and applies atomically.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    get_settings : callable
        Returns the `Settings` in force.
    apply : callable
        Called with the new `Settings` when the change is valid; it must
        either apply everything or raise `ParameterError` having changed
        nothing.
    mutable : set of str
        Parameters that may change at run time.

    """
    def callback(params):
        try:
            new = candidate_settings(get_settings(), params, mutable)
            apply(new)
        except ParameterError as err:
            node.get_logger().warning(f'parameter change refused: {err}')
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)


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


def create_publisher(node, msg_type, topic, qos):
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

    """
    profile = qos if isinstance(qos, QoSProfile) else QoSProfile(depth=qos)
    if profile.reliability == ReliabilityPolicy.RELIABLE:
        return node.create_publisher(
            msg_type, topic, profile,
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
    return node.create_publisher(msg_type, topic, profile)
