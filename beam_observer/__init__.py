"""
beam_observer: modal state estimation of a flexible beam carrying a body on a spring.

The mathematics lives in `beam_observer.model` (numpy and scipy only); the
ROS 2 nodes are thin wrappers around it.

All matrices here are small (at most a few hundred rows), where a threaded
BLAS only adds overhead and, on a loaded machine, stalls: unless the user has
chosen otherwise, OpenBLAS is limited to one thread (this only takes effect
if numpy has not been imported yet).
"""

import os
import sys

if 'numpy' not in sys.modules:
    for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ.setdefault(_var, '1')
