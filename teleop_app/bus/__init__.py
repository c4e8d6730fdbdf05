"""The Zenoh bus: configuration, key expressions, codec, message schemas and the `Bus` node wrapper."""
from . import keys
from .codec import CodecError, decode, encode
from .config import DEFAULT_BASE_PORT, BusConfig, find_free_base_port, open_session
from .counters import Counters
from .memory import MemoryBus
from .node import DEFAULT_BLOCK_TOPICS, Bus, Heartbeat, LatestValue, Publisher, Subscription, publisher_session
from .schemas import SCHEMAS, SchemaError, make, validate

__all__ = [
    "keys", "CodecError", "decode", "encode", "DEFAULT_BASE_PORT", "BusConfig", "find_free_base_port",
    "open_session", "Counters", "MemoryBus", "DEFAULT_BLOCK_TOPICS", "Bus", "Heartbeat", "LatestValue", "Publisher",
    "Subscription", "publisher_session", "SCHEMAS", "SchemaError", "make", "validate",
]
