"""
One BLAS thread for the programs of this package, unless the user chose otherwise.

All matrices here are small (at most a few hundred rows), where a threaded
BLAS only adds overhead and, on a loaded machine, stalls.  A program (a node
executable, the command line, the demo, a benchmark) imports this module
before anything imports numpy::

    import beam_observer.blas  # noqa: F401  (first: one BLAS thread)

which sets each of `VARIABLES` to ``1`` where the environment does not set
it already.  Once numpy is loaded the variables have no effect any more, so
then nothing is changed.  ``import beam_observer`` alone never does this:
a library must not change its caller's environment.
"""

import os
import sys
from typing import MutableMapping, Optional, Tuple

#: The thread-count variables of OpenBLAS, OpenMP and MKL.
VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


def limit(environ: Optional[MutableMapping[str, str]] = None) -> Tuple[str, ...]:
    """
    Set every unset variable of `VARIABLES` to ``1``, if numpy is not imported yet.

    Parameters
    ----------
    environ : mapping, optional
        The environment to change (default ``os.environ``).

    Returns
    -------
    tuple of str
        The variables this call set (empty if numpy was already imported or
        the user had set them all).

    """
    environ = os.environ if environ is None else environ
    if 'numpy' in sys.modules:
        return ()
    changed = tuple(v for v in VARIABLES if v not in environ)
    for var in changed:
        environ[var] = '1'
    return changed


limit()
