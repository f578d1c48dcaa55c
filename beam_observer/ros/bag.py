"""
The former home of recorded data, kept as the names it exported (a re-export).

Reading, the codec, scan and replay are `beam_observer.recorded`; writing is
`beam_observer.recorded.writer`; ``record`` and ``play`` (rclpy) are
`beam_observer.ros.record_play` (docs/recorded.md).  Importing this module
imports rclpy only when ``record`` or ``play`` is called.
"""

from beam_observer.recorded.errors import BagError  # noqa: F401
from beam_observer.recorded.writer import (default_qos, METADATA_VERSION,  # noqa: F401
                                           RECORD_TOPICS, write_bag, write_csv)
from beam_observer.ros.record_play import message_class, play, record  # noqa: F401
