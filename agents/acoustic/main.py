"""The static acoustic agent process: audio source -> localization -> Measurements on the bus.

    python -m agents.acoustic.main --config acoustic.yaml      (or: dps acoustic run --config F)

Config (``AcousticAgentConfig``, a NodeConfig):

    agent_id: array1
    site: lab
    source: {type: sim, scenario: one_intruder, seed: 0, sensor: array1}   # or type: file / device
    array: {...}            # ArrayConfig; required for file/device, taken from the scenario for sim
    localizer: {method: geometric, frame_strategy: average, window_s: 0.5}

Every localization window becomes one Measurement on ``dps/<site>/meas/<agent_id>`` stamped with the
capture time the window's bearing belongs to (its in-band power-weighted mean time, timing.py),
NTP-corrected (local-clock sources); a moving source's spread over the window is in R. The status carries block,
frame and measurement rates and the localizer counters.

Real time (issue 18):

- start-up: the status says ``starting`` with the step in words ("computing room impulse responses
  12/160"; heavy work is cached on disk, agents/sim/acoustics.py), then ``ready``. A source with a start gate
  (the simulated source with ``await_start``: agents/acoustic/interface.py, plugin protocol) reports ready with
  "waiting for the scenario to start" and starts its scenario clock at the simulator's ScenarioStart. A fatal
  start-up error (e.g. "espeak-ng missing: simulated voices cannot be rendered (apt-get install espeak-ng)")
  is published as ``failed`` with that reason before the process exits with code 2.
- newest data first: a source more than ``max_lag_s`` behind skips to its newest block
  (``dropped_blocks`` counter); while the agent cannot keep up (agents/acoustic/realtime.py) it sheds the
  least important work first: the beams toward tracks (track audio, speaker labels; ``shed_beam_blocks``
  counter), then, if still behind, part of the localization; it reports ``degraded`` with the reason
  (what is shed, in words) and ``ready`` once it recovers.
  Capture -> publication latency of every measurement is in ``extra["capture_latency_ms"]``.
- coverage: measurements and status carry ``{"kind": "audible"}`` (silence is never a miss); the status
  says whether the array hears anything (``extra["hearing"]``, ``extra["last_sound_age_s"]``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from typing import Annotated, Any, Union

from pydantic import Discriminator, Field, Tag

from agents.acoustic.array import ArrayConfig
from agents.acoustic.interface import AudioSource, SourceError
from agents.acoustic.settings import LocalizerConfig, TrackAudioConfig
from agents.acoustic.sources import DeviceSourceConfig, FileSourceConfig
from agents.plugins import PluginError, PluginSourceConfig, resolve
from common.node import NodeConfig

log = logging.getLogger("dps.acoustic")

#: source types the agent implements itself; any other ``type`` (e.g. ``sim``) is a plugin's (agents/plugins.py)
OWN_SOURCE_TYPES = ("file", "device")


def _source_tag(v: Any) -> str | None:
    """The union member of a ``source:`` section: its own ``type`` when the agent knows it, else "plugin"
    (validated by its plugin at start); None (no string ``type``) is the "unable to extract tag" error."""
    t = v.get("type") if isinstance(v, dict) else getattr(v, "type", None)
    if not isinstance(t, str):
        return None
    return t if t in OWN_SOURCE_TYPES else "plugin"


SourceConfig = Annotated[
    Union[Annotated[FileSourceConfig, Tag("file")], Annotated[DeviceSourceConfig, Tag("device")],
          Annotated[PluginSourceConfig, Tag("plugin")]],
    Discriminator(_source_tag, custom_error_type="source_type",
                  custom_error_message="Unable to extract tag using discriminator 'type'"),
]


class AcousticAgentConfig(NodeConfig):
    """Static acoustic agent settings."""

    source: SourceConfig
    array: ArrayConfig | None = Field(None, description="array geometry/pose (file and device sources; a "
                                      "simulated source takes it from its scenario)")
    localizer: LocalizerConfig = Field(default_factory=LocalizerConfig)
    block_len: int = Field(1024, ge=256, le=65536, description="samples per source block")
    beamform: bool = Field(True, description="MVDR beams toward the fused tracks, AudioChunks on the audio key")
    speaker_db: str | None = Field(None, description="speaker database directory (None = no identification)")
    track_audio: TrackAudioConfig = Field(default_factory=TrackAudioConfig)
    max_lag_s: float = Field(0.5, ge=0.0, le=10.0, description="audio older than this when the agent gets to "
                             "it is skipped: the source delivers its newest block (s)")
    hearing_window_s: float = Field(5.0, gt=0.0, description="the status says the array hears nothing after "
                                    "this long without a sound above the noise floor (s)")


#: a degraded agent refreshes the numbers in its reason this often (s)
REASON_REFRESH_S = 2.0

#: coverage of an acoustic array (common/messages.py COVERAGE_KINDS): it detects only what makes a sound
COVERAGE = {"kind": "audible"}


class StartupCancelled(Exception):
    """The agent was asked to stop during its start-up work."""


class StartupProgress:
    """Start-up steps -> the status reason (state ``starting``) and the log, at most every ``min_interval_s``
    (a new step name always shows). Raises StartupCancelled once the node is stopping."""

    def __init__(self, node, min_interval_s: float = 0.5):
        self.node = node
        self.min_interval_s = min_interval_s
        self._t = -1e9
        self._step = ""

    def __call__(self, text: str) -> None:
        if self.node.stop_event.is_set():
            raise StartupCancelled()
        step = text.split(" ")[:3]
        now = time.monotonic()
        if step != self._step or now - self._t >= self.min_interval_s:
            self._t, self._step = now, step
            self.node.set_state("starting", text)


def open_source(cfg: AcousticAgentConfig, progress=None, node=None, plugin=None) -> tuple[AudioSource, bool]:
    """The configured source and whether its stamps are on the local clock (raises SourceError /
    ValueError with a clear message). ``progress(text)``: start-up steps; ``plugin``: the
    ``(plugin, validated section)`` of :func:`agents.plugins.resolve` for a source type the agent does not
    implement (opened on ``node``)."""
    s = cfg.source
    if plugin is not None:
        impl, pcfg = plugin
        source = impl.open(pcfg, node, block_len=cfg.block_len, max_lag_s=cfg.max_lag_s, progress=progress)
        return source, source.local_clock
    if isinstance(s, PluginSourceConfig):
        raise ValueError(f"source.type: {s.type!r} is a plugin's: resolve it first (agents.plugins.resolve)")
    if cfg.array is None:
        raise ValueError(f"array: required for a {s.type!r} source")
    if s.type == "file":
        from agents.acoustic.sources import FileAudioSource

        return FileAudioSource(s.path, cfg.array, cfg.block_len, s.t0_unix, s.realtime, cfg.max_lag_s), False
    from agents.acoustic.sources import DeviceAudioSource

    return DeviceAudioSource(cfg.array, s.device, cfg.block_len, cfg.max_lag_s), True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="agents.acoustic.main", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="AcousticAgentConfig YAML")
    args = p.parse_args(argv)
    from common.config import ConfigError, load_config
    from common.node import Node

    try:
        cfg = load_config(args.config, AcousticAgentConfig)
    except ConfigError as exc:
        print(f"acoustic agent: {exc}", file=sys.stderr)
        return 2
    with Node(cfg, role="acoustic") as node:
        return run(node, cfg)


def _start(node, cfg: AcousticAgentConfig, plugin=None):
    """The heavy start-up work, with progress in the status: (source, local_clock, localizer, track audio)."""
    progress = StartupProgress(node)
    progress("loading the signal processing")
    from agents.acoustic.beamforming.track_audio import open_track_audio
    from agents.acoustic.localization.localize import Localizer

    progress("opening the audio source")
    source, local_clock = open_source(cfg, progress, node, plugin)
    loc = Localizer(source.array, cfg.localizer)
    if cfg.speaker_db and cfg.beamform:
        progress("loading the speaker database")
    ta = open_track_audio(cfg, source.array)  # None when beamform is off
    return source, local_clock, loc, ta


def run(node, cfg: AcousticAgentConfig) -> int:
    """The agent on an open node: start-up, then blocks -> measurements until stopped or the source ends."""
    from agents.acoustic.measurements import fix_to_measurement
    from agents.acoustic.realtime import Hearing, LoadMonitor, Shedding

    node.status_extra = lambda: {"coverage": dict(COVERAGE)}
    plugin, start = None, None
    try:
        if isinstance(cfg.source, PluginSourceConfig):  # e.g. type: sim (agents/acoustic/interface.py, plugins)
            plugin = resolve("acoustic", cfg.source)
            start = plugin[0].start_gate(plugin[1], node)  # before the heavy work: an early start is not missed
        source, local_clock, loc, ta = _start(node, cfg, plugin)
    except StartupCancelled:
        return 0
    except Exception as exc:  # noqa: BLE001 - any start-up failure is reported, by name, before exiting
        known = isinstance(exc, (SourceError, ValueError, PluginError))
        reason = str(exc) if known else f"start-up failed: {type(exc).__name__}: {exc}"
        log.error("acoustic agent %s cannot start: %s", cfg.agent_id, reason, exc_info=not known)
        print(f"acoustic agent {cfg.agent_id}: {reason}", file=sys.stderr, flush=True)
        node.set_state("failed", reason)
        node.wait(1.0)  # a few statuses carry "failed" before the liveliness token goes
        return 2
    array = source.array
    load = LoadMonitor()
    shedding = Shedding(has_beams=ta is not None)
    speed = float(getattr(source, "speed", 1.0))  # a simulated scenario may run faster than real time
    hearing = Hearing(cfg.hearing_window_s)
    node.status_extra = lambda: {
        "array": array.array_id, "method": cfg.localizer.method, "frames": loc.frames_seen,
        "frames_active": loc.frames_active, "fixes": loc.fixes, "incoherent": loc.rejected,
        "no_fix": dict(loc.no_fix),  # windows without a fix, by reason (localize.py: incoherent, unobservable, ...)
        "coverage": dict(COVERAGE), **hearing.status(node.clock.now()),
        "load": round(load.load, 2), "work": shedding.describe(),
        **({"track_audio": dict(ta.counters)} if ta is not None else {}),
    }
    if ta is not None:
        from common.messages import Track

        node.subscribe(node.keys.tracks, ta.update_track, Track)
    if start is not None and not getattr(source, "started", True):  # await_start: the simulator starts it
        node.set_state("ready", start.waiting_reason() or "waiting for the scenario to start")
        t0 = start.wait(node.stop_event)
        if t0 is None:
            return 0
        source.start(t0)
    node.count("dropped_blocks", 0)  # shown as 0 until the first skipped block
    node.set_state("ready")
    key = node.keys.measurement(cfg.agent_id)
    seq = 0

    def publish(fixes) -> None:
        nonlocal seq
        for f in fixes:
            seq += 1
            m = fix_to_measurement(f, array, cfg.agent_id, seq)
            m.attrs["coverage"] = dict(COVERAGE)
            if ta is not None:
                ta.attach(m)
            node.publish(key, m)
            node.latency.observe(node.clock.now() - m.t)
            node.rates.tick("measurements")

    try:
        _loop(node, cfg, source, local_clock, loc, ta, publish, hearing, load, speed, shedding)
    except Exception as exc:  # noqa: BLE001 - an unexpected crash is reported before the process exits
        reason = f"crashed: {type(exc).__name__}: {exc}"
        log.exception("acoustic agent %s %s", cfg.agent_id, reason)
        node.set_state("failed", reason)
        node.wait(1.0)
        return 1
    publish(loc.finish())
    source.close()
    if ta is not None:
        ta.close()
    return 0


def _loop(node, cfg, source, local_clock, loc, ta, publish, hearing, load, speed, shedding) -> None:
    """Blocks -> localization -> measurements, newest audio first, with the real-time budget (``load``,
    a LoadMonitor: degraded while behind, with the reduced localizer)."""
    from agents.acoustic.realtime import reduced_localizer
    from agents.acoustic.beamforming.track_audio import publish_block

    array = source.array
    full_cfg, low_cfg = cfg.localizer, reduced_localizer(cfg.localizer)
    dropped_seen = 0
    t_reason = 0.0
    while not node.stop_event.is_set():
        cpu_iter = time.thread_time()  # the loop's own CPU time: waiting for audio costs none
        try:
            x, t = source.read_block()
        except Exception as exc:  # a bad block never kills the agent
            node.reject("source_error", str(exc))
            node.wait(0.05)
            continue
        if x is None:
            log.info("source ended")
            break
        skipped = source.dropped_blocks - dropped_seen
        if skipped:
            dropped_seen = source.dropped_blocks
            node.count("dropped_blocks", skipped)
        node.rates.tick("blocks")
        t_cap = node.clock.correct(t) if local_clock else t
        try:
            publish(loc.process(x, t_cap))
        except ValueError as exc:
            node.reject("bad_block", str(exc))
            continue
        audio_s = x.shape[1] / array.sample_rate_hz / speed  # wall-clock seconds of audio
        hearing.update(loc.frames_active, node.clock.now())  # when it was heard (file stamps may be anything)
        if ta is not None and shedding.beams:
            publish_block(ta, node, x, t_cap)
        elif ta is not None:
            node.count("shed_beam_blocks", 1)
        work_s = time.thread_time() - cpu_iter  # CPU-s (realtime.py: wall time would count the other processes)
        now = time.monotonic()
        load.observe(now, audio_s, work_s, skipped)
        if shedding.update(now, load):
            loc.cfg = low_cfg if shedding.reduced_localizer else full_cfg
            if load.behind:
                node.set_state("degraded", load.reason(shedding.describe()))
            else:
                node.set_state("ready")
            t_reason = now
        elif load.behind and now - t_reason >= REASON_REFRESH_S:  # the numbers of the reason, now and then
            node.set_state("degraded", load.reason(shedding.describe()))
            t_reason = now


if __name__ == "__main__":
    sys.exit(main())
