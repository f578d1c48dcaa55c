"""Errors raised by the model for invalid parameters."""


class ParameterError(ValueError):
    """
    A parameter has a value outside what the model allows.

    Parameters
    ----------
    name : str
        Parameter name as in ``config/beam.yaml`` (dotted, e.g.
        ``beam.sensor_positions``).
    value : object
        The offending value.
    allowed : str
        What would be accepted.

    Notes
    -----
    ``str(err)`` is a single line, ``"<name> = <value>: expected <allowed>"``,
    suitable for a command-line error or a refused ROS parameter change.

    """

    def __init__(self, name, value, allowed):
        self.name, self.value, self.allowed = name, value, allowed
        super().__init__(f'{name} = {value!r}: expected {allowed}')
