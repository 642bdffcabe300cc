"""A localization fix -> the ``common.messages.Measurement`` the agent publishes (one Detection).

Shared by the agent process (main.py), ``dps acoustic locate`` (cli.py) and the offline path (offline.py),
so that all three publish the same messages."""

from __future__ import annotations

import numpy as np

from agents.acoustic.array import ArrayConfig
from common.messages import Detection, Measurement, Pose2D


def fix_to_measurement(fix, array: ArrayConfig, agent: str, seq: int, t_offset: float = 0.0) -> Measurement:
    """A localization Fix (agents/acoustic/localization/localize.py) -> a Measurement with one Detection.

    ``z``/``R`` of the fix (bearing rad in the sensor frame, or position m in the site frame) become the
    detection; the sensor pose is the array's (site frame, m, rad); ``t`` is the fix time plus ``t_offset``
    (s). The neural network's raw delays (``attrs["nn_delays"]``) stay in the agent."""
    attrs = {k: v for k, v in fix.attrs.items() if k != "nn_delays"}
    det = Detection(kind=fix.kind, z=np.asarray(fix.z, dtype=np.float64), R=np.asarray(fix.R, dtype=np.float64),
                    attrs=attrs)
    return Measurement(agent=agent, seq=seq, t=float(fix.t + t_offset),
                       sensor=Pose2D(array.x_m, array.y_m, array.heading_rad), detections=[det],
                       attrs={"array": array.array_id, "source": "acoustic"})
