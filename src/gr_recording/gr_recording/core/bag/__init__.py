"""rosbag2 (Jazzy) compatible MCAP bags from pure Python: write, read, recover, pace playback.

ROS-free: nothing here imports rclpy or *_msgs. The layout follows the Jazzy C++ writer exactly
(see docs/recording.md and the reference notes `rosbag2_mcap.md`):

- `metadata`  metadata.yaml version 9 (writer, strict reader);
- `writer`    `BagWriter`: zstd chunks, channel QoS + type hash, `rosbag2` metadata records,
              split by size or duration, flush, atomic metadata.yaml at close;
- `reader`    `BagReader`: a bag directory (all splits, one log-time ordered stream) or a file;
- `recovery`  rebuild an unfinished (crashed) bag;
- `player`    `Pacer`: the wall-clock schedule of a replay.

The schema text and type hashes (`gr_common.core.msgdefs`) and the QoS profiles as plain dicts
(`gr_common.core.qos_profiles`) are shared with the live view.
"""
from gr_recording.core.bag.errors import BagError, BagNameError  # noqa: F401
