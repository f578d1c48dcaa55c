"""
The parameter schema: one module per section, joined once.

`SCHEMA` is every `Param` in the order of the parameter table
(docs/parameters.md): the beam and the model (`beam`), the observer
(`observer`), the plant (`plant`), what every node has (`common`) and the
controller (`controller`, which also declares, read-only, what it reads of
the others' entries).  `BY_NAME` finds an entry by name; `owned` and
`runtime_names` say what a node declares.  A new parameter goes into the
tuple of its section.
"""

from beam_observer.config.schema import beam, common, controller, observer, plant
from beam_observer.config.schema.param import (  # noqa: F401 (the names every user needs)
    CONTROLLER, ESTIMATION_NODES, FLOATS, KIND_NAMES, MONITOR, NODES, OBSERVER, Param, PLANT)

SCHEMA = controller.with_controller(
    beam.SCHEMA + observer.SCHEMA + plant.SCHEMA + common.SCHEMA + controller.SCHEMA)
BY_NAME = {p.name: p for p in SCHEMA}


def owned(node: str) -> tuple:
    """Return the `Param` entries that `node` (``plant``, ``observer``, ``monitor``) declares."""
    # (copies another node's parameters read at start are read-only there: `as_owned`)
    return tuple(controller.as_owned(p, node) for p in SCHEMA if node in p.owners)


def runtime_names(node: str) -> frozenset:
    """Return the names `node` accepts changes of at run time (the others are read-only)."""
    return frozenset(p.name for p in owned(node) if p.runtime)
