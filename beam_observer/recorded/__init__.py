"""
Recorded data without ROS: the JointState codec, reading bags, replay (docs/replay.md).

`codec` (CDR bytes of the package's messages), `reader` (rosbag2 bags and
MCAP files opened and checked), `scan` (the one-pass numpy scan of regular
MCAP files), `replay` (the observer node's estimator run on a bag).
"""
