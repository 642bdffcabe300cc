"""The robot's head on the monitor's map (issue 23): the head camera's field of view as a wedge from the robot and a
ray toward whoever it hears speaking, from the robot's status ``extra.head`` (a real monitor process, a real
router, chromium); absurd values in a hostile status are not drawn."""

from __future__ import annotations

import json
import time

import numpy as np

from common.messages import AgentStatus, ClockState, Detection, Measurement, Pose2D
from tests.monitor.conftest import SITE, BusWatcher, wait_until


def _status(extra: dict) -> AgentStatus:
    return AgentStatus(agent="robot", role="robot", t=time.time(), clock=ClockState(True, 0.0, 0.001),
                       extra=extra)


def test_head_field_of_view_and_speaker_are_drawn(page, mod_router):
    w = BusWatcher(mod_router, f"dps/{SITE}/__none__")
    try:
        time.sleep(0.4)
        head = {"pan_deg": 20.0, "heading_site_deg": 110.0, "hfov_deg": 50.0, "speaking_site_deg": [95.0]}

        def send(extra: dict) -> None:
            w.put(f"dps/{SITE}/meas/robot", Measurement(
                agent="robot", seq=int(time.time() * 10), t=time.time(), sensor=Pose2D(2.0, 3.0, np.radians(90.0)),
                detections=[Detection("position", np.array([2.0, 3.0]), np.eye(2) * 0.01)]))
            w.put(f"dps/{SITE}/status/robot", _status(extra))

        def drawn():
            v = page.evaluate("document.getElementById('map') && document.getElementById('map').dataset.head || ''")
            return json.loads(v) if v else None

        send({"head": head})
        wait_until(lambda: (send({"head": head}), drawn())[1] is not None, 10, "the head drawn on the map")
        got = drawn()
        assert got == {"heading_deg": 110.0, "hfov_deg": 50.0, "speaking_deg": [95.0]}, got
        # a hostile status: absurd numbers are not drawn (no head rather than a wrong one; NaN the codec refuses)
        for _ in range(3):
            send({"head": {"heading_site_deg": 1e308, "hfov_deg": -5.0, "speaking_site_deg": [1e9]}})
            time.sleep(0.3)
        wait_until(lambda: drawn() is None, 10, "the absurd head not drawn")
    finally:
        w.close()
