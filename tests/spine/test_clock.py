"""A real chronyd on loopback: an agent with a deliberately offset local clock measures the offset and stamps
its messages corrected; with the server stopped it keeps publishing and reports itself unsynchronised."""

from __future__ import annotations

import time

from common.messages import AgentStatus, Measurement
from tests.conftest import stop
from tests.spine._bus import Collector, bus_session, start_probe, write_config

OFFSET_S = 0.250  # the agent's local clock runs 250 ms ahead of true time
TOLERANCE_S = 0.005  # issue 2: within 5 ms


def test_offset_measured_within_5ms_and_stamps_corrected_then_unsynchronised(router, chrony, tmp_path):
    cfg = write_config(
        tmp_path / "a.yaml", "skewed", router.bus(),
        clock={"servers": [chrony.server], "interval_s": 0.5, "retry_s": 0.5, "timeout_s": 0.3},
        status_period_s=0.2,
    )
    with bus_session(router) as s:
        status = Collector(s, "dps/test/status/skewed")
        meas = Collector(s, "dps/test/meas/skewed")
        proc = start_probe(cfg, "publish", "--period-s", "0.05", "--clock-offset-s", str(OFFSET_S))
        try:
            _, st = status.wait_for(lambda m: isinstance(m, AgentStatus) and m.clock.synced, timeout_s=20)
            # NTP convention: true = local + offset, and local = true + 0.25 s.
            assert abs(st.clock.offset_s - (-OFFSET_S)) < TOLERANCE_S, st.clock
            assert st.clock.server == chrony.server
            time.sleep(0.5)
            recent = [(t_arr, m) for t_arr, m in meas.items[-10:] if isinstance(m, Measurement)]
            assert len(recent) >= 5
            for t_arrival, m in recent:
                # stamped with corrected time: before its arrival on our (true) clock, and nearer to it than
                # to the agent's local clock (an uncorrected stamp would be 250 ms in our future). The
                # bound allows for delivery delay on a loaded CI machine (103 ms seen once): the exact
                # check of the correction is the next line, against the agent's own local clock.
                assert 0.0 <= t_arrival - m.t < OFFSET_S / 2, t_arrival - m.t
                assert abs((m.attrs["local_t"] - m.t) - OFFSET_S) < TOLERANCE_S

            stop(chrony.proc)
            t_stop = time.time()
            _, st2 = status.wait_for(lambda m: isinstance(m, AgentStatus) and not m.clock.synced and m.t > t_stop,
                                     timeout_s=15)
            assert st2.clock.error, "an unsynchronised clock says why"
            n_before = len(meas.items)
            time.sleep(1.0)
            assert len(meas.items) >= n_before + 10, "the agent stopped publishing without its NTP server"
            assert proc.poll() is None
        finally:
            stop(proc)
