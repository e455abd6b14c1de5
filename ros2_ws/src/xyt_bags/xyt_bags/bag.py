"""The names ``benchmarks/bags.py`` imports from this module's former self, kept for it.

The bag code lives in `bag_format` (errors, storages, QoS, the session's topics),
`bag_typestore` (the message types), `bag_writer` and `bag_reader`; import from those.
"""

from .bag_format import offered_qos
from .bag_typestore import default_message, ns_to_stamp, session_typestore
from .bag_writer import BagWriter

__all__ = ["BagWriter", "default_message", "ns_to_stamp", "offered_qos", "session_typestore"]
