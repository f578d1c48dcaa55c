"""``python -m beam_observer``: the command line (see `beam_observer.cli`)."""

import sys

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
from beam_observer.cli import main

sys.exit(main())
