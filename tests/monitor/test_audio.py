"""Track audio in the monitor: AudioChunks on the real bus -> WAV download, and listening in chromium.

A publisher process (tests/monitor/publisher.py --audio) acts as the acoustic agent: still tracks 7 and 8 and a
pure tone per track (440 Hz on 7, 880 Hz on 8) as int16 AudioChunks with sample-exact capture times. The
independent truth is that tone: the WAV's rate and length against what the publisher reports it sent, its
samples against the regenerated tone, its dominant FFT frequency against the tone's, the file parsed by
soundfile (libsndfile) rather than by our writer.
"""

from __future__ import annotations

import copy
import io
import json
import time
import urllib.error
import urllib.request
from typing import Any

import numpy as np
import pytest
import soundfile as sf

from common.messages import AudioChunk, Track
from fusion_server.monitor.audio import AudioRing, audio_frame, check_chunk, level_dbfs, parse_frame, wav_bytes
from fusion_server.monitor.state import MonitorState, apply_update
from tests.monitor.conftest import SITE, BusWatcher, artifact, wait_until

RATE_HZ = 16000
CHUNK = 1024
TONES = {7: 440.0, 8: 880.0}


def tone(freq_hz: float, start: int, n: int, amp: float) -> np.ndarray:
    k = np.arange(start, start + n, dtype=np.float64)
    return np.round(amp * 32767.0 * np.sin(2 * np.pi * freq_hz * k / RATE_HZ)).astype(np.int16)


def dominant_hz(x: np.ndarray, rate_hz: int) -> float:
    spec = np.abs(np.fft.rfft(x.astype(np.float64) * np.hanning(x.size)))
    return float(np.fft.rfftfreq(x.size, 1.0 / rate_hz)[int(np.argmax(spec))])


def get_wav(monitor, tid: int, agent: str) -> tuple[np.ndarray, int, Any]:
    with urllib.request.urlopen(f"{monitor.url}/api/tracks/{tid}/audio.wav?agent={agent}", timeout=5) as r:
        assert r.headers["Content-Type"] == "audio/wav"
        data, fs = sf.read(io.BytesIO(r.read()), dtype="int16")
        return data, fs, r.headers  # case-insensitive


def audio_rows(monitor) -> dict:
    return monitor.state().get("audio", {})


# ----------------------------------------------------------------------------------------- pure units
def _chunk(tid=7, t=0.0, rate=RATE_HZ, pcm=b"\x00\x01" * 64, agent="mic"):
    return AudioChunk(agent=agent, t=t, track_id=tid, rate_hz=rate, pcm=pcm)


def test_chunk_rules_name_the_reason():
    assert check_chunk(_chunk(), 5.0)[0] is None
    assert check_chunk(_chunk(tid=None), 5.0)[0] == "audio_no_track"
    assert check_chunk(_chunk(rate=0), 5.0)[0] == "audio_bad_rate"
    assert check_chunk(_chunk(pcm=b""), 5.0)[0] == "audio_empty"
    assert check_chunk(_chunk(pcm=b"\x00\x01\x02"), 5.0)[0] == "audio_odd_length"
    assert check_chunk(_chunk(pcm=bytes(2 * RATE_HZ * 6)), 5.0)[0] == "audio_too_long"
    st = MonitorState()
    assert st.on_audio(_chunk(pcm=b"\x00"), 0.0) is None and st.rejected == {"audio_odd_length": 1}


def test_ring_keeps_the_last_seconds_and_fills_gaps_with_silence():
    ring = AudioRing(RATE_HZ, ring_s=1.0)
    x = tone(440.0, 0, 40 * CHUNK, 0.5)
    for k in range(40):  # 2.56 s sent into a 1 s ring
        if k == 30:
            continue  # a lost chunk: silence of its length
        ring.add(k * CHUNK / RATE_HZ, x[k * CHUNK:(k + 1) * CHUNK].tobytes())
    assert ring.samples == RATE_HZ
    t0, pcm = ring.pcm()
    y = np.frombuffer(pcm, "<i2")
    start = 40 * CHUNK - RATE_HZ
    assert t0 == pytest.approx(start / RATE_HZ, abs=1e-9)
    expect = x[start:].copy()
    expect[30 * CHUNK - start:31 * CHUNK - start] = 0
    np.testing.assert_array_equal(y, expect)
    assert ring.filled_s == pytest.approx(CHUNK / RATE_HZ)
    # level meter: a sine of amplitude a has RMS a / sqrt(2)
    assert level_dbfs(x.tobytes()) == pytest.approx(20 * np.log10(0.5 / np.sqrt(2)), abs=0.05)
    # WAV read back by libsndfile
    data, fs = sf.read(io.BytesIO(wav_bytes(pcm, RATE_HZ)), dtype="int16")
    assert fs == RATE_HZ and np.array_equal(data, y)
    hdr, body = parse_frame(audio_frame({"track_id": 7}, pcm[:6]))
    assert hdr == {"track_id": 7} and body == pcm[:6]


def test_audio_rows_replay_and_hidden_after_track_deleted():
    st = MonitorState()
    view = copy.deepcopy(st.snapshot())
    st.on_track(Track(id=7, t=0.0, x=np.zeros(4), P=np.eye(4), status="confirmed", sources=["f"]), 0.0)
    for k in range(20):
        st.on_audio(_chunk(t=k * 0.004, pcm=tone(440.0, 64 * k, 64, 0.3).tobytes()), 0.1 * k)
    st.on_track(Track(id=7, t=2.0, x=np.zeros(4), P=np.eye(4), status="deleted", sources=["f"]), 2.0)
    st.on_audio(_chunk(t=0.08), 2.1)  # late audio of the deleted track: kept for the WAV, not shown
    for u in st.drain():
        apply_update(view, json.loads(json.dumps(u)))
    assert view["audio"] == json.loads(json.dumps(st.snapshot()["audio"])) == {}
    assert st.audio.rows["7/mic"]["chunks"] == 21 and st.audio.rings["7/mic"].samples == 21 * 64


# ----------------------------------------------------------------------------------------- on the bus
def test_wav_endpoint_returns_each_tracks_tone(monitor, publishers, tmp_path):
    summary = tmp_path / "sent.json"
    p = publishers.start("acoustic1", "--audio", "7:440,8:880", "--audio-duration-s", "3.0", "--speaker", "alice",
                         "--summary-file", str(summary), "--exit-after-audio")
    assert p.wait(30) == 0
    sent = json.loads(summary.read_text())
    assert sent["rate_hz"] == RATE_HZ and sent["samples"] == 47 * CHUNK  # ceil(3 s * 16 kHz / 1024) chunks
    wait_until(lambda: all(audio_rows(monitor).get(f"{t}/acoustic1", {}).get("chunks", 0) >= 47 for t in TONES),
               10, "all chunks at the monitor")
    for tid, f_hz in TONES.items():
        x, fs, hdr = get_wav(monitor, tid, "acoustic1")
        assert fs == RATE_HZ and hdr["X-DPS-Agent"] == "acoustic1"
        # duration: what was sent, within one sample period (no chunk lost on loopback, no silence inserted)
        assert abs(x.size / fs - sent["samples"] / RATE_HZ) <= 1.0 / RATE_HZ, (x.size, sent["samples"])
        assert float(hdr["X-DPS-Silence-Filled-S"]) == 0.0
        # samples: exactly the publisher's tone, aligned by the capture time of the first sample
        start = round((float(hdr["X-DPS-T0"]) - sent["t0"]) * RATE_HZ)
        assert start == 0
        np.testing.assert_array_equal(x, tone(f_hz, start, x.size, sent["amp"]))
        # dominant frequency (FFT bin 1/3 s -> 0.33 Hz): the track's tone, not the other's
        assert dominant_hz(x, fs) == pytest.approx(f_hz, abs=1.0)
    row = audio_rows(monitor)["7/acoustic1"]
    assert row["rate_hz"] == RATE_HZ and row["level_dbfs"] == pytest.approx(20 * np.log10(0.3 / np.sqrt(2)), abs=0.1)
    assert monitor.state()["tracks"]["7"]["speaker"] == "alice"
    assert monitor.get("/api/tracks/99/audio.wav")[0] == 404
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(f"{monitor.url}/api/tracks/7/audio.wav?seconds=-1", timeout=5)
    # the last second only
    with urllib.request.urlopen(f"{monitor.url}/api/tracks/8/audio.wav?agent=acoustic1&seconds=1", timeout=5) as r:
        data, fs = sf.read(io.BytesIO(r.read()), dtype="int16")
    assert data.size == RATE_HZ and dominant_hz(data, fs) == pytest.approx(880.0, abs=1.0)


def test_malformed_chunks_counted_and_good_ones_still_arrive(monitor, publishers, mod_router):
    publishers.start("acoustic4", "--audio", "17:440")
    wait_until(lambda: audio_rows(monitor).get("17/acoustic4", {}).get("chunks", 0) >= 5, 15, "audio of track 17")
    w = BusWatcher(mod_router, f"dps/{SITE}/unused")
    time.sleep(0.3)
    try:
        key = f"dps/{SITE}/audio/badpub"
        now = time.time()
        w.session.put(key, b"\x93not msgpack at all")                                       # codec: malformed
        w.put(key, AudioChunk(agent="badpub", t=now, track_id=17, rate_hz="16000", pcm=b"\0\0"))  # codec: wrong_type
        w.put(key, AudioChunk(agent="badpub", t=now, track_id=17, rate_hz=RATE_HZ, pcm=b"\0\0\0"))  # odd length
        w.put(key, AudioChunk(agent="badpub", t=now, track_id=None, rate_hz=RATE_HZ, pcm=b"\0\0"))  # no track
        w.put(key, AudioChunk(agent="badpub", t=now, track_id=17, rate_hz=100, pcm=b"\0\0"))        # bad rate
    finally:
        w.close()

    def counted():
        st = monitor.state()["status"]
        rej, bus = st["rejected"], st.get("bus_rejected", {})
        return (rej.get("audio_odd_length") == 1 and rej.get("audio_no_track") == 1 and rej.get("audio_bad_rate") == 1
                and bus.get("malformed") == 1 and bus.get("wrong_type") == 1)

    wait_until(counted, 10, "rejections by reason in the monitor's status")
    n0 = audio_rows(monitor)["17/acoustic4"]["chunks"]
    wait_until(lambda: audio_rows(monitor)["17/acoustic4"]["chunks"] >= n0 + 10, 10, "good chunks after the bad ones")
    assert "17/badpub" not in audio_rows(monitor)
    x, fs, _ = get_wav(monitor, 17, "acoustic4")
    assert fs == RATE_HZ and dominant_hz(x, fs) == pytest.approx(440.0, abs=1.0)


def test_listen_in_the_browser_gets_only_that_track(monitor, publishers, browser, page):
    publishers.start("acoustic2", "--audio", "7:440", "--speaker", "alice")
    p8 = publishers.start("acoustic3", "--audio", "8:880", "--delete-on-exit")
    other = browser.new_context(bypass_csp=True).new_page()  # a second viewer who never listens
    other.goto(monitor.url + "/")
    for pg in (page, other):
        pg.wait_for_selector('#audio-list li[data-track="7"][data-agent="acoustic2"][data-receiving="true"]', timeout=15000)
        pg.wait_for_selector('#audio-list li[data-track="8"][data-agent="acoustic3"][data-receiving="true"]', timeout=15000)
    row7 = page.locator('#audio-list li[data-track="7"][data-agent="acoustic2"]')
    assert "from acoustic2" in row7.inner_text() and "voice: alice" in row7.inner_text()

    def server_chunks(key: str) -> int:
        return audio_rows(monitor).get(key, {}).get("chunks", 0)

    row7.locator("button.listen-btn").click()
    page.wait_for_function("window.dpsAudio.chunks >= 20", timeout=15000)
    a = page.evaluate("({chunks: dpsAudio.chunks, frames: dpsAudio.frames, byTrack: dpsAudio.byTrack, "
                      "track: dpsAudio.track, ctx: dpsAudio.contextState, until: dpsAudio.scheduledUntil, "
                      "now: dpsAudio.currentTime, ignored: dpsAudio.ignored, errors: dpsAudio.errors, "
                      "rate: dpsAudio.rateHz, level: dpsAudio.levelDbfs})")
    assert a["track"] == 7 and list(a["byTrack"]) == ["7"] and a["frames"] == a["chunks"]  # track 8 never sent here
    assert a["ignored"] == 0 and a["errors"] == 0 and a["rate"] == RATE_HZ
    assert a["ctx"] == "running" and a["until"] > a["now"]  # playing, with chunks scheduled ahead
    assert a["level"] == pytest.approx(20 * np.log10(0.3 / np.sqrt(2)), abs=0.1)
    assert row7.locator("button.listen-btn").inner_text() == "Stop"
    page.screenshot(path=str(artifact("monitor_audio.png")))

    row7.locator("button.listen-btn").click()  # off
    page.wait_for_function("window.dpsAudio.track === null")
    n = server_chunks("7/acoustic2")
    wait_until(lambda: server_chunks("7/acoustic2") >= n + 8, 10, "more audio of track 7 at the server")
    f1 = page.evaluate("dpsAudio.frames")
    c1 = page.evaluate("dpsAudio.chunks")
    wait_until(lambda: server_chunks("7/acoustic2") >= n + 24, 10, "still more audio of track 7 at the server")
    assert page.evaluate("dpsAudio.frames") == f1 and page.evaluate("dpsAudio.chunks") == c1

    # listening to track 8, which is then deleted: playback stops, the row goes, no more frames
    page.locator('#audio-list li[data-track="8"][data-agent="acoustic3"] button.listen-btn').click()
    page.wait_for_function("(window.dpsAudio.byTrack[8] || 0) >= 5", timeout=15000)
    p8.terminate()
    p8.wait(10)
    page.wait_for_function("window.dpsAudio.track === null && window.dpsAudio.detail === 'track deleted'",
                           timeout=15000)
    page.wait_for_selector('#audio-list li[data-track="8"]', state="detached", timeout=5000)
    f2 = page.evaluate("dpsAudio.frames")
    n = server_chunks("7/acoustic2")
    wait_until(lambda: server_chunks("7/acoustic2") >= n + 16, 10, "audio of track 7 goes on")
    assert page.evaluate("dpsAudio.frames") == f2
    # the viewer who never asked got no audio at all, only the level rows
    assert other.evaluate("dpsAudio.frames") == 0
    other.context.close()
