"""The one skeleton of every DPS executable.

::

    def main(argv=None) -> int:
        cfg = load_config(path, MyConfig)                  # MyConfig(NodeConfig)
        with Node(cfg, role="vision") as node:             # session, liveliness, clock, status, signals
            node.subscribe(node.keys.tracks, on_track, Track)
            while not node.stop_event.is_set():
                node.publish(node.keys.measurement(cfg.agent_id), msg)
        return 0

A :class:`Node` opens the Zenoh session, declares the process's liveliness token (others see it join and
leave), starts the NTP clock, publishes an :class:`~common.messages.AgentStatus` every ``status_period_s``
(and at once when :meth:`Node.set_state` changes the lifecycle state: ``starting`` until the agent calls
``set_state("ready")``),
turns SIGINT/SIGTERM into ``stop_event``, and decodes every subscribed payload through the validating codec:
a bad payload is counted by reason, logged once per reason per interval, and never reaches the callback
nor stops the subscriber.

Outages (issue 22): a Node starts before its router or outlives it. A client waits (Zenoh retrying, said once
in the log) before ``__enter__`` returns; a peer returns at once. A :class:`~common.bus.LinkWatch` follows the
link; while no subscriber can receive this process's measurements (no router or peer, or the subscribers of
the key are gone: Zenoh's matching status) they are kept in the :class:`~common.outbox.Outbox` (images and audio
newest-only) and sent, oldest first, when they can be delivered again, as far as they are still inside the
fusion server's window (``outbox.window_s``); the rest are counted. The status carries ``extra["link"]``
(:meth:`LinkWatch.state`) and ``extra["outbox"]`` (:meth:`Outbox.summary`).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

from common import codec, logs
from common.bus import BusConfig, Keys, LinkWatch, Stopped, check_name, open_session
from common.clock import ClockConfig, NtpClock
from common.fair_queue import FairQueue
from common.messages import AGENT_STATES, AgentStatus, AudioChunk, Event, Image, Measurement, RobotCommand, RobotReply
from common.outbox import LATEST, MEASUREMENT, Outbox, OutboxConfig

log = logging.getLogger("dps")

#: messages Zenoh must never drop under congestion (rare, and each one matters): published with BLOCK
_NEVER_DROPPED = (RobotCommand, RobotReply, Event)


class NodeConfig(BaseModel):
    """Settings every DPS process shares. Role-specific configs subclass it."""

    model_config = ConfigDict(extra="forbid")

    agent_id: str = Field(..., description="unique id of this process on the site (key chunk)")
    site: str = Field("default", description="site namespace: every key is dps/<site>/...")
    bus: BusConfig = Field(default_factory=BusConfig)
    clock: ClockConfig = Field(default_factory=ClockConfig)
    status_period_s: float = Field(
        0.5, gt=0.01, le=3600,
        description="period of the status message, s (the monitor shows a process offline after 2 s without one)")
    max_time_skew_s: float = Field(120.0, gt=0, description="refuse messages whose t is farther than this from now")
    max_payload_bytes: int = Field(4 * 1024 * 1024, gt=0, description="refuse larger payloads before decoding")
    log_interval_s: float = Field(10.0, gt=0, description="a rejection reason is logged at most once per interval")
    log_level: str = Field("INFO", description="Python logging level")
    outbox: OutboxConfig = Field(
        default_factory=OutboxConfig,
        description="measurements kept while the link is down, sent when it returns (window_s: the fusion server's)")

    @field_validator("agent_id", "site")
    @classmethod
    def _name(cls, v: str) -> str:
        return check_name(v, "id")


class _OncePerInterval:
    """Log a message at most once per key per interval (rejections arrive in floods)."""

    def __init__(self, interval_s: float):
        self.interval_s = interval_s
        self._last: dict[str, float] = {}

    def __call__(self, key: str, msg: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e18) >= self.interval_s:
            self._last[key] = now
            log.warning(msg, *args)


class RateMeter:
    """Counts events per stream and reports rates over the last status period."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self._t0 = time.monotonic()
        self._rates: dict[str, float] = {}

    def tick(self, stream: str, n: int = 1) -> None:
        with self._lock:
            self._counts[stream] += n

    def roll(self) -> dict[str, float]:
        with self._lock:
            now = time.monotonic()
            dt = max(now - self._t0, 1e-6)
            self._rates = {k: v / dt for k, v in self._counts.items()}
            self._counts.clear()
            self._t0 = now
            return dict(self._rates)


class LatencyMeter:
    """Capture-to-publication latencies of the last ``window_s`` seconds, as p50/p95 in milliseconds."""

    def __init__(self, window_s: float = 10.0, max_samples: int = 2000) -> None:
        self.window_s = window_s
        self._lock = threading.Lock()
        self._samples: deque[tuple[float, float]] = deque(maxlen=max_samples)  # (monotonic s, latency s)

    def observe(self, latency_s: float) -> None:
        if math.isfinite(latency_s):
            with self._lock:
                self._samples.append((time.monotonic(), float(latency_s)))

    def summary(self) -> dict[str, float] | None:
        """``{"p50": ms, "p95": ms, "max": ms, "n": count}`` over the window, or None without samples."""
        horizon = time.monotonic() - self.window_s
        with self._lock:
            while self._samples and self._samples[0][0] < horizon:
                self._samples.popleft()
            vals = sorted(v for _, v in self._samples)
        if not vals:
            return None
        q = lambda f: vals[min(len(vals) - 1, int(f * len(vals)))] * 1e3  # noqa: E731 (nearest rank)
        return {"p50": q(0.50), "p95": q(0.95), "max": vals[-1] * 1e3, "n": len(vals)}


class Node:
    """A running DPS process on the bus (see the module docstring for the skeleton)."""

    def __init__(
        self,
        cfg: NodeConfig,
        role: str,
        local_time: Callable[[], float] = time.time,
        install_signals: bool = True,
    ):
        self.cfg = cfg
        self.role = role
        self.keys = Keys(cfg.site)
        self.clock = NtpClock(cfg.clock, local_time=local_time)
        self.limits = codec.Limits(max_payload_bytes=cfg.max_payload_bytes, max_time_skew_s=cfg.max_time_skew_s)
        self.stop_event = threading.Event()
        self.rates = RateMeter()
        self.counters: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.status_extra: Callable[[], dict[str, Any]] | None = None
        self.latency = LatencyMeter()  # capture -> publication of this agent's measurements
        self.state = "starting"
        self.reason = "starting up"
        self._install_signals = install_signals
        self._log_once = _OncePerInterval(cfg.log_interval_s)
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list[Any] = []
        self.session: zenoh.Session | None = None
        self._status_thread: threading.Thread | None = None
        self.link: LinkWatch | None = None
        #: (the tail covers how long a dead link can go unnoticed: Zenoh checks the lease once per lease, so up
        #: to twice the lease, plus two polls)
        self.outbox = Outbox(cfg.outbox, tail_s=2 * cfg.bus.lease_s + 2 * self.LINK_POLL_S)
        self._out_lock = threading.RLock()  # publication order: the outbox's flush before any newer message
        self._deliverable = True  # a subscriber can receive our measurements (else they go to the outbox)
        self._meas_keys: set[str] = set()
        self._matched_once: set[str] = set()  # measurement keys a subscriber was seen for
        self._outbox_thread: threading.Thread | None = None

    #: how often the link and the subscribers' presence are checked, s
    LINK_POLL_S = 0.1

    # -- lifecycle ---------------------------------------------------------------------------------------
    def __enter__(self) -> Node:
        logs.configure(self.cfg.log_level, process=self.role, agent=self.cfg.agent_id)  # text or JSON lines
        if self._install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):  # (before the wait for the router: a stop ends it)
                signal.signal(sig, lambda *_: self.stop_event.set())
        if self.cfg.bus.tls is not None and self.cfg.bus.mode != "router":
            from common.pki import name_mismatch

            why = name_mismatch(self.cfg.bus.tls.cert, self.cfg.agent_id)
            if why is not None:  # said at start, in words, instead of a process whose every message is refused
                log.error("%s '%s' cannot start: %s", self.role, self.cfg.agent_id, why)
                raise SystemExit(2)
        try:
            self.session = open_session(self.cfg.bus, wait=True, stop=self.stop_event)
        except Stopped as e:
            log.info("%s '%s': %s", self.role, self.cfg.agent_id, e)
            raise SystemExit(0) from None
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.cfg.agent_id))
        self.clock.start()
        if self.cfg.bus.mode != "router":
            self.link = LinkWatch(self.session, self.cfg.bus, poll_s=self.LINK_POLL_S).start()
            self._outbox_thread = threading.Thread(target=self._outbox_loop, name="outbox", daemon=True)
            self._outbox_thread.start()
        self._publish_status()  # others see "starting" at once
        self._status_thread = threading.Thread(target=self._status_loop, name="status", daemon=True)
        self._status_thread.start()
        log.info("%s '%s' on site '%s' joined the bus (%s)", self.role, self.cfg.agent_id, self.cfg.site, self.cfg.bus.mode)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop_event.set()
        if self._status_thread is not None:
            self._status_thread.join(timeout=2)
        if self._outbox_thread is not None:
            self._outbox_thread.join(timeout=2)
            try:
                self.check_outbox()  # what is kept goes out now if it can (a short-lived process)
            except Exception as e:
                log.warning("outbox: last check failed: %r", e)
        if self.link is not None:
            self.link.stop()
        self.clock.stop()
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        try:
            self._token.undeclare()
        except zenoh.ZError:
            pass
        if self.session is not None:
            self.session.close()
        log.info("%s '%s' left the bus", self.role, self.cfg.agent_id)

    def set_state(self, state: str, reason: str = "") -> None:
        """Set the lifecycle state (``starting``/``ready``/``degraded``/``failed``, with a reason in words);
        a change is logged and published at once."""
        if state not in AGENT_STATES:
            raise ValueError(f"state '{state}' not in {AGENT_STATES}")
        with self._lock:
            changed = (state, reason) != (self.state, self.reason)
            self.state, self.reason = state, reason
        if changed:
            level = logging.WARNING if state in ("degraded", "failed") else logging.INFO
            log.log(level, "%s '%s' is %s%s", self.role, self.cfg.agent_id, state, f": {reason}" if reason else "")
            if self.session is not None:
                self._publish_status()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until stopped (or ``timeout_s``); True when stopping."""
        return self.stop_event.wait(timeout_s)

    # -- publishing --------------------------------------------------------------------------------------
    def publish(self, key: str, msg: Any) -> None:
        """Encode and publish a message on ``key`` (a measurement, image or audio chunk that nobody can receive
        now goes to the outbox, see the module docstring)."""
        assert self.session is not None, "publish() outside 'with Node(...)'"
        payload = codec.encode(msg)
        kind = MEASUREMENT if isinstance(msg, Measurement) else LATEST if isinstance(msg, (Image, AudioChunk)) else None
        with self._out_lock:
            if kind == MEASUREMENT and key not in self._meas_keys:
                self._publisher(key)
                self._meas_keys.add(key)
            if kind is not None and not self._deliverable:
                self.outbox.hold(kind, key, float(msg.t), payload, time.monotonic())
                self.rates.tick(f"held:{type(msg).TYPE}")
                return
            self._publisher(key, blocking=isinstance(msg, _NEVER_DROPPED)).put(payload)
            if kind == MEASUREMENT:
                self.outbox.sent(key, float(msg.t), payload, time.monotonic())
        self.rates.tick(f"pub:{type(msg).TYPE}")

    def _publisher(self, key: str, blocking: bool = False) -> zenoh.Publisher:
        """The publisher of ``key``; ``blocking``: a message Zenoh must not drop when its queue is full under load
        (robot commands and replies, events: rare and each one matters), sent ahead of the data streams."""
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None:
                    pub = self.session.declare_publisher(key, **(
                        {"congestion_control": zenoh.CongestionControl.BLOCK,
                         "priority": zenoh.Priority.INTERACTIVE_HIGH} if blocking else {}))
                    self._publishers[key] = pub
                    self._declared.append(pub)
        return pub

    # -- outages -----------------------------------------------------------------------------------------
    def _can_deliver(self) -> tuple[bool, str]:
        """Whether our measurements reach someone now, and if not why (in words)."""
        link = self.link
        if link is not None and link.up is False:  # (None: a peer's first link, still within its grace)
            return False, "no link to the bus"
        matching = {k: self._publishers[k].matching_status.matching for k in list(self._meas_keys)}
        self._matched_once.update(k for k, m in matching.items() if m)
        if matching and not any(matching.values()):
            # a subscriber that was there and left (a router restart: we may be back before the fusion server);
            # a key nobody subscribed to yet is published as before (its matching status takes a moment to
            # settle after the declaration), unless what the start-up wait kept is still waiting for someone
            if self._matched_once:
                return False, f"nobody subscribes to {next(iter(matching))} any more"
            if not self._deliverable:
                return False, f"nobody subscribes to {next(iter(matching))} yet"
        return True, ""

    def _outbox_loop(self) -> None:
        while not self.stop_event.wait(self.LINK_POLL_S):
            try:
                self.check_outbox()
            except Exception as e:  # a closing session: never end the process for this
                self._log_once("outbox_error", "outbox check failed: %r", e)

    def check_outbox(self) -> None:
        """Follow deliverability: keep measurements when it goes, send what is still in the window when it
        returns (the outbox thread calls it every ``LINK_POLL_S``)."""
        ok, why = self._can_deliver()
        with self._out_lock:
            if ok == self._deliverable:
                return
            if not ok:
                self._deliverable = False
                n = self.outbox.link_down(time.monotonic())
                if self._meas_keys:  # (a process without measurements has nothing to keep)
                    log.warning("outbox: keeping measurements (%s); the %d sent in the last %.1f s may be lost and "
                                "are kept too", why, n, self.outbox.tail_s)
                return
            before = self.outbox.summary()
            items = self.outbox.take(self.clock.now())
            for key, payload in items:
                self._publisher(key).put(payload)
            self._deliverable = True
        after = self.outbox.summary()
        d = {k: after[k] - before[k] for k in ("sent", "sent_latest", "expired", "unconfirmed_expired", "stale")}
        if any(d.values()):
            log.info("outbox: delivering again: sent %d kept measurements (oldest first) and %d images/audio; too old "
                     "for the %.1f s window: %d kept during the outage (counted as expired), %d published before it "
                     "was noticed (may have arrived)", d["sent"], d["sent_latest"], self.cfg.outbox.window_s,
                     d["expired"], d["unconfirmed_expired"])

    # -- subscribing -------------------------------------------------------------------------------------
    def reject(self, reason: str, detail: str, key: str = "") -> None:
        """Count a rejected message by reason and log it once per interval."""
        with self._lock:
            self.rejected[reason] += 1
        self._log_once(reason, "rejected message on %s: %s (further '%s' rejections counted, not logged)", key, detail, reason)

    def subscribe(
        self,
        key_expr: str,
        callback: Callable[..., None],
        expected: type | tuple[type, ...] | None = None,
        with_key: bool = False,
        with_arrival: bool = False,
        fair_per_key: int = 0,
    ) -> zenoh.Subscriber:
        """Subscribe; ``callback(msg)`` receives only valid messages of the ``expected`` type(s)
        (``with_key``: ``callback(msg, key)``, the key the sample came on, e.g. to check who may say what;
        ``with_arrival``: also ``arrival=(perf_counter s, monotonic s, clock.now() s)`` when the sample arrived).

        ``fair_per_key > 0``: the Zenoh thread only queues the raw payload, in one bounded queue per key
        (``fair_per_key`` payloads, 64 MiB in all; beyond: refused as ``sender_backlog``), and one decoder thread
        decodes and calls back round-robin over the keys: one sender's flood of junk (costly to decode) waits behind
        itself and cannot delay the others' messages (issue 20). Otherwise decoding and the callback run in the
        Zenoh thread.

        Keep callbacks short (enqueue work for an owner thread): a blocking callback stalls the others.
        """
        assert self.session is not None, "subscribe() outside 'with Node(...)'"

        def deliver(key: str, payload: bytes, arrival: tuple[float, float, float]) -> None:
            try:
                msg = codec.decode(payload, expected, self.limits, now=self.clock.now())
            except codec.MessageError as e:
                self.reject(e.reason, str(e), key)
                self.count("decode_rejected")  # (every message the decoder refused, whatever the reason)
                return
            except Exception as e:  # (decode turns payload faults into MessageError; this is a last resort)
                self._handler_error("decode", key, e)
                return
            self.rates.tick(f"sub:{type(msg).TYPE}")
            try:
                args = (msg, key) if with_key else (msg,)
                if with_arrival:
                    callback(*args, arrival=arrival)
                else:
                    callback(*args)
            except Exception as e:  # a bug in one handler must not kill the subscriber
                self._handler_error("handler", key, e)

        def arrived() -> tuple[float, float, float]:
            return (time.perf_counter(), time.monotonic(), self.clock.now())

        if fair_per_key <= 0:
            def handler(sample: zenoh.Sample) -> None:
                key = str(sample.key_expr)
                with self._lock:
                    self.counters["received"] += 1  # every sample of every subscription, before decoding
                try:
                    deliver(key, sample.payload.to_bytes(), arrived())
                except Exception as e:  # (deliver counts its own faults; this is a last resort)
                    self._handler_error("deliver", key, e)
        else:
            raw = FairQueue(per_sender_max=fair_per_key, max_senders=256, max_size=64 * 1024 * 1024)

            def handler(sample: zenoh.Sample) -> None:
                key = str(sample.key_expr)
                with self._lock:
                    self.counters["received"] += 1
                try:
                    payload = sample.payload.to_bytes()
                    if len(payload) > self.limits.max_payload_bytes:  # refused before it takes queue memory
                        self.reject("oversized", f"{len(payload)} bytes > {self.limits.max_payload_bytes}", key)
                        self.count("decode_rejected")
                    elif not raw.put(key, (key, payload, arrived()), size=len(payload)):
                        self.reject("sender_backlog", "this sender's messages arrive faster than they are decoded;"
                                    " the newest is dropped", key)
                        self.count("decode_rejected")
                except Exception as e:
                    self._handler_error("queue", key, e)

            def decoder() -> None:
                while not self.stop_event.is_set():
                    for key, payload, arrival in raw.get_batch(32, 0.2):
                        try:
                            deliver(key, payload, arrival)
                        except Exception as e:
                            self._handler_error("deliver", key, e)

            threading.Thread(target=decoder, name=f"decode:{key_expr}", daemon=True).start()

        sub = self.session.declare_subscriber(key_expr, handler)
        self._declared.append(sub)
        return sub

    def _handler_error(self, stage: str, key: str, e: BaseException) -> None:
        """Count an exception that escaped a subscriber's ``stage`` (decode, handler), by type, and log it once
        per interval: ``counters["handler_error"]`` and ``counters["handler_error:<Type>"]``."""
        name = type(e).__name__
        with self._lock:
            self.counters["handler_error"] += 1
            self.counters[f"handler_error:{name}"] += 1
        self._log_once(f"handler_error:{name}", "%s for %s raised %s: %s", stage, key, name, str(e)[:200])

    def watch_liveliness(self, key_expr: str, callback: Callable[[str, bool], None]) -> Any:
        """``callback(agent_id, alive)`` for every token matching ``key_expr`` (existing ones included)."""
        assert self.session is not None

        def handler(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                callback(Keys.last_chunk(key), sample.kind == zenoh.SampleKind.PUT)
            except Exception as e:
                self._handler_error("liveliness", key, e)

        sub = self.session.liveliness().declare_subscriber(key_expr, handler, history=True)
        self._declared.append(sub)
        return sub

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] += n

    # -- status ------------------------------------------------------------------------------------------
    def status(self) -> AgentStatus:
        """The status message this process publishes."""
        with self._lock:
            counters, rejected = dict(self.counters), dict(self.rejected)
        extra = dict(self.status_extra()) if self.status_extra is not None else {}
        lat = self.latency.summary()
        if lat is not None:
            extra.setdefault("capture_latency_ms", lat)
        if self.link is not None:
            extra.setdefault("link", self.link.state())
        with self._out_lock:
            extra.setdefault("outbox", self.outbox.summary())
        return AgentStatus(
            agent=self.cfg.agent_id,
            role=self.role,
            t=self.clock.now(),
            clock=self.clock.state(),
            rates_hz=self.rates.roll(),
            counters=counters,
            rejected=rejected,
            extra=extra,
            state=self.state,
            reason=self.reason,
        )

    def _publish_status(self) -> None:
        try:
            self.publish(self.keys.status(self.cfg.agent_id), self.status())
        except Exception as e:  # never let status reporting kill the process
            self._log_once("status_error", "status publication failed: %r", e)

    def _status_loop(self) -> None:
        while not self.stop_event.wait(self.cfg.status_period_s):
            self._publish_status()
