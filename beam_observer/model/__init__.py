"""Mathematical core of beam_observer: numpy and scipy only, never ROS."""
