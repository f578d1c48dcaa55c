"""
beam_observer: modal state estimation of a flexible beam carrying a body on a spring.

The folders are the layers (README.md, "Layout"):

``core``
    The real-time mathematics: beam, modal system, flows, observers,
    plant, checks, the streaming estimator and the nodes' policies
    (matching, status rules, settings changes).  numpy and scipy only.
``studies``
    Offline analysis on the core: exact error, decay atlas, gain design,
    noise and spillover studies, figures.
``config``
    The parameter schema and settings (ROS-free).
``recorded``
    Recorded data without ROS: the JointState codec, reading bags,
    scanning, replay.
``ros``
    Everything that imports rclpy or ROS messages: the four nodes, the
    runner, parameter descriptors, messages, diagnostics, record and
    play, the demo.

Imports go down only: ros -> recorded, config, studies, core; recorded ->
config, core; studies -> core; config -> core; core -> nothing above it
(``test/test_layout.py``).

Importing the package changes nothing in the caller's process: no
environment variable is set.  The programs the package installs (the node
executables, ``beam-observer``, ``python -m beam_observer`` and the demo)
and the benchmarks limit numpy's BLAS to one thread before numpy is
imported, through `beam_observer.blas`.
"""
