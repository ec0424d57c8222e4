"""The filter's conformance vectors on a router (the host-built logic or the QEMU target)."""

from __future__ import annotations

from typing import Any

import numpy as np

from suitlink.protocol.catalogue import SetMagCalibration

#: one count of the default ±4900 µT range, exact in f32
MAG_COUNT_UT = 4900 / 32768


def calibrated_magnetometers(scenario: dict[str, Any], first_slot: int = 0
                             ) -> tuple[list[SetMagCalibration], np.ndarray]:
    """A scenario's calibrated magnetometers, as a host makes a router hold them: the router
    marks one calibrated when the host stores its calibration; one count of hard iron, added to
    the scenario's counts (the (sensors, 3) shift returned), leaves the samples its filter fuses
    as they were. The stores address slots from ``first_slot``."""
    shift = np.zeros((scenario["sensors"], 3), np.int16)
    stores = []
    for i, cal in enumerate(scenario.get("mag_calibrated", [])):
        if cal:
            stores.append(SetMagCalibration(first_slot + i, (MAG_COUNT_UT, 0.0, 0.0),
                                            (1, 0, 0, 0, 1, 0, 0, 0, 1)))
            shift[i, 0] = 1
    return stores, shift
