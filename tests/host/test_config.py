"""The TOML config file, flags over the file, clear errors, and SIGHUP reloading the outputs."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from suitlink.host.config import ConfigError, load_config


def test_every_key_is_read(tmp_path: Path) -> None:
    f = tmp_path / "suit.toml"
    f.write_text('url = "socket://127.0.0.1:1"\nrate = 240\nmode = "orientation"\n'
                 'udp = ["127.0.0.1:9750"]\nudp_rate = 30.5\nstatus_every = 0\n')
    cfg = load_config(f)
    assert cfg == {"url": "socket://127.0.0.1:1", "rate": 240, "mode": "orientation",
                   "udp": ["127.0.0.1:9750"], "udp_rate": 30.5, "status_every": 0}


@pytest.mark.parametrize(("text", "message"), [
    ("rat = 100\n", "unknown key 'rat'"),
    ("rate = \"fast\"\n", "rate (sample rate, Hz) must be int"),
    ("udp = [9750]\n", "list of \"HOST:PORT\" strings"),
    ("mode = \"both\"\n", "mode must be \"raw\" or \"orientation\""),
    ("rate = \n", "not valid TOML"),
    ("height = 17.5\n", "height must be between 0.5 and 2.5 m"),
])
def test_bad_configs_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_config(f)


def test_the_command_line_refuses_a_bad_config(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("udp_rate = true\n")
    r = subprocess.run([sys.executable, "-m", "suitlink", "host", "/dev/null", "--config", str(f)],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "udp_rate" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "suitlink", "host"], capture_output=True,
                       text=True, timeout=60, check=False)
    assert r.returncode == 2 and "no router link" in r.stderr


@pytest.mark.realtime
def test_sighup_moves_the_outputs_and_flags_win(tmp_path: Path) -> None:
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for s in (a, b):
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.05)
    emu = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--pty"],
                           stdout=subprocess.PIPE, text=True)
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    cfg = tmp_path / "suit.toml"
    cfg.write_text(f'url = "{path}"\nudp = ["127.0.0.1:{a.getsockname()[1]}"]\n'
                   'status_every = 0\nrate = 60\n')
    host = subprocess.Popen([sys.executable, "-m", "suitlink", "host", "--config", str(cfg),
                             "--rate", "100", "--duration", "20"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)

    def count(s: socket.socket, seconds: float, enough: int | None = None) -> int:
        """Datagrams received within ``seconds`` (returns early once ``enough`` came)."""
        n, end = 0, time.monotonic() + seconds
        while time.monotonic() < end and (enough is None or n < enough):
            try:
                s.recv(2048)
                n += 1
            except TimeoutError:
                continue
        return n

    try:
        assert count(a, 15.0, enough=61) > 60
        cfg.write_text(f'url = "{path}"\nudp = ["127.0.0.1:{b.getsockname()[1]}"]\n'
                       'status_every = 0\n')
        host.send_signal(signal.SIGHUP)
        assert count(b, 10.0, enough=61) > 60  # the new destination gets the stream
        a.setblocking(False)
        while True:  # what reached the old one before the reload
            try:
                a.recv(2048)
            except BlockingIOError:
                break
        a.settimeout(0.05)
        assert count(a, 0.5) == 0  # and the old one no longer does
        host.send_signal(signal.SIGTERM)
        out, err = host.communicate(timeout=30)
    finally:
        if host.poll() is None:
            host.kill()
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
    assert host.returncode == 0, err
    status = json.loads(out.strip().splitlines()[-1])
    assert status["connects"] == 1  # the link and the session went on through the reload
    assert status["rate_hz"] == 100  # --rate won over the file's 60
    assert "outputs reloaded" in err
    a.close()
    b.close()
