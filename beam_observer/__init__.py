"""
beam_observer: modal state estimation of a flexible beam carrying a body on a spring.

The mathematics lives in `beam_observer.model` (numpy and scipy only); the
ROS 2 nodes are thin wrappers around it.

Importing the package changes nothing in the caller's process: no
environment variable is set.  The programs the package installs (the node
executables, ``beam-observer``, ``python -m beam_observer`` and the demo)
and the benchmarks limit numpy's BLAS to one thread before numpy is
imported, through `beam_observer.blas`.
"""
