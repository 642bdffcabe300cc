"""Agent- and message-supplied strings are shown as text, never run (issue 20, item 5), in headless chromium.

A test-side bus session publishes, on the real router, a status, an event, a track, an image and audio whose
agent id, role, reason, rejection reasons, event kind and text, sources, speaker label and image kind are HTML
that would run script if the page built markup from them. The page is opened with its Content-Security-Policy
bypassed, so what is checked is the page's own escaping (the CSP is a second wall, tested in test_security.py).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from common.messages import AgentStatus, AudioChunk, ClockState, Event, Image, Track
from tests.monitor.conftest import SITE, BusWatcher, wait_until
from tests.monitor.publisher import jpeg

HOSTILE = "<img src=x onerror=window.__pwned=1>"           # fits in a key chunk: used as the agent id
HOSTILE2 = '"><svg onload="window.__pwned=2"></svg><b x=\''  # breaks out of a quoted attribute
HOSTILE3 = "</td><script>window.__pwned=3</script>"


@pytest.fixture(scope="module")
def hostile_bus(mod_router, monitor):
    w = BusWatcher(mod_router, f"dps/{SITE}/nothing")
    root = f"dps/{SITE}"
    stop_at = time.time() + 120

    def publish_all() -> None:
        t = time.time()
        w.put(f"{root}/status/{HOSTILE}", AgentStatus(
            agent=HOSTILE, role=HOSTILE2, t=t, clock=ClockState(synced=True, offset_s=0.0, delay_s=0.001),
            rejected={HOSTILE3: 2}, state="degraded", reason=HOSTILE2))
        w.put(f"{root}/tracks", Track(id=666, t=t, x=np.array([3.0, 2.0, 0.0, 0.0]), P=np.eye(4) * 0.05,
                                      status="confirmed", sources=[HOSTILE, HOSTILE3],
                                      attrs={"speaker": HOSTILE2, "speaker_score": 0.5}))
        w.put(f"{root}/image/{HOSTILE}", Image(agent=HOSTILE, t=t, kind=HOSTILE3, jpeg=jpeg(3), width=128,
                                               height=96, attrs={"panels": [HOSTILE2, HOSTILE3]}))
        w.put(f"{root}/audio/{HOSTILE}", AudioChunk(agent=HOSTILE, t=t, track_id=666, rate_hz=16000,
                                                    pcm=b"\x00\x01" * 1600, attrs={"speaker": HOSTILE3}))

    w.put(f"{root}/events", Event(t=time.time(), kind=HOSTILE, track_id=None, text=HOSTILE2 + HOSTILE3,
                                  source=HOSTILE))
    publish_all()
    wait_until(lambda: HOSTILE in monitor.state()["agents"], 20, "the hostile agent at the monitor")
    yield publish_all, stop_at
    w.close()


def test_hostile_strings_are_shown_as_text(page, hostile_bus):
    publish_all, _ = hostile_bus
    # the event is in the snapshot; status, track, image and audio are republished until the page shows them
    for _ in range(40):
        publish_all()
        if page.evaluate("""(h) => !!Array.from(document.querySelectorAll('#agents tr')).find(
                (r) => r.dataset.agent === h) && !!document.querySelector('#audio-list li')
                && !!document.querySelector('#images figure')""", HOSTILE):
            break
        time.sleep(0.25)
    got = page.evaluate("""([h1, h2, h3]) => {
        const row = Array.from(document.querySelectorAll('#agents tr')).find((r) => r.dataset.agent === h1);
        const reason = Array.from(document.querySelectorAll('#agents tr.reason')).find((r) => r.dataset.reasonOf === h1);
        const ev = Array.from(document.querySelectorAll('#events li')).find((li) => li.dataset.kind === h1);
        const fig = document.querySelector('#images figure');
        const audio = document.querySelector('#audio-list li');
        return {
          agentCell: row && row.children[1].textContent, rejCell: row && row.children[8].textContent,
          title: row && row.title, reason: reason && reason.children[1].textContent,
          event: ev && ev.textContent, figAlt: fig && fig.querySelector('img').alt,
          caption: fig && fig.querySelector('figcaption').textContent,
          paneButtons: fig && Array.from(fig.querySelectorAll('.panes button')).map((b) => b.textContent),
          audio: audio && audio.querySelector('.who').textContent,
          audioAgent: audio && audio.querySelector('.listen-btn').dataset.agent,
          health: document.getElementById('health').textContent,
          injected: document.querySelectorAll('[onerror], [onload], svg, script:not([src]), b[x]').length,
          pwned: window.__pwned === undefined ? null : window.__pwned,
        }; }""", [HOSTILE, HOSTILE2, HOSTILE3])
    assert got["pwned"] is None and got["injected"] == 0, got
    assert got["agentCell"] == HOSTILE
    assert got["rejCell"] == f"{HOSTILE3}: 2"
    assert got["title"] == f"{HOSTILE}: {HOSTILE2}"
    assert got["reason"] == HOSTILE2
    assert got["event"].endswith(HOSTILE + HOSTILE2 + HOSTILE3), got["event"]
    assert got["figAlt"] == f"{HOSTILE3} from {HOSTILE}"
    assert got["caption"].startswith(f"{HOSTILE} {HOSTILE3} ")
    assert got["paneButtons"] == [HOSTILE2, HOSTILE3]
    assert f"from {HOSTILE}" in got["audio"] and HOSTILE2 in got["audio"] and got["audioAgent"] == HOSTILE
    assert HOSTILE in got["health"] and HOSTILE2 in got["health"]
    # the map labels are canvas text (no markup at all); select the track: its sources shown as text
    page.evaluate("window.dps.select(666, true)")
    page.wait_for_function("document.getElementById('selected-info').textContent.startsWith('selected #666')")
    info = page.inner_text("#selected-info")
    assert f"voice {HOSTILE2}" in info and f"from {HOSTILE}+{HOSTILE3}" in info
    assert page.evaluate("window.__pwned === undefined && document.querySelectorAll('[onerror], svg').length === 0")
