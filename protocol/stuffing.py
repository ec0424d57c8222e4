"""COBS byte stuffing (Cheshire & Baker, 1999): no 0x00 byte inside a frame, at most one byte of
overhead per 254.

The hot path uses the C implementation of the ``cobs`` package. :func:`encode_reference` and
:func:`decode_reference` are the same algorithm in plain Python, kept as the readable definition a
firmware author can port line by line; the property tests check the two agree.
"""

from __future__ import annotations

from cobs import cobs as _cobs_c

from .errors import CobsError

__all__ = ["decode", "decode_reference", "encode", "encode_reference", "max_encoded_size"]


def max_encoded_size(n: int) -> int:
    """Largest COBS encoding of ``n`` bytes: one code byte per started block of 254."""
    return n + n // 254 + 1


def encode(data: bytes | bytearray | memoryview) -> bytes:
    """Stuff ``data`` so the result contains no 0x00 byte."""
    return bytes(_cobs_c.encode(data))


def decode(data: bytes | bytearray | memoryview) -> bytes:
    """Undo :func:`encode`; raise :class:`CobsError` if ``data`` is not valid COBS."""
    try:
        return bytes(_cobs_c.decode(data))
    except _cobs_c.DecodeError as exc:
        raise CobsError(f"invalid COBS block: {exc}") from None


def encode_reference(data: bytes | bytearray | memoryview) -> bytes:
    """Plain-Python COBS encoder: the readable definition."""
    out = bytearray()
    block = bytearray()
    after_full_block = False  # a full 254-byte block implies no zero after it
    for byte in bytes(data):
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
            after_full_block = False
        else:
            block.append(byte)
            after_full_block = False
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
                after_full_block = True
    if not after_full_block:
        # The final block; omitted when the data ends exactly on a full block.
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def decode_reference(data: bytes | bytearray | memoryview) -> bytes:
    """Plain-Python COBS decoder: the readable definition."""
    src = bytes(data)
    out = bytearray()
    i = 0
    n = len(src)
    while i < n:
        code = src[i]
        if code == 0:
            raise CobsError(f"zero byte at offset {i} inside a COBS block")
        end = i + code
        if end > n:
            raise CobsError(f"code byte at offset {i} claims {code - 1} bytes, only {n - i - 1} left")
        block = src[i + 1 : end]
        if 0 in block:
            raise CobsError(f"zero byte inside the block that starts at offset {i}")
        out += block
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)
