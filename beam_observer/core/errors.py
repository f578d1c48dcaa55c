"""Errors raised by the model for invalid parameters."""

import contextlib


class ParameterError(ValueError):
    """
    A parameter has a value outside what the model allows.

    Parameters
    ----------
    name : str
        The model raises it with the name of its own argument or field
        (``gains``, ``dt``, ``body_position``); the settings layer and the
        CLI translate it (`translated`) to the parameter key
        (``observer.gains``, ``beam.body_position``) or the flag (``--dt``)
        the user set.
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

    def renamed(self, name):
        """Return the same refusal (same class) under another name."""
        return type(self)(name, self.value, self.allowed)


@contextlib.contextmanager
def translated(names):
    """
    Re-raise a `ParameterError` from the block under the caller's name for it.

    Parameters
    ----------
    names : dict or callable
        From the model's argument name to the caller's (a parameter key, a
        command-line flag); a callable returns it or None.  A name it does
        not know is raised as it is.

    """
    try:
        yield
    except ParameterError as err:
        new = names(err.name) if callable(names) else names.get(err.name)
        if new is None or new == err.name:
            raise
        raise err.renamed(new) from None
