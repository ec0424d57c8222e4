"""The daemon's config file (TOML): every ``suitlink host`` flag, by the same name.

```toml
url = "/dev/ttyACM0"
rate = 240
mode = "raw"              # or "orientation"
udp = ["127.0.0.1:9750"]
vmc = ["127.0.0.1:39539"]
vmc_rest = "tpose"        # a VRM avatar
mxtp = []
udp_rate = 60
record = "take.bvh"
bvh_fps = 24
bvh_names = "mixamo"
capture = "take.slcap"
euler_csv = "take.csv"
poses = "take.npz"
calibration = "/srv/studio/suitlink-calibration.json"
control = "127.0.0.1:9751"
web = "127.0.0.1:8751"
status_every = 5
stats_json = "status.json"
duration = 600
height = 1.82             # the subject's height, metres
calibrate = "tpose"       # a guided calibration (3 s countdown) when the router streams
```

Flags on the command line win over the file. A key that does not exist, or a value of the
wrong type, is an error that names the key.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

__all__ = ["KEYS", "ConfigError", "load_config"]


class ConfigError(ValueError):
    """A config file that cannot be used; names the file and the key."""


#: key → (type, description)
KEYS: dict[str, tuple[type | tuple[type, ...], str]] = {
    "url": (str, "the router's link"),
    "rate": (int, "sample rate, Hz"),
    "mode": (str, "raw or orientation"),
    "udp": (list, "native UDP destinations"),
    "vmc": (list, "VMC destinations"),
    "vmc_rest": (str, "the VMC avatar's rest pose: npose, or tpose (VRM)"),
    "mxtp": (list, "MXTP destinations"),
    "udp_rate": ((int, float), "datagrams per second"),
    "record": (str, "BVH file"),
    "bvh_fps": ((int, float), "BVH frames per second (default: the sample rate)"),
    "bvh_names": (str, "BVH joint names: xsens, cmu, mixamo, unreal or humanik"),
    "capture": (str, "raw capture file"),
    "euler_csv": (str, "Euler CSV file"),
    "poses": (str, "pose take file (.npz)"),
    "calibration": (str, "calibration file, or \"none\""),
    "control": (str, "control socket HOST:PORT or unix:PATH"),
    "web": (str, "the live view's address, HOST:PORT (port 0: a free one)"),
    "record_dir": (str, "where recordings started by a command go"),
    "lsl": (str, "stream poses to Lab Streaming Layer for this actor (\"\": --actor's)"),
    "actor": (str, "who wears the suit"),
    "actor_id": (int, "the actor's number 0..255 in native and MXTP datagrams"),
    "status_every": ((int, float), "seconds between status lines"),
    "stats_json": (str, "final status file"),
    "duration": ((int, float), "seconds to run"),
    "height": ((int, float), "the subject's height, metres"),
    "calibrate": (str, "a guided calibration at start: npose or tpose"),
}


def load_config(path: Path) -> dict[str, Any]:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key not in KEYS:
            raise ConfigError(f"{path}: unknown key {key!r}; keys are {', '.join(KEYS)}")
        kind, what = KEYS[key]
        if isinstance(value, bool) or not isinstance(value, kind):
            kinds = (kind,) if isinstance(kind, type) else kind
            names = " or ".join(k.__name__ for k in kinds)
            raise ConfigError(f"{path}: {key} ({what}) must be {names}, got {value!r}")
        if isinstance(value, list) and not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{path}: {key} must be a list of \"HOST:PORT\" strings")
        if key == "mode" and value not in ("raw", "orientation"):
            raise ConfigError(f"{path}: mode must be \"raw\" or \"orientation\", got {value!r}")
        if key == "calibrate" and value not in ("npose", "tpose"):
            raise ConfigError(f"{path}: calibrate must be \"npose\" or \"tpose\", got {value!r}")
        if key == "vmc_rest" and value not in ("npose", "tpose"):
            raise ConfigError(f"{path}: vmc_rest must be \"npose\" or \"tpose\", got {value!r}")
        if key == "height" and not 0.5 <= float(value) <= 2.5:  # type: ignore[arg-type]
            raise ConfigError(f"{path}: height must be between 0.5 and 2.5 m, got {value!r}")
        out[key] = value
    return out
