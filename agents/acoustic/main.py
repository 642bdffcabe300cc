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
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Annotated, Union

from pydantic import Field

from agents.acoustic.array import ArrayConfig
from agents.acoustic.localize import Localizer, LocalizerConfig
from agents.acoustic.sources import DeviceSourceConfig, FileSourceConfig, SourceError
from agents.acoustic.track_audio import TrackAudioConfig, open_track_audio, publish_block
from agents.sim.source import SimSourceConfig
from common.node import NodeConfig

log = logging.getLogger("dps.acoustic")

SourceConfig = Annotated[Union[SimSourceConfig, FileSourceConfig, DeviceSourceConfig], Field(discriminator="type")]


class AcousticAgentConfig(NodeConfig):
    """Static acoustic agent settings."""

    source: SourceConfig
    array: ArrayConfig | None = Field(None, description="array geometry/pose (file and device sources)")
    localizer: LocalizerConfig = Field(default_factory=LocalizerConfig)
    block_len: int = Field(1024, ge=256, le=65536, description="samples per source block")
    beamform: bool = Field(True, description="MVDR beams toward the fused tracks, AudioChunks on the audio key")
    speaker_db: str | None = Field(None, description="speaker database directory (None = no identification)")
    track_audio: TrackAudioConfig = Field(default_factory=TrackAudioConfig)


def open_source(cfg: AcousticAgentConfig):
    """The configured source (raises SourceError / ValueError with a clear message)."""
    s = cfg.source
    if s.type == "sim":
        from agents.acoustic.sources import SimAudioSource

        return SimAudioSource(s, block=cfg.block_len, pace=True, quiet=False), True
    if cfg.array is None:
        raise ValueError(f"array: required for a {s.type!r} source")
    if s.type == "file":
        from agents.acoustic.sources import FileAudioSource

        return FileAudioSource(s.path, cfg.array, cfg.block_len, s.t0_unix, s.realtime), False
    from agents.acoustic.sources import DeviceAudioSource

    return DeviceAudioSource(cfg.array, s.device, cfg.block_len), True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="agents.acoustic.main", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="AcousticAgentConfig YAML")
    args = p.parse_args(argv)
    from agents.acoustic.cli import fix_to_measurement
    from common.config import ConfigError, load_config
    from common.node import Node

    try:
        cfg = load_config(args.config, AcousticAgentConfig)
    except ConfigError as exc:
        print(f"acoustic agent: {exc}", file=sys.stderr)
        return 2
    try:
        source, local_clock = open_source(cfg)
        array = source.array
        loc = Localizer(array, cfg.localizer)
        ta = open_track_audio(cfg, array)  # None when beamform is off
    except (SourceError, ValueError) as exc:
        print(f"acoustic agent {cfg.agent_id}: {exc}", file=sys.stderr)
        return 2
    seq = 0
    with Node(cfg, role="acoustic") as node:
        node.status_extra = lambda: {
            "array": array.array_id, "method": cfg.localizer.method, "frames": loc.frames_seen,
            "frames_active": loc.frames_active, "fixes": loc.fixes, "incoherent": loc.rejected,
            **({"track_audio": dict(ta.counters)} if ta is not None else {}),
        }
        if ta is not None:
            from common.messages import Track

            node.subscribe(node.keys.tracks, ta.update_track, Track)
        key = node.keys.measurement(cfg.agent_id)
        while not node.stop_event.is_set():
            try:
                x, t = source.read_block()
            except Exception as exc:  # a bad block never kills the agent
                node.reject("source_error", str(exc))
                continue
            if x is None:
                log.info("source ended")
                break
            node.rates.tick("blocks")
            t_cap = node.clock.correct(t) if local_clock else t
            try:
                fixes = loc.process(x, t_cap)
            except ValueError as exc:
                node.reject("bad_block", str(exc))
                continue
            if ta is not None:
                publish_block(ta, node, x, t_cap)
            for f in fixes:
                seq += 1
                m = fix_to_measurement(f, array, cfg.agent_id, seq)
                if ta is not None:
                    ta.attach(m)
                node.publish(key, m)
                node.rates.tick("measurements")
        for f in loc.finish():
            seq += 1
            node.publish(key, fix_to_measurement(f, array, cfg.agent_id, seq))
        source.close()
        if ta is not None:
            ta.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
