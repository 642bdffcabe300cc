"""The fusion server process: ``dps fusion run --config FILE``.

Skeleton (STYLE.md): ``main(argv)`` -> load config -> ``with Node`` -> subscribe ``dps/<site>/meas/*``
-> one owner thread (this loop) for the tracker state -> clean exit on SIGINT/SIGTERM. Subscriber callbacks
only stamp the arrival time and enqueue. The owner drains the queue, ingests each measurement (exact
out-of-order handling), then publishes at once the tracks that changed and any deletions (low latency), and
every live track not already published within the last period at ``publish_rate_hz``; events go on the
events key. The status percentiles are computed every 0.25 s, not per message. The status message carries rates,
arrival-to-publication latency percentiles, rejected measurements by reason and the too-late count, and per
agent the measurement counts, lag and last arrival (``extra["agents"]``, :mod:`fusion_server.agent_health`).

Tracks age on the server's own clock (``node.clock.now()``), not only when measurements arrive: at each
publication tick the owner calls :meth:`Fuser.age`, so with every sensor silent a track is published
``coasting`` after ``coast_after_s + clock_grace_s`` and ``deleted`` (with ``track_lost``) after
``delete_after_s + clock_grace_s``; every published track carries ``attrs["age_s"]``. The node is ``ready``
once serving, ``degraded`` ("no measurements for 5 s") when measurements stopped, ready again when they resume.

Restarts (:mod:`fusion_server.snapshot`): at start a recent snapshot of the tracks and the out-of-order window is
restored (same ids; the next measurements continue those tracks), one is written every ``snapshot_period_s``
and on a clean stop, and track ids are never reused after a restart (an id high-water mark on disk).
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import queue
import sys
import threading
import time
from collections import Counter, deque

import numpy as np
from pydantic import Field

from common.config import ConfigError, load_config
from common.messages import Measurement
from common.bus import Keys
from common.node import Node, NodeConfig
from fusion_server.admission import Admission, AdmissionConfig, FairInbox
from fusion_server.agent_health import AgentHealth
from fusion_server.fuser import Fuser, IngestResult
from fusion_server.snapshot import Snapshots
from fusion_server.tracker_config import TrackerConfig

log = logging.getLogger("dps.fusion")


class FusionConfig(NodeConfig):
    """Fusion server settings (NodeConfig + tracker + publication). Every field has a default but agent_id."""

    tracker: TrackerConfig = Field(default_factory=TrackerConfig, description="tracker parameters")
    admission: AdmissionConfig = Field(
        default_factory=AdmissionConfig,
        description="per-agent bounds at the door: identity (agent field = key), detections per message, rate")
    publish_rate_hz: float = Field(10.0, ge=0, le=1000, description="periodic publication of all tracks, Hz (0 = off)")
    publish_on_change: bool = Field(True, description="publish a track right after the update that changed it")
    max_future_s: float = Field(
        1.0, gt=0, le=60,
        description="refuse measurements stamped farther than this ahead of the server's clock, s (counted per agent "
        "as 'future': a sender whose clock is ahead never moves the too-late horizon of the others)",
    )
    queue_max_per_agent: int = Field(
        2000, ge=1, description="max measurements of one agent waiting for the owner thread (drained round-robin)")
    max_batch: int = Field(1000, ge=1, description="max measurements ingested before publishing")
    latency_samples: int = Field(5000, ge=10, description="arrival-to-publication latencies kept for percentiles")
    gil_switch_interval_s: float = Field(
        0.0005, gt=0, le=0.1, description="Python thread switch interval (short = the owner thread waits less)"
    )
    clock_grace_s: float = Field(
        0.5, ge=0, le=10,
        description="server-clock aging: a track is published coasting / deleted this long after the tracker's "
        "coast_after_s / delete_after_s without update, s (allowance for capture -> arrival latency)",
    )
    silent_degraded_s: float = Field(
        5.0, gt=0, description="state 'degraded' (no measurements for this long) once measurements stop, s"
    )
    agent_lag_window_s: float = Field(10.0, gt=0, description="per-agent lag percentiles over this window, s")
    snapshot_dir: str | None = Field(
        None, description="snapshots and the track-id file (fusion_server/snapshot.py); None: $DPS_STATE_DIR/fusion, "
        "else $XDG_STATE_HOME/dps/fusion, else ~/.local/state/dps/fusion")
    snapshot_period_s: float = Field(
        1.0, ge=0, le=3600, description="write a snapshot of the tracks and the out-of-order window this often, s "
        "(0 = no snapshots, none restored; the id file is kept anyway)")
    snapshot_max_age_s: float = Field(
        30.0, gt=0, description="restore a snapshot at start only when it is at most this old, s")
    snapshot_max_window_items: int = Field(
        5000, ge=0, description="measurements of the window a snapshot holds at most (beyond: the current state "
        "alone; older late measurements are then too late after a restore)")
    snapshot_max_tracks: int = Field(
        1000, ge=1, description="tracks a snapshot holds at most (beyond: established first, most recent first)")
    snapshot_max_bytes: int = Field(
        64 * 1024 * 1024, ge=1024, description="a larger snapshot is neither written nor read, bytes")
    id_block: int = Field(
        100, ge=1, description="track ids reserved on disk per write of the id file (a restart skips at most this many)")


class FusionServer:
    """The owner of one :class:`Fuser` on a :class:`Node` (used by :func:`main`, testable in-process)."""

    def __init__(self, cfg: FusionConfig, node: Node):
        self.cfg = cfg
        self.node = node
        self.snapshots = Snapshots(
            cfg.snapshot_dir, site=cfg.site, agent_id=cfg.agent_id, period_s=cfg.snapshot_period_s,
            max_age_s=cfg.snapshot_max_age_s, max_window_items=cfg.snapshot_max_window_items,
            max_tracks=cfg.snapshot_max_tracks, max_bytes=cfg.snapshot_max_bytes, id_block=cfg.id_block)
        self.fuser = self.snapshots.load(  # restored when a recent snapshot is usable, ids above every earlier one
            Fuser(cfg.tracker, max_future_s=cfg.max_future_s, clock_grace_s=cfg.clock_grace_s), node.clock.now(),
            restore=cfg.snapshot_period_s > 0)
        self.health = AgentHealth(window_s=cfg.agent_lag_window_s)
        self.admission = Admission(cfg.admission)
        self.outcomes: Counter = Counter()  # what became of every measurement that reached on_measurement
        self._door = threading.Lock()  # (zenoh may run callbacks on several threads)
        self.inbox = FairInbox(per_agent_max=cfg.queue_max_per_agent)
        self.latencies_s: deque = deque(maxlen=cfg.latency_samples)
        self._reported: Counter = Counter()
        self._snapshot: dict = {}
        self._next_tick = time.monotonic()
        self._published: dict[int, float] = {}  # track id -> monotonic time of its last publication
        self._dropped: deque = deque(maxlen=10_000)  # (agent, t, arrival) of measurements the full inbox refused

    # -- subscriber side (zenoh threads): enqueue only -------------------------------------------------
    def on_measurement(self, msg: Measurement, key: str = "", arrival: tuple[float, float, float] | None = None) -> None:
        """A decoded measurement (from the Node's decoder thread): the door, then the owner's fair inbox.
        ``arrival``: (perf_counter, monotonic, clock) when its sample arrived, before it waited to be decoded."""
        if arrival is None:
            arrival = (time.perf_counter(), time.monotonic(), self.node.clock.now())
        with self._door:
            refused = self.admission.check(Keys.last_chunk(key) if key else msg.agent, msg, arrival[1])
        if refused is not None:
            self.node.reject(refused, f"measurement of '{msg.agent}' on '{key}' refused at the door: {refused}", key)
            with self._door:
                self.outcomes[refused] += 1
            return
        try:
            if not self.inbox.put(Keys.last_chunk(key) if key else str(msg.agent), (arrival, msg)):
                raise queue.Full
        except queue.Full:
            with self._door:
                self.outcomes["queue_full"] += 1
            self.node.reject("queue_full", "fusion inbox full, measurement dropped")
            self._dropped.append((msg.agent, msg.t, arrival))  # counted per agent by the owner thread

    # -- owner thread ----------------------------------------------------------------------------------
    def run(self) -> None:
        node = self.node
        node.status_extra = lambda: self._snapshot
        period = 1.0 / self.cfg.publish_rate_hz if self.cfg.publish_rate_hz > 0 else None
        last_snapshot = 0.0
        next_age = time.monotonic()
        self._snapshot = self.status_extra()
        node.set_state("ready")
        while not node.stop_event.is_set():
            timeout = 0.1 if period is None else max(0.0, min(0.1, self._next_tick - time.monotonic()))
            batch = self.inbox.get_batch(self.cfg.max_batch, timeout)  # round-robin over the agents
            if batch:
                self._process(batch)
            now_m = time.monotonic()
            tick = period is not None and now_m >= self._next_tick
            if tick or (period is None and now_m >= next_age):
                self._age(node.clock.now())  # the server clock: coasting / deleted without measurements
                next_age = now_m + 0.1
            if tick:
                # every live track at least once per period: those not published on change since
                stale = now_m - 0.9 * period
                pub = self._published
                due = [i for i in self.fuser.live_ids() if pub.get(i, -math.inf) <= stale]
                for tr in self.fuser.track_messages(due, now=node.clock.now()) if due else ():
                    node.publish(node.keys.tracks, tr)
                    pub[tr.id] = now_m
                self._next_tick = max(self._next_tick + period, now_m)
            if now_m - last_snapshot >= 0.25:
                self._snapshot = self.status_extra()
                last_snapshot = now_m
                self._update_state(now_m)
            if self.snapshots.due(now_m):
                self.snapshots.offer(self.fuser, node.clock.now(), now_m)
        self.snapshots.close(self.fuser, node.clock.now())  # a clean stop: the last state on disk

    def _age(self, now: float) -> None:
        """Publish the deletions (and track_lost events) of tracks the server clock aged out."""
        r = self.fuser.age(now)
        for tr in r.deleted:
            self.node.publish(self.node.keys.tracks, tr)
            self._published.pop(tr.id, None)
        for ev in r.events:
            self.node.publish(self.node.keys.events, ev)

    def _update_state(self, now_m: float) -> None:
        """ready while measurements arrive (or none ever did); degraded after ``silent_degraded_s`` without."""
        age = self.health.last_measurement_age_s(now_m)
        if age is not None and age > self.cfg.silent_degraded_s:
            self.node.set_state("degraded", f"no measurements for {self.cfg.silent_degraded_s:g} s")
        else:
            self.node.set_state("ready")

    def _process(self, batch: list) -> None:
        node, f = self.node, self.fuser
        changed: set[int] = set()
        deleted, events = [], []
        now = node.clock.now()
        try:
            r = f.ingest_many([msg for _, msg in batch], now=now)  # one rollback at most
        except Exception as e:  # a bug the Fuser did not contain: the batch is lost, the server is not
            node.count(f"fusion_error:{type(e).__name__}")
            log.exception("fusion could not ingest a batch of %d measurements", len(batch))
            r = IngestResult("rejected", reason="fusion_error", kinds=["rejected"] * len(batch))
        health = self.health
        with self._door:
            self.outcomes.update(r.kinds)
        for ((_, arr_m, arr_c), msg), kind in zip(batch, r.kinds):
            health.observe(getattr(msg, "agent", None), getattr(msg, "t", None), arr_m, arr_c, kind)
        while self._dropped:
            agent, t, (_, arr_m, arr_c) = self._dropped.popleft()
            health.observe(agent, t, arr_m, arr_c, "rejected")
        changed.update(r.changed)
        deleted += r.deleted
        events += r.events
        node.rates.tick("fusion:ingested", len(batch))
        for reason, n in f.rejected.items():  # mirror fusion-level rejections into the node's status
            for _ in range(n - self._reported[reason]):
                node.reject(reason, f"fusion rejected a measurement or detection: {reason}")
            self._reported[reason] = n
        if self.cfg.publish_on_change:
            gone = {t.id for t in deleted}
            todo = sorted(changed - gone)
            if todo:
                now_m = time.monotonic()
                for tr in f.track_messages(todo, now=now):
                    node.publish(node.keys.tracks, tr)
                    self._published[tr.id] = now_m
        for tr in deleted:
            node.publish(node.keys.tracks, tr)
            self._published.pop(tr.id, None)
        for ev in events:
            node.publish(node.keys.events, ev)
        t_pub = time.perf_counter()
        self.latencies_s.extend(t_pub - t_arr for (t_arr, _, _), _ in batch)

    def status_extra(self) -> dict:
        now_m = time.monotonic()
        lat = np.array(self.latencies_s) if self.latencies_s else None
        c = self.fuser.counters()
        with self._door:
            outcomes, admission = dict(self.outcomes), self.admission.summary()
        return {
            "live_tracks": c["live_tracks"],
            "too_late": c["too_late"],
            "late": c["late"],
            "in_order": c["in_order"],
            "rollbacks": c["rollbacks"],
            "replayed_scans": c["replayed"],
            "accepted": c["accepted"],
            "fusion_rejected": dict(self.fuser.rejected),
            "queue_depth": self.inbox.qsize(),
            "latency_ms": {} if lat is None else dict(
                zip(("p50", "p90", "p99", "max"), (float(v) * 1e3 for v in np.percentile(lat, [50, 90, 99, 100]))),
                n=len(lat),
            ),
            "tracker_t": self.fuser.t if np.isfinite(self.fuser.t) else None,
            "agents": self.health.summary(now_m),
            "admission": admission,
            "outcomes": outcomes,  # per measurement received: in_order, late, too_late, future, door refusals, ...
            "last_measurement_age_s": self.health.last_measurement_age_s(now_m),
            "snapshot": {**self.snapshots.status, "counters": dict(self.snapshots.counters)},
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dps fusion run", description="Run the DPS fusion server.")
    p.add_argument("--config", required=True, help="FusionConfig file (YAML/JSON/TOML)")
    args = p.parse_args(argv)
    try:
        cfg = load_config(args.config, FusionConfig)
    except ConfigError as e:
        print(f"dps fusion run: {e}", file=sys.stderr)
        return 2
    sys.setswitchinterval(cfg.gil_switch_interval_s)
    with Node(cfg, role="fusion") as node:
        server = FusionServer(cfg, node)
        # raw payloads queue per key and are decoded round-robin: one sender's junk cannot delay the others'
        node.subscribe(node.keys.measurements_all, server.on_measurement, Measurement, with_key=True,
                       with_arrival=True, fair_per_key=cfg.queue_max_per_agent)
        gc.collect()
        gc.freeze()  # start-up objects (modules, bus, config) leave the collector's generations: shorter pauses
        log.info("fusion server '%s' tracking site '%s'", cfg.agent_id, cfg.site)
        try:
            server.run()
        except Exception as e:  # a bug: say so on the bus (state failed, with the reason) before exiting
            node.set_state("failed", f"fusion server crashed: {type(e).__name__}: {e}")
            raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
