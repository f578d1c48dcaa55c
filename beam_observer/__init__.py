"""
beam_observer: modal state estimation of a flexible beam carrying a body on a spring.

The folders are the layers (the README's "Layout"):

``core``
    The real-time mathematics: beam, modal system, flows, observers,
    plant, checks, the streaming estimator.  numpy and scipy only.
``studies``
    Offline analysis on the core: exact error, decay atlas, gain design,
    noise and spillover studies, figures.
``config``
    The parameter schema and settings (ROS-free).
``ros``
    Everything that imports rclpy or ROS messages: the three nodes, the
    runner, parameter descriptors, messages, diagnostics, bags, the demo.

Imports go down only: ros -> config, studies, core; studies -> core;
config -> core; core -> nothing above it (``test/test_layout.py``).

Importing the package changes nothing in the caller's process: no
environment variable is set.  The programs the package installs (the node
executables, ``beam-observer``, ``python -m beam_observer`` and the demo)
and the benchmarks limit numpy's BLAS to one thread before numpy is
imported, through `beam_observer.blas`.
"""
