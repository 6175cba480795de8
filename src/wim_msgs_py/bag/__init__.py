"""rosbag2-compatible MCAP bags (Jazzy layout), pure Python: no rclpy.

- ``BagWriter``: write a bag directory (``metadata.yaml`` + split ``.mcap`` files).
- ``BagReader`` / ``open_bag``: topics and serialized messages, in log-time order.
- ``repair_bag``: recover the complete chunks after a crash; rebuild ``metadata.yaml``.
- ``qos_profile``: an offered QoS profile as rosbag2 writes it.
- ``message_definition``, ``type_hash``: schema text and RIHS01 hash of an installed type.
"""

from wim_msgs_py.bag.errors import (
    BagCorruptError,
    BagError,
    BagFormatError,
    BagWriteError,
    TypeDefinitionError,
)
from wim_msgs_py.bag.metadata import BagInfo, FileInfo, TopicInfo, parse_metadata, qos_profile
from wim_msgs_py.bag.reader import BagMessage, BagReader, open_bag
from wim_msgs_py.bag.repair import FileRepair, close_in_place, repair_bag
from wim_msgs_py.bag.typesys import message_definition, type_hash
from wim_msgs_py.bag.writer import BagWriter

__all__ = [
    "BagCorruptError",
    "BagError",
    "BagFormatError",
    "BagInfo",
    "BagMessage",
    "BagReader",
    "BagWriteError",
    "BagWriter",
    "FileInfo",
    "FileRepair",
    "TopicInfo",
    "TypeDefinitionError",
    "close_in_place",
    "message_definition",
    "open_bag",
    "parse_metadata",
    "qos_profile",
    "repair_bag",
    "type_hash",
]
