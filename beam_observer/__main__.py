"""``python -m beam_observer``: the command line (see `beam_observer.cli`)."""

import sys

from beam_observer.cli import main

sys.exit(main())
