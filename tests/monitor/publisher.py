"""Test publisher process: an agent on the real bus sending tracks, measurements, images and events.

    python tests/monitor/publisher.py --connect tcp/127.0.0.1:7447 --site t1 --agent cam1 --tracks 3 --rate-hz 10

Track ``i`` (id 1 + i) moves on a circle of radius 1 m around (2 + 1.5 i mod 6, 3) at 0.5 rad/s; ``t`` is the
capture time (``node.clock.now()``) at publication, so the monitor's display lag is measured from it. With
``--robot`` a robot track (id 900, entity "robot") is published too; ``--truth-file`` appends each published
track position as JSON lines (the independent truth the browser's positions are compared with).

With ``--audio 7:440,8:880`` it acts as an acoustic agent instead (:func:`run_audio`): still tracks with those
ids and, per track, a pure tone of that frequency as ``AudioChunk``s (``--audio-chunk`` samples at
``--audio-rate-hz``, paced in real time, ``t`` of chunk k = t0 + k * chunk / rate exactly).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from common.bus import BusConfig  # noqa: E402
from common.messages import (AudioChunk, Detection, Event, Image, Measurement, Pose2D, Track)  # noqa: E402
from common.node import Node, NodeConfig  # noqa: E402


def circle_xy(i: int, t_s: float) -> tuple[float, float, float, float]:
    """Position and velocity of test track ``i`` at ``t_s`` seconds after start."""
    cx, cy, r, w = 1.5 + (1.5 * i) % 5.0, 3.0 + 0.4 * (i % 3) - 0.4, 1.0, 0.5 + 0.05 * i
    a = w * t_s + i
    return cx + r * math.cos(a), cy + r * math.sin(a), -r * w * math.sin(a), r * w * math.cos(a)


def jpeg(seed: int) -> bytes:
    import cv2

    img = np.zeros((96, 128, 3), np.uint8)
    cv2.circle(img, (20 + (seed * 7) % 90, 48), 14, (40, 60, 200), -1)
    ok, buf = cv2.imencode(".jpg", img)
    return buf.tobytes()


def sva_jpeg(seed: int) -> bytes:
    """A 384 x 96 three-pane image like the vision agent's (frame | foreground | history), panes tinted R, G, B."""
    import cv2

    img = np.zeros((96, 384, 3), np.uint8)
    for i, bgr in enumerate(((40, 40, 220), (40, 220, 40), (220, 40, 40))):
        img[:, 128 * i:128 * (i + 1)] = bgr
        cv2.circle(img, (128 * i + 20 + (seed * 7) % 90, 48), 14, (255, 255, 255), -1)
    ok, buf = cv2.imencode(".jpg", img)
    return buf.tobytes()


def publish_extras(node: Node, agent: str, k: int, t: float, n_tracks: int, sva: bool = False) -> None:
    """The rest of a test site: a bearing from a microphone array, images every 10th tick, events every 20th."""
    node.publish(node.keys.measurement(agent + "_mic"), Measurement(
        agent=agent + "_mic", seq=k, t=t, sensor=Pose2D(2.0, 3.0, 0.5),
        detections=[Detection("bearing", np.array([0.3]), np.array([[0.01]]))]))
    if k % 10 == 0 and sva:
        node.publish(node.keys.image(agent), Image(agent=agent, t=t, kind="thumbnail", jpeg=sva_jpeg(k),
                                                   width=384, height=96,
                                                   attrs={"view": "sva", "panels": ["frame", "foreground", "history"]}))
        return
    if k % 10 == 0:
        node.publish(node.keys.image(agent), Image(agent=agent, t=t, kind="thumbnail", jpeg=jpeg(k),
                                                   width=128, height=96))
        node.publish(node.keys.image("robot"), Image(agent="robot", t=t, kind="closeup", jpeg=jpeg(k + 5),
                                                     width=128, height=96, attrs={"match_score": 0.87, "track_id": 1}))
    if k % 20 == 0:
        tid = 1 + (k // 20) % max(1, n_tracks)
        node.publish(node.keys.events, Event(t=t, kind="track_confirmed", track_id=tid, text="test event",
                                             source=agent))


def tone_pcm(freq_hz: float, rate_hz: int, start: int, n: int, amp: float) -> bytes:
    """int16 LE samples ``start .. start + n - 1`` of ``round(amp * 32767 * sin(2 pi f k / rate))``."""
    k = np.arange(start, start + n, dtype=np.float64)
    return np.round(amp * 32767.0 * np.sin(2 * np.pi * freq_hz * k / rate_hz)).astype("<i2").tobytes()


def run_audio(node: Node, a: argparse.Namespace) -> None:
    """Acoustic-agent mode (see the module docstring); writes ``--summary-file`` when the audio ends."""
    tones = {int(tid): float(f) for tid, f in (item.split(":") for item in a.audio.split(","))}
    cov = np.diag([0.04, 0.04, 0.1, 0.1])

    def tracks(status: str) -> None:
        for i, tid in enumerate(tones):
            attrs = {"speaker": a.speaker, "speaker_score": 0.9} if a.speaker and i == 0 else {}
            node.publish(node.keys.tracks, Track(id=tid, t=node.clock.now(), x=np.array([1.0 + 0.8 * (tid % 10), 2.0 + 0.5 * i, 0, 0]),
                                                 P=cov, status=status, sources=[a.agent], attrs=attrs))

    tracks("confirmed")
    node.stop_event.wait(0.5)  # the monitor knows the tracks before their audio
    rate, n = a.audio_rate_hz, a.audio_chunk
    t0, w0 = node.clock.now(), time.time()
    k, last_track_t, done = 0, 0.0, False
    while not node.stop_event.is_set():
        if time.time() - last_track_t >= 0.2:
            last_track_t = time.time()
            tracks("confirmed")
        if not done:
            for tid, f in tones.items():
                node.publish(node.keys.audio(a.agent), AudioChunk(
                    agent=a.agent, t=t0 + k * n / rate, track_id=tid, rate_hz=rate,
                    pcm=tone_pcm(f, rate, k * n, n, a.audio_amp), attrs={"full_scale": 1.0}))
            k += 1
            if a.audio_duration_s is not None and k * n >= a.audio_duration_s * rate:
                done = True
                if a.summary_file:
                    Path(a.summary_file).write_text(json.dumps({
                        "agent": a.agent, "t0": t0, "rate_hz": rate, "samples": k * n, "chunk": n, "amp": a.audio_amp,
                        "tones_hz": {str(t): f for t, f in tones.items()}}))
                if a.exit_after_audio:
                    break
        node.stop_event.wait(max(0.0, min(w0 + k * n / rate, last_track_t + 0.2) - time.time()) if not done else 0.2)
    if a.delete_on_exit:
        tracks("deleted")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--site", default="test")
    p.add_argument("--agent", default="cam1")
    p.add_argument("--tracks", type=int, default=3)
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--duration-s", type=float, default=600.0)
    p.add_argument("--robot", action="store_true")
    p.add_argument("--no-tracks", action="store_true", help="only liveliness, status and measurements")
    p.add_argument("--truth-file")
    p.add_argument("--still", action="store_true", help="tracks stand still at their circle's start point")
    p.add_argument("--id-base", type=int, default=1, help="id of the first track")
    p.add_argument("--lose-after-s", type=float, default=None,
                   help="after this long: publish the tracks as deleted, a track_lost event, then only liveliness")
    p.add_argument("--meas-only", action="store_true",
                   help="act as a camera agent only: position measurements of the targets, no Track/Image/Event")
    p.add_argument("--audio", help="acoustic-agent mode: TRACK:FREQ_HZ[,TRACK:FREQ_HZ...] tones as AudioChunks")
    p.add_argument("--audio-rate-hz", type=int, default=16000)
    p.add_argument("--audio-chunk", type=int, default=1024, help="samples per AudioChunk")
    p.add_argument("--audio-amp", type=float, default=0.3, help="tone amplitude (fraction of int16 full scale)")
    p.add_argument("--audio-duration-s", type=float, default=None, help="send this much audio (default: until stopped)")
    p.add_argument("--summary-file", help="JSON written when the audio ends: t0, rate, samples sent, tones")
    p.add_argument("--exit-after-audio", action="store_true")
    p.add_argument("--delete-on-exit", action="store_true", help="publish the audio tracks as deleted when stopped")
    p.add_argument("--speaker", help="speaker label on the first audio track")
    p.add_argument("--state", default="ready", help="lifecycle state reported in the status (AGENT_STATES)")
    p.add_argument("--reason", default="", help="reason of the state, in words")
    p.add_argument("--exit-after-s", type=float, default=None,
                   help="leave after this long (exit code 1 when --state failed: a crashed agent)")
    p.add_argument("--at", help="X,Y: tracks stand still at (X + 0.6 i, Y)")
    p.add_argument("--coast", action="store_true",
                   help="tracks are 'coasting' with attrs age_s = time since the publisher started")
    p.add_argument("--sva", action="store_true", help="thumbnails are three-pane SVA images (384 x 96, panels attr)")
    a = p.parse_args(argv)
    cfg = NodeConfig(agent_id=a.agent, site=a.site, bus=BusConfig(mode="client", connect=[a.connect]),
                     status_period_s=0.5)
    truth = open(a.truth_file, "a", buffering=1) if a.truth_file else None
    with Node(cfg, role="testpub") as node:
        node.set_state(a.state, a.reason)
        if a.exit_after_s is not None:
            node.stop_event.wait(a.exit_after_s)
            return 1 if a.state == "failed" else 0
        if a.audio:
            run_audio(node, a)
            return 0
        t0 = time.time()
        k = 0
        lost = False
        cov = np.diag([0.04, 0.02, 0.1, 0.1])
        while not node.stop_event.is_set() and time.time() - t0 < a.duration_s:
            ts = 0.0 if a.still else time.time() - t0
            if a.lose_after_s is not None and time.time() - t0 > a.lose_after_s:
                if not lost:
                    lost = True
                    for i in range(a.tracks):
                        x, y, _, _ = circle_xy(i, ts)
                        t = node.clock.now()
                        node.publish(node.keys.tracks, Track(id=a.id_base + i, t=t, x=np.array([x, y, 0.0, 0.0]),
                                                             P=cov, status="deleted", sources=[a.agent]))
                        node.publish(node.keys.events, Event(t=t, kind="track_lost", track_id=a.id_base + i,
                                                             text="lost by the test", source=a.agent))
                node.stop_event.wait(0.1)
                continue
            dets = []
            if not a.no_tracks:
                for i in range(a.tracks):
                    x, y, vx, vy = circle_xy(i, ts)
                    if a.at:
                        x, y = (float(v) for v in a.at.split(","))
                        x += 0.6 * i
                    if a.still or a.at:
                        vx = vy = 0.0
                    t = node.clock.now()
                    dets.append(Detection("position", np.array([x + 0.05, y - 0.03]), np.diag([0.03, 0.05])))
                    if a.meas_only:
                        continue
                    node.publish(node.keys.tracks, Track(
                        id=a.id_base + i, t=t, x=np.array([x, y, vx, vy]), P=cov,
                        status="coasting" if a.coast else "tentative" if i == 2 else "confirmed",
                        sources=[a.agent], attrs={"colours": [[200, 40, 40], [40, 60, 140], [230, 200, 40]],
                                                  **({"speaker": "alice", "speaker_score": 0.91} if i == 0 else {}),
                                                  **({"age_s": time.time() - t0} if a.coast else {})}))
                    if truth:
                        truth.write(json.dumps({"id": a.id_base + i, "t": t, "x_m": x, "y_m": y}) + "\n")
                if a.robot and not a.meas_only:
                    rx, ry = 7.0 - 0.01 * (k % 300), 1.0 + 0.01 * (k % 300)
                    node.publish(node.keys.tracks, Track(id=900, t=node.clock.now(), x=np.array([rx, ry, -0.1, 0.1]),
                                                         P=np.diag([0.01, 0.01, 0.01, 0.01]), status="confirmed",
                                                         entity="robot"))
            t = node.clock.now()
            node.publish(node.keys.measurement(a.agent), Measurement(
                agent=a.agent, seq=k, t=t, sensor=Pose2D(5.5, 2.5, 0.0), detections=dets))
            if not a.meas_only:
                publish_extras(node, a.agent, k, t, a.tracks, a.sva)
            k += 1
            node.stop_event.wait(max(0.0, t0 + k / a.rate_hz - time.time()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
