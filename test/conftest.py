"""Shared test configuration: make ``test/`` importable (helper modules) and tune hypothesis."""

import os
import sys

import beam_observer.blas  # noqa: F401  (first: one BLAS thread in the test process)
from hypothesis import settings

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

settings.register_profile('default', deadline=None, print_blob=True)
settings.load_profile('default')

pytest_plugins = ['beam_observer.testing']
