"""
Recorded data without ROS: the JointState codec, reading bags, replay (docs/replay.md).

`cdr` (the CDR layout of the package's hot messages: JointState, Float64,
Float64MultiArray, Clock), `templates` (their pre-encoded buffers for the
nodes), `codec` (JointState bytes for bags, one by one or in blocks), `reader` (rosbag2 bags and
MCAP files opened and checked), `scan` (the one-pass numpy scan of regular
MCAP files), `replay` (the observer node's estimator run on a bag).
"""
