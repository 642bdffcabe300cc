// DPS monitoring station: listen to a track's beamformed audio (Web Audio API, no external assets).
// The Audio panel lists the audio streams of the page's view (view.audio, one row per track and agent:
// agent, speaker label, sample rate, level meter, receiving dot). "Listen" asks the server over the
// WebSocket ({"type":"listen", track_id, agent, on}); the server then sends that page (only) binary frames:
// uint32 LE header length, header JSON {track_id, agent, t, rate_hz, n, seq}, int16 LE mono PCM
// (fusion_server/monitor/audio.py). Each chunk becomes an AudioBuffer at its own rate_hz (the AudioContext
// resamples) scheduled at a running play time: gapless while chunks keep up, a jitter buffer of JITTER_S
// after an underrun, chunks dropped while more than MAX_AHEAD_S are already queued.
"use strict";

(function () {
  const dps = window.dps;
  const JITTER_S = 0.25, MAX_AHEAD_S = 1.0, RECEIVING_S = 2.0;
  const A = (window.dpsAudio = {
    track: null, agent: null, state: "off", frames: 0, chunks: 0, samples: 0, ignored: 0, dropped: 0,
    underruns: 0, errors: 0, scheduledUntil: 0, levelDbfs: -120, byTrack: {}, lastRxMs: null, detail: "",
  });
  let ctx = null, gain = null, sources = [];
  Object.defineProperty(A, "contextState", { get: () => (ctx ? ctx.state : "none") });
  Object.defineProperty(A, "currentTime", { get: () => (ctx ? ctx.currentTime : 0) });
  const $ = (id) => document.getElementById(id);
  const elt = dps.elt;  // builds elements from text (app.js): no HTML strings

  function ensureCtx() {
    if (!ctx) {
      ctx = new AudioContext();
      gain = ctx.createGain(); gain.gain.value = $("audio-mute").checked ? 0 : 1; gain.connect(ctx.destination);
    }
    if (ctx.state === "suspended") ctx.resume().catch(() => {});
    return ctx;
  }

  function silence() {
    for (const s of sources) { try { s.stop(); } catch (e) { /* already ended */ } }
    sources = []; A.scheduledUntil = 0;
  }

  function listen(trackId, agent) {
    if (A.track != null && A.track !== trackId) stop(true);
    ensureCtx();
    A.track = trackId; A.agent = agent || null; A.state = "requested"; A.detail = ""; silence();
    dps.wsSend({ type: "listen", track_id: trackId, agent: agent || null, on: true });
    render();
  }

  function stop(send, detail) {
    if (A.track != null && send) dps.wsSend({ type: "listen", track_id: A.track, on: false });
    silence();
    A.track = null; A.agent = null; A.state = "off"; A.detail = detail || "";
    render();
  }
  A.listen = listen; A.stop = () => stop(true);

  dps.onWsOpen = () => {  // a new connection: the server forgot this page's listen request
    if (A.track != null) dps.wsSend({ type: "listen", track_id: A.track, agent: A.agent, on: true });
  };

  dps.onListen = (m) => {
    if (m.track_id !== A.track) return;
    if (!m.on) { stop(false, m.detail); return; }
    A.state = m.agent ? "listening" : "waiting"; A.agent = m.agent || A.agent; A.detail = m.detail || "";
    render();
  };

  dps.onAudioFrame = (buf) => {
    A.frames++;
    let h, pcm;
    try {
      const n = new DataView(buf).getUint32(0, true);
      h = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
      pcm = new Int16Array(buf, 4 + n, (buf.byteLength - 4 - n) >> 1);
    } catch (e) { A.errors++; return; }
    if (A.track == null || h.track_id !== A.track) { A.ignored++; return; }  // a late frame after "off"
    A.chunks++; A.samples += pcm.length; A.byTrack[h.track_id] = (A.byTrack[h.track_id] || 0) + 1;
    A.lastRxMs = performance.now(); A.agent = h.agent; A.state = "listening"; A.rateHz = h.rate_hz;
    const f = new Float32Array(pcm.length);
    let e = 0;
    for (let i = 0; i < pcm.length; i++) { f[i] = pcm[i] / 32768; e += f[i] * f[i]; }
    A.levelDbfs = e > 0 ? Math.max(-120, 10 * Math.log10(e / pcm.length)) : -120;
    const c = ensureCtx();
    let ab;
    try { ab = c.createBuffer(1, f.length, h.rate_hz); } catch (err) { A.errors++; return; }
    ab.copyToChannel(f, 0);
    const now = c.currentTime;
    if (A.scheduledUntil < now + 0.02) {  // first chunk or underrun: restart with a jitter buffer
      if (A.scheduledUntil > 0) A.underruns++;
      A.scheduledUntil = now + JITTER_S;
    } else if (A.scheduledUntil - now > MAX_AHEAD_S) { A.dropped++; meter(); return; }  // context stalled
    const src = c.createBufferSource();
    src.buffer = ab; src.connect(gain); src.start(A.scheduledUntil);
    src.onended = () => { const i = sources.indexOf(src); if (i >= 0) sources.splice(i, 1); };
    sources.push(src);
    A.scheduledUntil += ab.duration;
    meter();
  };

  // ------------------------------------------------------------------ panel
  function rowId(key) { return "audio-row-" + key.replace(/[^A-Za-z0-9_-]/g, "_"); }
  function levelPct(db) { return Math.max(0, Math.min(100, (db + 60) / 60 * 100)); }

  function meter() {
    if (A.track == null) return;
    const row = document.querySelector(`#audio-list li[data-track="${A.track}"][data-agent="${CSS.escape(A.agent || "")}"]`);
    if (row) row.querySelector(".meter i").style.width = levelPct(A.levelDbfs).toFixed(0) + "%";
  }

  function render() {
    const box = $("audio-list"); if (!box || !dps.view) return;
    const rows = Object.values(dps.view.audio || {}).sort((a, b) => a.track_id - b.track_id || a.agent.localeCompare(b.agent));
    const keep = new Set(rows.map((r) => rowId(r.key)));
    for (const li of Array.from(box.children)) if (!keep.has(li.id)) li.remove();
    const now = Date.now() / 1000 + dps.serverOffsetS;
    for (const r of rows) {
      let li = $(rowId(r.key));
      if (!li) {
        li = document.createElement("li"); li.id = rowId(r.key);
        li.dataset.track = r.track_id; li.dataset.agent = r.agent; li.dataset.key = r.key;
        li.append(elt("span", { cls: "rx", title: "receiving" }), elt("span", { cls: "who" }),
          elt("span", { cls: "meter", title: "level" }, elt("i")),
          elt("button", { type: "button", cls: "listen-btn", text: "Listen", data: { track: r.track_id, agent: r.agent } }),
          elt("a", { cls: "wav", href: `/api/tracks/${encodeURIComponent(r.track_id)}/audio.wav?agent=${encodeURIComponent(r.agent)}`,
            download: "", title: "download the recent audio (WAV)", text: "WAV" }));
        li.querySelector(".listen-btn").onclick = () => {
          if (A.track === r.track_id && (A.agent == null || A.agent === r.agent)) stop(true); else listen(r.track_id, r.agent);
        };
        box.append(li);
      }
      const t = dps.view.tracks[String(r.track_id)];
      const spk = t && t.speaker ? t.speaker + (typeof t.speaker_score === "number" ? ` ${t.speaker_score.toFixed(2)}` : "")
        : r.speaker || "";
      const who = li.querySelector(".who");
      who.textContent = who.title = `#${r.track_id}${t ? "" : " (not on map)"} from ${r.agent}` +
        `${spk ? " - voice: " + spk : ""} - ${(r.rate_hz / 1000).toFixed(1)} kHz`;
      const receiving = r.rx_t != null && now - r.rx_t < RECEIVING_S;
      li.querySelector(".rx").className = "rx" + (receiving ? " on" : "");
      li.dataset.receiving = String(receiving);
      const mine = A.track === r.track_id && (A.agent == null || A.agent === r.agent);
      const b = li.querySelector(".listen-btn");
      b.textContent = mine ? "Stop" : "Listen"; b.classList.toggle("active", mine);
      li.classList.toggle("listening", mine);
      if (!mine) li.querySelector(".meter i").style.width = levelPct(receiving ? r.level_dbfs ?? -120 : -120).toFixed(0) + "%";
    }
    $("no-audio").hidden = rows.length > 0;
    const st = $("audio-state");
    st.textContent = A.track == null ? (A.detail ? `stopped: ${A.detail}` : "") :
      `#${A.track}: ${A.state}, ${A.chunks} chunks, sound ${A.contextState}`;
  }

  dps.onAudioView = (updates) => {
    if (updates && A.track != null) {
      for (const u of updates) {
        if (u.type === "track_del" && u.id === A.track) stop(false, "track deleted");
      }
    }
    render();
  };
  $("audio-mute").onchange = () => { if (gain) gain.gain.value = $("audio-mute").checked ? 0 : 1; };
  setInterval(render, 1000);
})();
