"""The real-time core of beam_observer: numpy and scipy only, never ROS, nothing above it."""
