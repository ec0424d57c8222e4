"""The device-side endpoints and the mem:// pair, over real descriptors and sockets."""

from __future__ import annotations

import socket

import pytest
import serial

from suitlink.transport import LinkClosed, LinkError, PtyEndpoint, TcpEndpoint, mem_pair, open_link

pytestmark = pytest.mark.realtime  # real processes and real time: `-m 'not realtime'` skips


def test_mem_pair_moves_bytes_and_hooks_see_them() -> None:
    a, b = mem_pair("t")
    seen: list[bytes] = []
    a.hook = lambda data: (seen.append(data), data[::-1])[1]
    a.write(b"abc")
    assert b.read() == b"cba" and seen == [b"abc"]
    b.write(b"x" * 10)
    assert a.read(4) == b"xxxx" and a.pending() == 6
    b.close()
    with pytest.raises(LinkClosed, match="other end closed"):
        a.write(b"more")


def test_mem_pair_is_bounded() -> None:
    a, _ = mem_pair("small", limit=8)
    a.write(b"12345678")
    with pytest.raises(LinkClosed, match="stopped reading"):
        a.write(b"9")


def test_pty_is_raw_and_survives_the_host_reopening() -> None:
    with PtyEndpoint() as ep:
        for _ in range(2):
            port = serial.Serial(ep.path, timeout=1)
            payload = bytes(range(256))  # every byte value: no echo, no translation
            ep.write(payload)
            assert port.read(256) == payload
            port.write(b"\x00\x03\x11\x13\r\n")
            port.flush()
            got = b""
            while len(got) < 6:
                chunk = ep.read(64, timeout_s=1.0)
                assert chunk, "nothing arrived"
                got += chunk
            assert got == b"\x00\x03\x11\x13\r\n"
            port.close()
        assert ep.read(64, timeout_s=0.05) == b""  # no host: nothing, and no error


def test_tcp_endpoint_serves_one_host_at_a_time() -> None:
    with TcpEndpoint() as ep:
        ep.write(b"lost")  # nobody connected yet
        assert ep.discarded == 4
        first = socket.create_connection((ep.host, ep.port))
        assert ep.read(timeout_s=1.0) == b""  # accepts
        first.sendall(b"hi")
        assert ep.read(timeout_s=1.0) == b"hi"
        second = socket.create_connection((ep.host, ep.port))
        ep.read(timeout_s=1.0)
        ep.write(b"to-second")
        second.settimeout(2)
        assert second.recv(64) == b"to-second"
        assert ep.connections == 2
        first.close()
        second.close()


def test_open_link_by_url() -> None:
    with TcpEndpoint() as ep:
        link = open_link(ep.url)
        ep.read(timeout_s=0.5)
        link.write(b"ping")
        got = b""
        for _ in range(50):
            got += ep.read(timeout_s=0.05)
            if got == b"ping":
                break
        assert got == b"ping"
        link.close()
    with pytest.raises(LinkError, match="unknown link scheme 'ftp'"):
        open_link("ftp://x")
    with pytest.raises(LinkError, match="cannot open /dev/definitely-not-here"):
        open_link("/dev/definitely-not-here")
    with pytest.raises(LinkError, match="nothing listens on that name"):
        open_link("mem://x")


def test_mem_urls_reach_a_named_listener_and_unknown_ones_are_named() -> None:
    from suitlink.transport import LinkError, mem_registry, open_link

    devices = []
    mem_registry.listen("suit-a", devices.append)
    try:
        host = open_link("mem://suit-a")
        host.write(b"hello")
        assert devices[0].read() == b"hello"
        devices[0].write(b"back")
        assert host.read() == b"back"
        again = open_link("mem://suit-a")  # a new connection is a new pair
        assert len(devices) == 2 and again is not host
        with pytest.raises(LinkError, match=r"nothing listens on that name.*suit-a"):
            open_link("mem://suit-b")
        with pytest.raises(LinkError, match="unknown link scheme 'ftp'"):
            open_link("ftp://x")
    finally:
        mem_registry.unlisten("suit-a")
