"""Shared test configuration: make ``test/`` importable (fem_reference) and tune hypothesis."""

import os
import sys

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

from hypothesis import settings  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

settings.register_profile('default', deadline=None, print_blob=True)
settings.load_profile('default')

pytest_plugins = ['beam_observer.testing']
