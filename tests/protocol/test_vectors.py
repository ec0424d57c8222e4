"""The shipped conformance vectors are what the generator makes, and this decoder passes them."""

from __future__ import annotations

import pytest

from suitlink.protocol.vectors import build_vectors, check_vector, load_vectors

VECTORS = load_vectors()["vectors"]


def test_shipped_file_is_the_generator_output() -> None:
    assert load_vectors() == build_vectors(), (
        "protocol/vectors/v1.0/vectors.json is stale: run python -m suitlink.protocol.vectors"
    )


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"] for v in VECTORS])
def test_decoder_conforms(vector) -> None:
    assert check_vector(vector) == []


def test_vectors_cover_every_message_type_and_the_invalid_cases() -> None:
    from suitlink.protocol import MESSAGES, MsgType

    types = {f["type"] for v in VECTORS for f in v["expect"]}
    assert {MsgType(t).name for t in MESSAGES} <= types
    names = {v["name"] for v in VECTORS}
    for case in ("bad_crc", "bad_cobs", "too_short", "too_long", "other_major_version",
                 "newer_minor_appended_field", "unknown_type", "bad_length", "bad_parameter",
                 "junk_between_frames"):
        assert case in names


def test_check_vector_reports_a_disagreement() -> None:
    vector = dict(VECTORS[0])
    vector["expect"] = [dict(vector["expect"][0], seq=vector["expect"][0]["seq"] + 1)]
    assert check_vector(vector) != []
    broken = dict(VECTORS[0], counters={"frames": 2})
    assert any("counter frames is 1" in p for p in check_vector(broken))
