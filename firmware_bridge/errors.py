"""Every error the bridge raises, as one small tree.

    BridgeError
    ├── ConfigError          a config, bus spec or port spec is wrong (also a ValueError)
    ├── FrameError           bytes off a wire are not a valid frame: the decoders raise only this
    │   ├── LengthError      wrong number of bytes
    │   ├── UnknownFrameError  an id/message this protocol does not define
    │   ├── ChecksumError    checksum or CRC mismatch
    │   └── RangeError       a field outside its defined range (also raised when encoding)
    ├── FingerprintError     the other side speaks a different protocol version
    └── TransportError       the bus, serial port or socket failed

Safe action: a FrameError means "drop this frame and count it" (the firmware
trips its failsafe on a streak); a TransportError means "stop streaming"; a
ConfigError happens before anything moves.
"""

from __future__ import annotations


class BridgeError(Exception):
    """Base class of every error raised by firmware_bridge."""


class ConfigError(BridgeError, ValueError):
    """A config key, value, bus spec or port spec is invalid."""


class FrameError(BridgeError):
    """Received bytes are not a valid frame; the only error type a decoder raises."""


class LengthError(FrameError):
    """A frame or message has the wrong length."""


class UnknownFrameError(FrameError):
    """A frame id or message type that this protocol does not define."""


class ChecksumError(FrameError):
    """The checksum/CRC carried by a frame does not match its contents."""


class RangeError(FrameError, ValueError):
    """A field is outside its defined range (decoding) or cannot be encoded (encoding)."""


class FingerprintError(BridgeError):
    """The peer announced a protocol fingerprint different from ours."""


class TransportError(BridgeError):
    """The underlying bus, serial port or socket failed."""
