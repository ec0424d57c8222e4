"""The catalogue, the construct definitions and docs/protocol.md say the same thing."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from suitlink.protocol import MESSAGES, NackCode, OrientationFrame, RawFrame, SensorStatusBits
from suitlink.protocol import declarative as D
from suitlink.protocol.catalogue import Message, MsgType
from suitlink.protocol.payload import encode_payload
from suitlink.protocol.spec import field_table, message_table
from support.strategies import message_strategy

pytestmark = pytest.mark.xdist_group("spec")  # shared fixtures: computed once, on one worker

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


def _section(doc: str, heading: str) -> str:
    start = doc.index(heading)
    nxt = doc.find("\n### ", start + len(heading))
    nxt2 = doc.find("\n## ", start + len(heading))
    ends = [e for e in (nxt, nxt2) if e != -1]
    return doc[start:min(ends)] if ends else doc[start:]


@pytest.mark.parametrize("cls", list(MESSAGES.values()), ids=lambda c: c.__name__)
def test_doc_has_exactly_the_catalogue_table(doc, cls) -> None:
    heading = f"### 0x{int(cls.TYPE):02X} {cls.TYPE.name}"
    assert heading in doc, f"docs/protocol.md lacks the section {heading!r}"
    assert field_table(cls) in _section(doc, heading)


def test_doc_lists_no_message_the_catalogue_lacks(doc) -> None:
    documented = {int(h, 16) for h in re.findall(r"^### 0x([0-9A-F]{2}) ", doc, re.M)}
    assert documented == set(MESSAGES)


def test_doc_summary_is_the_spec_command_table(doc) -> None:
    assert message_table() in doc


def test_doc_nack_and_status_tables_match_the_enums(doc) -> None:
    for code in NackCode:
        assert re.search(rf"^\| {int(code)} \| {code.name} \|", doc, re.M), code
    for bit in SensorStatusBits:
        assert re.search(rf"^\| 0x{int(bit):02X} \| {bit.name} \|", doc, re.M), bit


def _construct_names(t: int) -> list[str]:
    con = D.PAYLOADS[t]
    names = [sc.name for sc in con.subcons]
    if t in (MsgType.RAW_FRAME, MsgType.ORIENTATION_FRAME):
        entry = D.RAW_ENTRY if t == MsgType.RAW_FRAME else D.ORIENTATION_ENTRY
        return ["mask", *[sc.name for sc in entry.subcons]]
    return names


@pytest.mark.parametrize("t", sorted(MESSAGES), ids=lambda t: MsgType(t).name)
def test_construct_fields_match_the_catalogue(t) -> None:
    assert set(D.PAYLOADS) == set(MESSAGES)
    assert _construct_names(t) == [f.name for f in MESSAGES[t].FIELDS]


def _as_construct_value(msg: Message) -> dict[str, Any]:
    if isinstance(msg, (RawFrame, OrientationFrame)):
        names = msg.entries.dtype.names
        assert names is not None
        rows = [{n: (e[n].tolist()) for n in names} for e in msg.entries]
        return {"mask": msg.mask, "entries": rows}
    out: dict[str, Any] = {}
    for f in type(msg).FIELDS:
        v = getattr(msg, f.name)
        if f.record is not None:
            v = [{rf.name: getattr(r, rf.name) for rf in f.record.FIELDS} for r in v]
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


@pytest.mark.parametrize("cls", list(MESSAGES.values()), ids=lambda c: c.__name__)
@given(data=st.data())
def test_construct_builds_and_parses_the_same_bytes(cls, data) -> None:
    msg = data.draw(message_strategy(cls))
    fast = encode_payload(msg)
    con = D.PAYLOADS[int(cls.TYPE)]
    value = _as_construct_value(msg)
    assert con.build(value) == fast
    parsed = con.parse(fast)
    for key, want in value.items():
        got = parsed[key]
        if isinstance(want, list) and want and isinstance(want[0], dict):
            assert [{k: r[k] for k in w} for r, w in zip(got, want, strict=True)] == want
        else:
            assert (list(got) if isinstance(want, list) else got) == want


def test_construct_frame_body_checks_the_crc() -> None:
    from cobs import cobs

    from suitlink.protocol import SetRate, encode

    body = cobs.decode(encode(SetRate(100), seq=7)[1:-1])
    parsed = D.frame_body(body)
    assert parsed.signed.value.header.seq == 7 and parsed.signed.value.payload == b"\x64\x00"
    broken = bytearray(body)
    broken[-1] ^= 1
    with pytest.raises(Exception, match="wrong checksum"):
        D.frame_body(bytes(broken))
