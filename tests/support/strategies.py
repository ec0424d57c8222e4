"""Hypothesis strategies for every message of the catalogue, derived from its field tables."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import strategies as st

from suitlink.protocol.catalogue import (
    MESSAGES,
    DeviceInfo,
    Field,
    Message,
    OrientationFrame,
    RawFrame,
)


def _f32(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(
        min_value=None if math.isinf(lo) else lo,
        max_value=None if math.isinf(hi) else hi,
        allow_nan=False,
        allow_infinity=False,
        width=32,
    )


def item_strategy(f: Field) -> st.SearchStrategy[Any]:
    if f.choices is not None:
        return st.sampled_from([int(c) for c in f.choices])
    lo, hi = f.bounds()
    if f.wire == "f32":
        return _f32(lo, hi)
    return st.integers(int(lo), int(hi))


def field_strategy(f: Field) -> st.SearchStrategy[Any]:
    if f.text:
        return st.text(max_size=f.max_items // 4)
    if f.record is not None:
        rec = f.record
        one = st.builds(rec, *[item_strategy(rf) for rf in rec.FIELDS])
        return st.lists(one, max_size=min(f.max_items, 20)).map(tuple)
    if f.prefixed:
        return st.lists(item_strategy(f), max_size=min(f.max_items, 20)).map(tuple)
    if f.count > 1:
        return st.tuples(*[item_strategy(f)] * f.count)
    return item_strategy(f)


@st.composite
def device_infos(draw: st.DrawFn) -> DeviceInfo:
    values = {f.name: draw(field_strategy(f)) for f in DeviceInfo.FIELDS}
    values["placements"] = values["placements"][:32] or (0,)
    values["sensor_count"] = len(values["placements"])
    return DeviceInfo(**values)


@st.composite
def stream_frames(draw: st.DrawFn, cls: type[RawFrame] | type[OrientationFrame]) -> Message:
    n = draw(st.integers(0, 32))
    present = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    status = rng.integers(0, 256, n)
    if cls is RawFrame:
        samples = rng.integers(-32768, 32768, (n, 9))
        return RawFrame.from_slots(samples.reshape(n, 9), status, present)
    q = rng.integers(-(2**31), 2**31, (n, 4))
    return OrientationFrame.from_slots(q.reshape(n, 4), status, present)


def message_strategy(cls: type[Message]) -> st.SearchStrategy[Message]:
    if cls is DeviceInfo:
        return device_infos()
    if cls in (RawFrame, OrientationFrame):
        return stream_frames(cls)  # type: ignore[arg-type]
    return st.builds(cls, *[field_strategy(f) for f in cls.FIELDS])


#: Any message of the catalogue.
messages: st.SearchStrategy[Message] = st.one_of(
    [message_strategy(cls) for cls in MESSAGES.values()]
)


@st.composite
def framed(draw: st.DrawFn, max_frames: int = 12) -> list[tuple[Message, int, int]]:
    """A list of (message, seq, time_us) with consecutive sequence numbers."""
    msgs = draw(st.lists(messages, min_size=1, max_size=max_frames))
    seq0 = draw(st.integers(0, 0xFFFF))
    t0 = draw(st.integers(0, 0xFFFFFFFF))
    return [(m, (seq0 + i) & 0xFFFF, (t0 + 1000 * i) & 0xFFFFFFFF) for i, m in enumerate(msgs)]
