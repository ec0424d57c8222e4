"""The live view in a real browser: headless Chromium (Debian's chromium and chromium-driver,
driven by selenium) loads the page `suitlink demo` serves and must show the suit: poses arrive
and move the skeleton, a sensor dropout injected in the emulator turns that sensor red within a
second, the calibration button reaches the daemon, the console stays clean, and the canvas is
not blank (a screenshot is saved).

Skipped, saying why, where Chromium, its driver or selenium is missing (`.ci/run` installs
them)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest

from support.browser import browser, missing

# with the QEMU tests, one at a time: Chromium beside two daemons starves a QEMU of CPU
pytestmark = [pytest.mark.realtime, pytest.mark.xdist_group("qemu-and-browser")]

MISSING = missing()
needs_browser = pytest.mark.skipif(
    bool(MISSING), reason=f"headless Chromium, chromedriver and selenium are needed, missing: "
    f"{', '.join(MISSING)} (Debian: apt-get install chromium chromium-driver; pip install "
    "selenium); .ci/run installs them")

SCREENSHOT = Path(tempfile.gettempdir()) / "suitlink-liveview.png"
DROPPED = 6  # RIGHT_HAND's slot


def _demo(cwd: Path, *args: str) -> tuple[subprocess.Popen[str], str, Path | None]:
    """`suitlink demo ARGS`, its live view's address and (with --suits) its daemons' folder."""
    demo = subprocess.Popen([sys.executable, "-m", "suitlink", "demo", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
    assert demo.stdout is not None
    url = folder = None
    for _ in range(5):
        line = demo.stdout.readline()
        if (m := re.search(r"logs in (\S+)\)", line)):
            folder = Path(m.group(1))
        if line.startswith("live view: "):
            url = line.split(": ", 1)[1].strip()
            break
    assert url is not None and "#token=" in url
    return demo, url, folder


def _console_clean(driver: Any) -> None:
    errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert errors == [], errors


def _stop(driver: Any, demo: subprocess.Popen[str]) -> tuple[dict[str, Any], str]:
    """Close the browser, stop the demo; its final JSON line and what it said on stderr."""
    driver.quit()
    demo.send_signal(signal.SIGTERM)
    out, err = demo.communicate(timeout=60)
    return json.loads(out.strip().splitlines()[-1]), err


def _waiter(js: Any) -> Any:
    def wait_for(cond: str, timeout: float) -> object:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            value = js(f"return {cond};")
            if value:
                return value
            time.sleep(0.1)
        raise AssertionError(f"the page never had {cond}")
    return wait_for


@needs_browser
def test_the_page_shows_the_suit_live_in_a_real_browser(tmp_path) -> None:  # type: ignore[no-untyped-def]
    demo, url, _ = _demo(tmp_path, "--duration", "40", "--motion", "npose:4,walk:40",
                         "--faults", f"dropout={DROPPED}:7-9")
    driver = browser(console=True)
    try:
        driver.get(url)
        js = driver.execute_script
        wait_for = _waiter(js)

        wait_for("window.suitlink && window.suitlink.state.poses > 10", 20)
        # drawn at the next animation frame, which a loaded machine may hold back a while
        first = wait_for("window.suitlink.view.jointsSeen", 10)
        time.sleep(1.0)
        later = js("return window.suitlink.view.jointsSeen")
        assert first is not None and later is not None and len(later) == 23
        assert first != later  # the skeleton moves: poses keep arriving and are drawn
        assert js("return window.suitlink.state.status.state") == "streaming"
        # the demo runs the emulator: its ground truth is drawn as a ghost beside the skeleton
        ghost = wait_for("window.suitlink.view.ghostSeen", 15)
        assert isinstance(ghost, list) and len(ghost) == 23
        assert driver.find_element("id", "ghost-control").is_displayed()

        # the dropout: red within a second of the first pose without the sensor, then back
        wait_for(f"window.suitlink.seen.redAtMs[{DROPPED}]", 15)
        missing = js(f"return window.suitlink.seen.missingSinceWallMs[{DROPPED}]")
        red = js(f"return window.suitlink.seen.redAtMs[{DROPPED}]")
        assert 0 <= red - missing < 1000, (missing, red)
        # the row as drawn, read in the same script as whether the page has turned it back yet
        # (a loaded machine may reach this line after the sensor returned): bad until then
        level, back = js(f"""const tr = document.querySelectorAll('#sensors tbody tr')[{DROPPED}];
            return [tr.dataset.level, window.suitlink.seen.backAtMs[{DROPPED}] != null];""")
        assert (level != "bad") if back else (level == "bad"), (level, back)
        back_ms = wait_for(f"window.suitlink.seen.backAtMs[{DROPPED}]", 10)
        assert back_ms >= red, (red, back_ms)

        # the calibration button reaches the daemon, which answers
        driver.find_element("css selector", 'button[data-command="calibrate npose 3"]').click()
        wait_for("window.suitlink.state.lastReply", 15)
        reply = js("return window.suitlink.state.lastReply")
        assert reply["ok"] and reply["command"] == "calibrate npose 3", reply
        text = driver.find_element("id", "reply").text
        assert text.startswith("calibrate npose 3:") and "refused" not in text

        # a recording started and stopped from the page: the daemon names the file, writes it
        def click_and_reply(command: str) -> str:
            before = js("return window.suitlink.state.lastReply")
            driver.find_element("css selector", f'button[data-command="{command}"]').click()
            end = time.monotonic() + 15  # a bound on waiting, not a verdict on time
            while time.monotonic() < end:
                r = js("return window.suitlink.state.lastReply")
                if r != before and r.get("command") == command:
                    return str(r["reply"]["ok"]) if r["ok"] else f"refused: {r}"
                time.sleep(0.1)
            raise AssertionError(f"no reply to {command}")
        assert click_and_reply("record start bvh").startswith("recording bvh to ")
        wait_for("window.suitlink.state.status.recordings.bvh", 15)
        assert "bvh → " in driver.find_element("id", "recordings").text
        time.sleep(1.0)
        assert click_and_reply("record stop all").startswith("BVH: ")
        (bvh,) = tmp_path.glob("take-*.bvh")
        assert bvh.read_text().startswith("HIERARCHY")

        # the canvas shows something (not one colour), and a screenshot is kept
        colours = js("""
            const c = document.getElementById('view');
            const t = document.createElement('canvas');
            t.width = 200; t.height = 150;
            const g = t.getContext('2d');
            g.drawImage(c, 0, 0, 200, 150);
            const d = g.getImageData(0, 0, 200, 150).data;
            const seen = new Set();
            for (let i = 0; i < d.length; i += 4) seen.add((d[i] << 16) | (d[i+1] << 8) | d[i+2]);
            return seen.size;""")
        assert colours > 20, f"the canvas has {colours} colours: blank"
        assert js("return window.suitlink.view.frames") > 30
        driver.save_screenshot(str(SCREENSHOT))
        assert SCREENSHOT.stat().st_size > 10_000
        _console_clean(driver)
    finally:
        final, err = _stop(driver, demo)
    assert final["daemon"]["web"]["refused_http"] == 0, err


FLOOR_SCREENSHOT = Path(tempfile.gettempdir()) / "suitlink-floor.png"


@needs_browser
def test_the_studio_floor_shows_every_actor_in_a_real_browser(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`demo --suits 2`: two emulated suits, a daemon process each, the floor relaying both. The
    page draws both actors, 1.5 m apart as the floor places them; the panels and buttons follow
    the selected actor, and a request reaches that actor's daemon only."""
    demo, url, folder = _demo(tmp_path, "--suits", "2", "--duration", "40", "--motion",
                              "npose:3,walk:40")
    assert folder is not None
    driver = browser(console=True)
    try:
        driver.get(url)
        js = driver.execute_script
        wait_for = _waiter(js)

        poses = "[...window.suitlink.floor.states.values()].map((s) => s.poses)"
        wait_for(f"window.suitlink && {poses}.length === 2 && {poses}.every((n) => n > 10)", 30)
        assert js("return window.suitlink.floor.actors.map((a) => a.name)") == \
            ["actor1", "actor2"]
        assert js("return document.getElementById('actors').hidden") is False
        names = js("return [...document.querySelectorAll('#actors button')]"
                   ".map((b) => b.dataset.actor)")
        assert names == ["actor1", "actor2"]
        # both drawn, the second 1.5 m east of the first (the same walk, each its own filter)
        figures = "window.suitlink.view.figures"
        wait_for(f"{figures}.size === 2 && [...{figures}.values()].every((f) => f.jointsSeen)",
                 10)
        p1, p2 = js(f"return ['actor1', 'actor2'].map((n) => {figures}.get(n).jointsSeen[0])")
        assert abs((p2[0] - p1[0]) - 1.5) < 0.5, (p1, p2)
        assert js("return window.suitlink.state.status.actor") == "actor1"

        # select the second actor: the panels are its, its button's request reaches its daemon
        driver.find_element("css selector", '#actors button[data-actor="actor2"]').click()
        wait_for("window.suitlink.floor.selected === 'actor2'", 15)
        assert js("return window.suitlink.state.status.actor") == "actor2"
        assert driver.find_element("id", "link").text.startswith("actor2: ")
        driver.find_element("css selector", 'button[data-command="record start bvh"]').click()
        reply = wait_for("window.suitlink.state.lastReply", 10)
        assert isinstance(reply, dict) and reply["ok"] and reply["actor"] == "actor2", reply
        wait_for("window.suitlink.state.status.recordings.bvh", 15)
        first = js("return window.suitlink.floor.states.get('actor1').status.recordings")
        assert not first.get("bvh"), first  # the other actor's daemon was not asked
        time.sleep(0.5)
        assert js("return window.suitlink.view.followed.name") == "actor2"
        driver.save_screenshot(str(FLOOR_SCREENSHOT))
        _console_clean(driver)
    finally:
        final, err = _stop(driver, demo)
    assert set(final["suits"]) == {"actor1", "actor2"}, err
    # each daemon's own page, on loopback for the floor, in the studio's status
    assert all(e["live_view"].startswith("127.0.0.1:") for e in final["suits"].values())
    # the daemon closed its recording when the demo stopped it: a BVH named for its actor
    (bvh,) = (folder / "actor2").glob("take-actor2-*.bvh")
    assert bvh.read_text().startswith("HIERARCHY")
    assert list((folder / "actor1").glob("*.bvh")) == []
