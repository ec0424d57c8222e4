"""The protocol's error family.

Every problem the codec can find in bytes or in a message is a :class:`ProtocolError`. The incremental
decoder never raises for bad input on the wire: it counts and skips, and reports what it skipped through
its counters. The strict one-frame functions (:func:`~suitlink.protocol.codec.decode_frame`) and the
encoder raise these, each naming what was wrong.
"""

from __future__ import annotations


class ProtocolError(ValueError):
    """Base of every error raised by ``suitlink.protocol``."""


class FramingError(ProtocolError):
    """The bytes between two delimiters are not a valid frame (COBS, size or CRC)."""


class CobsError(FramingError):
    """The COBS code bytes do not describe the data that follows them."""


class FrameSizeError(FramingError):
    """A frame is shorter than header plus CRC, or longer than the maximum frame size."""


class CrcError(FramingError):
    """The CRC-32 trailer does not match header and payload."""


class VersionError(ProtocolError):
    """The frame's major protocol version is not one this implementation speaks."""


class UnknownMessageError(ProtocolError):
    """The message type is not in the catalogue."""

    def __init__(self, msg_type: int) -> None:
        super().__init__(f"unknown message type 0x{msg_type:02X}")
        self.msg_type = msg_type


class PayloadError(ProtocolError):
    """A known message whose payload is wrong: its length or a field value."""

    def __init__(
        self, message: str, *, msg_type: int, bad_length: bool, field_index: int = 255
    ) -> None:
        super().__init__(message)
        self.msg_type = msg_type
        #: True when the payload length is wrong (NACK BAD_LENGTH), False for a bad value
        #: (NACK BAD_PARAMETER).
        self.bad_length = bad_length
        #: Index in the message's FIELDS of the offending field; 255 when no single field is.
        self.field_index = field_index


class EncodeError(ProtocolError):
    """A message cannot be encoded: a field is out of its range or the frame would be too long."""
