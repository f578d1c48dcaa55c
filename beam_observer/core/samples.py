"""
The validation of a sample's vector, as the observer node and a replay apply it (no ROS).

`read_vector` checks a ``sensor_msgs/JointState``-like object (``name`` and
the three arrays: an rclpy message or a decoded
`beam_observer.recorded.codec.JointStateSample`) and raises `SampleError`
with a short machine-readable reason.  Message content that is echoed back
(in log lines and in ``/diagnostics``) is cut to `MAX_ECHO` characters by
`cut` and `describe_names`: one message with eight names of 1 MB each must
not become an 8 MB log line.
"""

import numpy as np

# Largest magnitude accepted in a sample: anything larger is a broken sensor
# or a corrupted message (the modal states of a real beam are many orders
# smaller), and folding it in could overflow the estimate.
MAX_ABS = 1e12

# Longest echo of message content (characters): `cut` shortens beyond it.
MAX_ECHO = 300
# Longest echo of one name inside a list of names (characters).
MAX_ECHO_NAME = 32
# Names echoed from a list of names.
MAX_ECHO_NAMES = 4


def cut(text, limit=MAX_ECHO):
    """
    Return ``str(text)`` cut to at most `limit` characters, saying how long it was.

    Parameters
    ----------
    text : object
        Anything; converted with ``str``.
    limit : int
        Most characters returned (at least 24).

    Returns
    -------
    str
        `text` unchanged if short enough, else its start followed by
        ``'...(N chars)'`` (N the original length), `limit` characters in all.

    """
    text = str(text)
    if len(text) <= limit:
        return text
    tail = f'...({len(text)} chars)'
    return text[:max(0, max(limit, 24) - len(tail))] + tail


def describe_names(names):
    """
    Echo a list of names briefly: the first `MAX_ECHO_NAMES`, each cut to `MAX_ECHO_NAME`.

    Parameters
    ----------
    names : sequence of str
        The names (e.g. ``JointState.name``), of any length.

    Returns
    -------
    str
        ``['a', 'b']``, or ``12 names ['a', 'b', 'c', 'd', ...]`` for a
        longer list; never longer than `MAX_ECHO`.

    """
    shown = ', '.join(repr(cut(n, MAX_ECHO_NAME)) for n in list(names[:MAX_ECHO_NAMES]))
    if len(names) > MAX_ECHO_NAMES:
        return cut(f'{len(names)} names [{shown}, ...]')
    return cut(f'[{shown}]')


class SampleError(ValueError):
    """
    A message that cannot be used, with a short machine-readable ``reason``.

    Parameters
    ----------
    reason : str
        Machine-readable reason (``wrong_names``, ...), cut to 40 characters.
    detail : str
        Human-readable detail, cut to `MAX_ECHO` characters: it may quote
        message content, and the text of the error is logged and published.

    """

    def __init__(self, reason, detail):
        self.reason = cut(reason, 40)
        self.detail = cut(detail)
        super().__init__(f'{self.reason}: {self.detail}')


def read_vector(msg, field, names):
    """
    Extract and validate one float vector from a JointState.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        The message.
    field : {'position', 'velocity', 'effort'}
        Which array to read.
    names : list of str
        The names the message must carry, in this order.

    Returns
    -------
    ndarray
        A copy of the values.

    Raises
    ------
    SampleError
        ``wrong_names``, ``wrong_length``, ``non_finite`` or ``out_of_range``
        (``|value| > MAX_ABS``).

    """
    got = msg.name
    if got != names and list(got) != names:     # a list compares at once, a tuple copied
        raise SampleError('wrong_names',
                          f'expected {describe_names(names)}, got {describe_names(got)}')
    raw = getattr(msg, field)
    if len(raw) != len(names):
        raise SampleError('wrong_length', f'{field} has {len(raw)} values, expected {len(names)}')
    values = np.array(raw, dtype=float)
    # One reduction on the hot path: NaN and Inf make the maximum fail the
    # test too (a sum of squares would be cheaper but overflows, with a
    # RuntimeWarning, on values near 1e300); only then are the specific
    # checks run, to name the reason.
    if not np.abs(values).max(initial=0.0) <= MAX_ABS:
        if not np.all(np.isfinite(values)):
            raise SampleError('non_finite', f'{field} contains NaN or Inf')
        if np.any(np.abs(values) > MAX_ABS):
            raise SampleError('out_of_range', f'{field} has a value beyond +-{MAX_ABS:g}')
    return values
