"""rosbag2-compatible MCAP bags (Jazzy layout), pure Python: no rclpy.

- ``BagWriter``: write a bag directory (``metadata.yaml`` + split ``.mcap`` files).
- ``BagReader`` / ``open_bag``: topics and serialized messages, in log-time order.
- ``repair_bag``: recover the complete chunks after a crash; rebuild ``metadata.yaml``.
- ``qos_profile``: an offered QoS profile as rosbag2 writes it.
- ``message_definition``, ``type_hash``: schema text and RIHS01 hash of an installed type.

Example
-------
Write the latched site description, read it back (``wim_msgs_py.bagio`` does
the same for every topic of the contract: ``write_records_bag``,
``read_records_bag``):

>>> import tempfile
>>> from pathlib import Path
>>> from rclpy.serialization import deserialize_message, serialize_message
>>> from std_msgs.msg import String
>>> from wim_msgs_py.bag import BagReader, BagWriter, qos_profile
>>> bag = Path(tempfile.mkdtemp()) / "site"
>>> with BagWriter(bag) as w:
...     w.add_topic("/wim/site", "std_msgs/msg/String",
...                 [qos_profile(depth=1, durability="transient_local")])
...     w.write("/wim/site", serialize_message(String(data='{"schema":"..."}')), 10**18)
>>> r = BagReader(bag)
>>> r.topics["/wim/site"].type
'std_msgs/msg/String'
>>> [(m.topic, m.log_time_ns, deserialize_message(m.data, String).data)
...  for m in r.messages()]
[('/wim/site', 1000000000000000000, '{"schema":"..."}')]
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
