"""
One entry of the parameter schema (`Param`) and the names every section uses.

The sections (`beam_observer.config.schema.beam`, ``observer``, ``plant``,
``common``, ``controller``) each list their entries; the package joins them
once into `beam_observer.config.schema.SCHEMA`.
"""

from dataclasses import dataclass, field, KW_ONLY
import math

FLOATS = 'float[]'
PLANT, OBSERVER, MONITOR, CONTROLLER = 'plant', 'observer', 'monitor', 'controller'
NODES = (PLANT, OBSERVER, MONITOR, CONTROLLER)
# The nodes that declare an entry whose name starts with no node's name and that
# says nothing else (the controller declares only what `controller.CONTROLLER_READS`
# and `controller.CONTROLLER_GENERIC` name, besides its own controller.*).
ESTIMATION_NODES = (PLANT, OBSERVER, MONITOR)
KIND_NAMES = {bool: 'bool', int: 'int', float: 'float', str: 'string', FLOATS: 'float[]'}
# Ranges shared by several sections.
RATE = {'unit': 'Hz', 'low': 1.0, 'high': 1e5, 'why': '1 Hz .. 100 kHz: a step of 10 us .. 1 s'}
PERIOD = {'unit': 's', 'low': 1e-3, 'high': 3600.0, 'why': '1 ms .. 1 h'}


def _default_owners(name):
    """Nodes that declare `name` when its entry does not say: by the name's first part."""
    head = name.split('.', 1)[0]
    return (head,) if head in NODES else ESTIMATION_NODES


@dataclass(frozen=True)
class Param:
    """
    One parameter of the schema.

    The first five fields are positional (``Param(name, default, kind,
    description, choices)``); the rest are keyword-only.

    Attributes
    ----------
    name : str
        Dotted name (``observer.gains``).
    default : object
        Default value.
    kind : type or str
        ``bool``, ``int``, ``float``, ``str`` or `FLOATS` (a list of floats).
    description : str
        One line, without the unit.
    choices : tuple of str
        The allowed strings (empty: any).
    unit : str
        SI unit of the value (of each element for lists); empty if none.
    low, high : float or None
        Range of a number (of each element of a list); None: unbounded on
        that side (only for the model's own checks, e.g. sensor positions
        inside the beam).
    low_open, high_open : bool
        The bound itself is excluded.
    off : float or None
        One value outside the range that switches the feature off
        (``marker.rate: 0``).
    owners : tuple of str
        The nodes (`NODES`) that declare it; the CLI reads every parameter.
        Default: the node its name starts with, else `ESTIMATION_NODES`.
    runtime : bool
        It may change at run time through the parameter service; otherwise
        it is read-only in the node (restart to change it).
    rebuilds : str
        What a run-time change rebuilds (for the parameter table).
    why : str
        The reason for the range (for the parameter table).

    """

    name: str
    default: object
    kind: object
    description: str
    choices: tuple = ()
    _: KW_ONLY
    unit: str = ''
    low: float = None
    high: float = None
    low_open: bool = False
    high_open: bool = False
    off: float = None
    owners: tuple = None
    runtime: bool = False
    rebuilds: str = ''
    why: str = field(default='', compare=False)

    def __post_init__(self):
        if self.owners is None:
            object.__setattr__(self, 'owners', _default_owners(self.name))

    @property
    def numeric(self) -> bool:
        """Return True for ``int``, ``float`` and ``float[]`` parameters."""
        return self.kind in (int, float, FLOATS)

    def in_range(self, x) -> bool:
        """Return True if the number `x` is allowed (finite, within the range, or `off`)."""
        if self.off is not None and (x == self.off or math.isnan(self.off) and math.isnan(x)):
            return True
        if not math.isfinite(x):
            return False
        if self.low is not None and (x < self.low or self.low_open and x == self.low):
            return False
        if self.high is not None and (x > self.high or self.high_open and x == self.high):
            return False
        return True

    def range_text(self) -> str:
        """Return the range as text: ``1 .. 1e+05``, ``(0, 1e+06]``, ``0 or 0.01 .. 1000``."""
        if not self.numeric:
            return ' \\| '.join(self.choices) if self.choices else ''
        if self.low is None and self.high is None:
            return 'finite'
        lo = '-inf' if self.low is None else f'{self.low:g}'
        hi = 'inf' if self.high is None else f'{self.high:g}'
        if self.low_open or self.high_open:
            text = f'{"(" if self.low_open else "["}{lo}, {hi}{")" if self.high_open else "]"}'
        else:
            text = f'{lo} .. {hi}'
        return text if self.off is None else f'{self.off:g} or {text}'

    def allowed(self) -> str:
        """Return what a refusal says is expected, e.g. ``a number in 1 .. 1e+05 Hz``."""
        unit = f' {self.unit}' if self.unit else ''
        rng = self.range_text().replace(' \\| ', ' | ')
        if self.off is not None:
            rng = rng.split(' or ', 1)[1]
        if self.kind is FLOATS:
            return f'a list of numbers, each in {rng}{unit}'
        what = 'an integer' if self.kind is int else 'a number'
        text = f'{what} in {rng}{unit}'
        if self.off is None:
            return text
        return f'{self.off:g} ({"inherit" if math.isnan(self.off) else "off"}) or {text}'
