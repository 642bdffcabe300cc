// DPS monitoring station: plain JS + Canvas 2D, no external assets.
// State arrives over the WebSocket /ws as a snapshot, then batches of updates (see monitor/state.py,
// apply_update() there is the reference of applyUpdate() here). The map redraws on the next animation
// frame after any change; display lag = draw time - capture time t of each track drawn for the first time.
"use strict";

(function () {
  const TRAIL_MAX = 150, ROBOT_PATH_MAX = 600, LAG_KEEP = 2000;
  const dps = (window.dps = {
    view: null, connected: false, selected: null, role: "viewer", operator: null,
    lags: [], draws: 0, drawnT: {}, serverOffsetS: 0, rawOn: {}, lastCommandId: null,
    cam: { s: 40, ox: 0, oy: 0, fitted: false, userMoved: false },
    agentFlips: [], imagePane: {},
  });
  const TRACK_STALE_S = 1.5;  // the page's own check, beside the server's stale flag (track_stale_s)
  const $ = (id) => document.getElementById(id);
  // Every agent- or message-supplied string reaches the page as text: elements are built with elt(), never from
  // HTML strings (no innerHTML anywhere), and the Content-Security-Policy forbids inline script besides.
  function elt(tag, props, ...kids) {
    const el = document.createElement(tag);
    for (const k in props || {}) {
      if (k === "text") el.textContent = props[k];
      else if (k === "cls") el.className = props[k];
      else if (k === "data") Object.assign(el.dataset, props[k]);
      else el.setAttribute(k, props[k]);
    }
    for (const c of kids) if (c != null) el.append(c);  // strings become text nodes
    return el;
  }
  dps.elt = elt;
  const canvas = $("map"), ctx = canvas.getContext("2d");
  const nowS = () => (performance.timeOrigin + performance.now()) / 1000;
  let dirty = false, pendingLag = new Set(), recvT = {};

  // ------------------------------------------------------------------ state
  function applyUpdate(u) {
    const v = dps.view;
    switch (u.type) {
      case "track": {
        const key = String(u.data.id), old = v.tracks[key];
        let trail = old ? old.trail : [];
        if (u.trail_add) {
          trail.push(u.trail_add);
          if (trail.length > TRAIL_MAX) trail.splice(0, trail.length - TRAIL_MAX);
          if (u.robot) { v.robot_path.push(u.trail_add); if (v.robot_path.length > ROBOT_PATH_MAX) v.robot_path.shift(); }
        }
        v.tracks[key] = Object.assign({}, u.data, { trail });
        pendingLag.add(key); recvT[key] = nowS();
        break;
      }
      case "track_del":
        delete v.tracks[String(u.id)];
        if (u.last) { v.lost[String(u.id)] = u.last; const ks = Object.keys(v.lost); if (ks.length > 50) delete v.lost[ks[0]]; }
        break;
      case "meas": v.meas[u.data.agent] = u.data; renderToggles(); break;
      case "agent": v.agents[u.data.agent] = u.data; renderAgents(); break;
      case "event": v.events.push(u.data); if (v.events.length > 300) v.events.shift(); addEventRow(u.data); break;
      case "image": v.images[u.data.key] = u.data; renderImage(u.data); break;
      case "command": v.commands[u.data.request_id] = u.data; renderCommand(); auditSoon(); break;
      case "status": v.status = u.data; renderStatus(); break;
      case "health": v.health = u.data; renderHealth(); break;
      case "truth":
        if (!v.truth[u.data.source]) $("truth-toggle").hidden = false;
        v.truth[u.data.source] = u.data; break;
      case "audio": if (!v.audio) v.audio = {}; v.audio[u.data.key] = u.data; break;
      case "audio_del": for (const k of u.keys) if (v.audio) delete v.audio[k]; break;
      case "robot_pose":
        v.robot_pose = u.data;
        if (u.path_add) { v.robot_path.push(u.path_add); if (v.robot_path.length > ROBOT_PATH_MAX) v.robot_path.shift(); }
        break;
    }
  }

  function onSnapshot(data) {
    dps.view = data;
    for (const k in data.tracks) dps.drawnT[k] = data.tracks[k].t;  // old news: no display-lag sample
    if (!dps.cam.fitted) fit();
    $("site-name").textContent = data.site.name || "";
    $("robot-id").textContent = data.robot || "";
    renderToggles(); renderAgents(); renderStatus(); renderCommand(); renderHealth();
    $("truth-toggle").hidden = !Object.keys(data.truth || {}).length;
    $("events").replaceChildren(); data.events.forEach(addEventRow);
    Object.values(data.images).forEach(renderImage);
    if (dps.onAudioView) dps.onAudioView(null);
  }

  // ------------------------------------------------------------------ websocket
  function connect() {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
    ws.binaryType = "arraybuffer";  // binary frames = audio chunks of the track this page listens to (audio.js)
    dps.ws = ws;
    ws.onopen = () => { dps.connected = true; dps.wsOpens = (dps.wsOpens || 0) + 1; setText("st-ws", "page: live", "ok"); if (dps.onWsOpen) dps.onWsOpen(); };
    ws.onclose = () => {
      if (dps.ws !== ws) return;  // an older connection
      dps.connected = false; dps.ws = null;
      setText("st-ws", dps.mayView ? "page: disconnected" : "page: log in to see the site", "bad");
      if (dps.mayView) setTimeout(() => { if (!dps.ws) connect(); }, 1000);
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data !== "string") { if (dps.onAudioFrame) dps.onAudioFrame(ev.data); return; }
      const msg = JSON.parse(ev.data);
      if (msg.server_t) dps.serverOffsetS = msg.server_t - Date.now() / 1000;
      if (msg.type === "snapshot") onSnapshot(msg.data);
      else if (msg.type === "batch" && dps.view) {
        msg.updates.forEach(applyUpdate);
        if (dps.onAudioView && msg.updates.some((u) => AUDIO_UPDATES.has(u.type))) dps.onAudioView(msg.updates);
      } else if (msg.type === "listen" && dps.onListen) dps.onListen(msg);
      schedule();
    };
  }
  const AUDIO_UPDATES = new Set(["audio", "audio_del", "track_del"]);
  // the server drops a client silent for ws_idle_s: ping at the period it asks for (snapshot ws_ping_s)
  let lastPing = 0;
  setInterval(() => {
    const every = 1000 * ((dps.view && dps.view.ws_ping_s) || 20);
    if (Date.now() - lastPing >= every) { lastPing = Date.now(); dps.wsSend({ type: "ping" }); }
  }, 250);
  dps.wsSend = (obj) => { if (dps.ws && dps.ws.readyState === 1) dps.ws.send(JSON.stringify(obj)); };
  function schedule() { if (!dirty) { dirty = true; requestAnimationFrame(draw); } }

  // ------------------------------------------------------------------ map transform
  function resize() {
    // the canvas follows its box (window resize, health banner growing, side panel width); the site plan is
    // refitted unless the user zoomed or panned since the last fit (the Fit button refits and resets that)
    const r = canvas.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
    const W = Math.max(1, Math.round(r.width * dpr)), H = Math.max(1, Math.round(r.height * dpr));
    if (W === canvas.width && H === canvas.height && dps.cam.fitted) return;
    canvas.width = W; canvas.height = H;
    if (!dps.cam.fitted || !dps.cam.userMoved) fit();
    schedule();
  }
  function fit() {
    if (!dps.view) return;
    const [x0, y0, x1, y1] = dps.view.site.bounds, W = canvas.width, H = canvas.height;
    const s = Math.min(W / ((x1 - x0) * 1.1 || 1), H / ((y1 - y0) * 1.1 || 1));
    dps.cam = { s, ox: W / 2 - s * (x0 + x1) / 2, oy: H / 2 + s * (y0 + y1) / 2, fitted: true, userMoved: false };
    canvas.dataset.fitW = W; canvas.dataset.fitH = H;
    schedule();
  }
  const sx = (x) => dps.cam.ox + dps.cam.s * x;
  const sy = (y) => dps.cam.oy - dps.cam.s * y;       // site y up, screen y down
  const wx = (px) => (px - dps.cam.ox) / dps.cam.s;
  const wy = (py) => (dps.cam.oy - py) / dps.cam.s;
  dps.toScreen = (x, y) => { const dpr = window.devicePixelRatio || 1; return [sx(x) / dpr, sy(y) / dpr]; };

  // ------------------------------------------------------------------ drawing
  let frameStart = 0, placed = [], homeLabel = null;
  const serverNow = () => Date.now() / 1000 + dps.serverOffsetS;
  function draw() {
    dirty = false; frameStart = nowS(); placed = [];
    const v = dps.view, W = canvas.width, H = canvas.height, dpr = window.devicePixelRatio || 1;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#0e1114"; ctx.fillRect(0, 0, W, H);
    if (!v) return;
    drawGrid(W, H);
    homeLabel = null;
    drawSite(v.site);
    for (const agent in v.meas) if (dps.rawOn[agent]) drawMeas(v.meas[agent]);
    if ($("show-truth").checked) for (const src in v.truth) drawTruth(v.truth[src], dpr);
    const ghost = dps.selected == null ? null : v.lost[String(dps.selected)];
    if (ghost && !v.tracks[String(dps.selected)]) drawLost(ghost, dpr);
    if (v.robot_path.length > 1) polyline(v.robot_path, "rgba(120,170,255,0.55)", 2 * dpr, []);
    const tracks = Object.values(v.tracks);
    tracks.sort((a, b) => (a.entity === "robot") - (b.entity === "robot"));
    for (const t of tracks) drawTrack(t, dpr);
    if (v.robot_pose) {
      const near = tracks.some((t) => t.entity === "robot" && Math.hypot(t.x_m - v.robot_pose.x_m, t.y_m - v.robot_pose.y_m) < 0.5);
      drawRobotSelf(v.robot_pose, dpr, !near);
    }
    drawHead(v, dpr);
    if (homeLabel) placeLabel("home", homeLabel[0], homeLabel[1], "#78aaff", 11, [[-9 * dpr - 30 * dpr, 18 * dpr]]);
    // display lag: capture time t -> this frame drew the track (one sample per new track message)
    const now = nowS();
    for (const key of pendingLag) {
      const t = v.tracks[key];
      if (t && dps.drawnT[key] !== t.t) {
        dps.drawnT[key] = t.t;
        dps.lags.push({ id: t.id, t: t.t, drawn: now, lag_ms: 1000 * (now - t.t),
          recv_ms: recvT[key] ? 1000 * (recvT[key] - t.t) : null, draw_ms: 1000 * (nowS() - frameStart) });
      }
    }
    if (dps.lags.length > LAG_KEEP) dps.lags.splice(0, dps.lags.length - LAG_KEEP);
    pendingLag.clear();
    dps.draws++;
    canvas.dataset.tracks = JSON.stringify(tracks.map((t) => [t.id, +t.x_m.toFixed(3), +t.y_m.toFixed(3), t.status]));
    const info = {};
    for (const t of tracks) info[t.id] = { style: trackStyle(t), age_s: trackAge(t), label: t._label || "" };
    canvas.dataset.trackInfo = JSON.stringify(info);
    canvas.dataset.draws = dps.draws;
    if (dps.selected != null) renderSelected();
    $("st-tracks").textContent = "tracks: " + tracks.filter((t) => t.entity !== "robot").length;
  }

  function drawGrid(W, H) {
    const step = dps.cam.s >= 25 ? 1 : 5;
    ctx.strokeStyle = "#1a2027"; ctx.lineWidth = 1; ctx.beginPath();
    for (let x = Math.floor(wx(0) / step) * step; x <= wx(W); x += step) { ctx.moveTo(sx(x), 0); ctx.lineTo(sx(x), H); }
    for (let y = Math.floor(wy(H) / step) * step; y <= wy(0); y += step) { ctx.moveTo(0, sy(y)); ctx.lineTo(W, sy(y)); }
    ctx.stroke();
  }

  function drawSite(site) {
    const dpr = window.devicePixelRatio || 1;
    ctx.fillStyle = "rgba(150,120,80,0.55)"; ctx.strokeStyle = "#b89a6a"; ctx.lineWidth = 1 * dpr;
    for (const poly of site.boxes) {
      ctx.beginPath(); poly.forEach(([x, y], i) => (i ? ctx.lineTo(sx(x), sy(y)) : ctx.moveTo(sx(x), sy(y))));
      ctx.closePath(); ctx.fill(); ctx.stroke();
    }
    ctx.strokeStyle = "#c8d0d8"; ctx.lineWidth = 3 * dpr; ctx.lineCap = "round"; ctx.beginPath();
    for (const [x1, y1, x2, y2] of site.walls) { ctx.moveTo(sx(x1), sy(y1)); ctx.lineTo(sx(x2), sy(y2)); }
    ctx.stroke();
    const [bx0, by0, bx1, by1] = site.bounds, diag = Math.hypot(bx1 - bx0, by1 - by0);
    for (const s of site.sensors) {
      const r = s.range_m || 0.35 * diag, px = sx(s.x_m), py = sy(s.y_m);
      const omni = s.fov_rad >= 2 * Math.PI - 1e-6;
      if ($("show-fov").checked && s.fov_rad > 0 && !(omni && !s.range_m)) {
        ctx.fillStyle = "rgba(90,160,255,0.07)"; ctx.strokeStyle = "rgba(90,160,255,0.35)"; ctx.lineWidth = 1 * dpr;
        ctx.beginPath();
        if (s.fov_rad >= 2 * Math.PI - 1e-6) ctx.arc(sx(s.x_m), sy(s.y_m), r * dps.cam.s, 0, 2 * Math.PI);
        else {
          ctx.moveTo(sx(s.x_m), sy(s.y_m));
          ctx.arc(sx(s.x_m), sy(s.y_m), r * dps.cam.s, -(s.heading_rad + s.fov_rad / 2), -(s.heading_rad - s.fov_rad / 2));
          ctx.closePath();
        }
        ctx.fill(); ctx.stroke();
      }
      ctx.fillStyle = /mic|acoustic|audio|array/.test(s.kind + s.id) ? "#e9a23b" : "#4aa3ff";
      if (omni && !s.range_m) {  // omnidirectional sensor without a stated range: a ring says "sees all around"
        ctx.strokeStyle = ctx.fillStyle; ctx.lineWidth = 1 * dpr; ctx.setLineDash([2 * dpr, 3 * dpr]);
        ctx.beginPath(); ctx.arc(px, py, 16 * dpr, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
      }
      ctx.beginPath(); ctx.rect(px - 5 * dpr, py - 5 * dpr, 10 * dpr, 10 * dpr); ctx.fill();
      ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.5 * dpr; ctx.beginPath(); ctx.moveTo(px, py);
      ctx.lineTo(px + 14 * dpr * Math.cos(s.heading_rad), py - 14 * dpr * Math.sin(s.heading_rad)); ctx.stroke();
      placeLabel(s.id, px, py, "#9fc4ff", 11, [[8 * dpr, 14 * dpr]]);
    }
    if (site.home) {
      const [hx, hy] = site.home;
      ctx.strokeStyle = "#78aaff"; ctx.lineWidth = 1.5 * dpr; ctx.beginPath();
      ctx.arc(sx(hx), sy(hy), 7 * dpr, 0, 2 * Math.PI); ctx.stroke();
      homeLabel = [sx(hx), sy(hy)];  // placed after the tracks: they get the best spots
    }
  }

  function ellipse(x, y, e, stroke, fill, dash) {
    const [a, b, ang] = e;
    ctx.beginPath(); ctx.setLineDash(dash || []);
    ctx.ellipse(sx(x), sy(y), Math.max(a * dps.cam.s, 1), Math.max(b * dps.cam.s, 1), -ang, 0, 2 * Math.PI);
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    if (stroke) { ctx.strokeStyle = stroke; ctx.stroke(); }
    ctx.setLineDash([]);
  }

  function polyline(pts, color, width, dash) {
    ctx.beginPath(); ctx.setLineDash(dash); ctx.strokeStyle = color; ctx.lineWidth = width;
    pts.forEach(([x, y], i) => (i ? ctx.lineTo(sx(x), sy(y)) : ctx.moveTo(sx(x), sy(y))));
    ctx.stroke(); ctx.setLineDash([]);
  }

  function label(text, x, y, color, sizePx) {
    const dpr = window.devicePixelRatio || 1;
    ctx.font = `${sizePx * dpr}px system-ui, sans-serif`; ctx.fillStyle = color; ctx.fillText(text, x, y);
  }
  // A label near an anchor (ax, ay) at the first of a few offsets where it overlaps no label placed in this
  // frame (several things sit at the robot's home: home ring, robot track, the robot's own pose, sensors).
  function placeLabel(text, ax, ay, color, sizePx, pref) {
    const dpr = window.devicePixelRatio || 1, h = sizePx * dpr * 1.15;
    ctx.font = `${sizePx * dpr}px system-ui, sans-serif`;
    const w = ctx.measureText(text).width, g = 9 * dpr;
    const cands = (pref || []).concat([[g, -g / 2], [g, h + g / 2], [-g - w, -g / 2], [-g - w, h + g / 2],
      [g, -g / 2 - h], [g, h * 2 + g / 2], [-g - w, -g / 2 - h], [-g - w, h * 2 + g / 2], [-w / 2, -g - h], [-w / 2, h + g * 1.5]]);
    let best = cands[0];
    for (const c of cands) {
      const r = [ax + c[0], ay + c[1] - h, w, h];
      if (!placed.some((q) => r[0] < q[0] + q[2] && q[0] < r[0] + r[2] && r[1] < q[1] + q[3] && q[1] < r[1] + r[3])) { best = c; break; }
    }
    const x = ax + best[0], y = ay + best[1];
    placed.push([x, y - h, w, h]);
    ctx.fillStyle = color; ctx.fillText(text, x, y);
    return [x, y];
  }

  // How a track is drawn: "confirmed" (filled red), "tentative" (grey, dashed), "coasting" (amber, dashed and
  // hollow: no measurement lately, the position is a prediction), "stale" (grey, dotted and faded: not
  // republished by the fusion server for a while, e.g. it stopped; never drawn as confirmed), "robot".
  function trackStyle(t) {
    const stale = t.stale || serverNow() - t.rx_t > TRACK_STALE_S;
    if (stale) return "stale";
    if (t.entity === "robot") return "robot";
    if (t.status === "tentative" || t.status === "coasting") return t.status;
    return "confirmed";
  }
  // seconds since the track's last measurement, now (null when neither the fusion server nor the track says)
  function trackAge(t) {
    const since = Math.max(0, serverNow() - t.rx_t);
    return t.age_s == null ? (trackStyle(t) === "stale" ? since : null) : t.age_s + since;
  }
  dps.trackStyle = trackStyle; dps.trackAge = trackAge;
  const STYLE = {
    confirmed: { col: "#ff6a5a", trail: "rgba(255,106,90,0.55)", fill: "rgba(255,106,90,0.10)", dash: null, hollow: false, alpha: 1 },
    tentative: { col: "#9aa4ae", trail: "rgba(154,164,174,0.5)", fill: null, dash: [5, 4], hollow: true, alpha: 1 },
    coasting: { col: "#e0a34a", trail: "rgba(224,163,74,0.45)", fill: null, dash: [7, 5], hollow: true, alpha: 0.8 },
    stale: { col: "#8a8f96", trail: "rgba(138,143,150,0.35)", fill: null, dash: [2, 4], hollow: true, alpha: 0.5 },
    robot: { col: "#78aaff", trail: null, fill: "rgba(120,170,255,0.10)", dash: null, hollow: false, alpha: 1 },
  };
  function trackColour(t) { return STYLE[trackStyle(t)].col; }

  function drawTrack(t, dpr) {
    const style = trackStyle(t), st = STYLE[style], col = st.col, px = sx(t.x_m), py = sy(t.y_m), sel = dps.selected === t.id;
    const tentative = st.hollow, dash = st.dash ? st.dash.map((d) => d * dpr) : null;
    ctx.globalAlpha = st.alpha;
    if ($("show-trails").checked && t.entity !== "robot" && t.trail.length > 1)
      polyline(t.trail, st.trail || "rgba(255,106,90,0.55)", 1.5 * dpr, dash || []);
    ctx.lineWidth = (sel ? 2.5 : 1.5) * dpr;
    ellipse(t.x_m, t.y_m, t.ellipse, col, st.fill, dash);
    if (t.entity === "robot") {
      const h = t.heading_rad || 0, r = 11 * dpr;
      ctx.fillStyle = col; ctx.beginPath();
      ctx.moveTo(px + r * Math.cos(h), py - r * Math.sin(h));
      ctx.lineTo(px + r * Math.cos(h + 2.5), py - r * Math.sin(h + 2.5));
      ctx.lineTo(px + r * Math.cos(h - 2.5), py - r * Math.sin(h - 2.5));
      ctx.closePath(); ctx.fill();
    } else {
      ctx.beginPath(); ctx.arc(px, py, 5 * dpr, 0, 2 * Math.PI);
      if (tentative) { ctx.strokeStyle = col; ctx.stroke(); } else { ctx.fillStyle = col; ctx.fill(); }
    }
    if (sel) { ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.5 * dpr; ctx.beginPath(); ctx.arc(px, py, 12 * dpr, 0, 2 * Math.PI); ctx.stroke(); }
    const age = trackAge(t), ageTxt = age == null ? "" : ` ${age < 10 ? age.toFixed(1) : Math.round(age)} s`;
    const word = style === "coasting" ? " coasting" : style === "stale" ? " stale" : "";
    const name = (t.entity === "robot" ? `robot #${t.id}` : `#${t.id}${t.status === "tentative" ? "?" : ""}`) + word + ageTxt;
    t._label = name;
    const [lx, ly] = placeLabel(name, px, py, col, 12);
    (t.colours || []).forEach((c, i) => {
      ctx.fillStyle = `rgb(${c[0]},${c[1]},${c[2]})`; ctx.fillRect(lx + i * 11 * dpr, ly + 4 * dpr, 10 * dpr, 8 * dpr);
      ctx.strokeStyle = "#000"; ctx.lineWidth = 1; ctx.strokeRect(lx + i * 11 * dpr, ly + 4 * dpr, 10 * dpr, 8 * dpr);
    });
    if (t.speaker) {
      const sc = typeof t.speaker_score === "number" ? ` ${t.speaker_score.toFixed(2)}` : "";
      label(`voice: ${t.speaker}${sc}`, lx, ly + 24 * dpr, "#e9c46a", 11);
      placed.push([lx, ly + 12 * dpr, 90 * dpr, 14 * dpr]);
    }
    if ((t.colours || []).length) placed.push([lx, ly + 4 * dpr, 33 * dpr, 8 * dpr]);
    ctx.globalAlpha = 1;
  }

  function drawLost(t, dpr) {
    // a selected track that has ended: its trail dashed and a cross at its last position
    if (t.trail.length > 1) polyline(t.trail, "rgba(200,200,200,0.6)", 1.5 * dpr, [4 * dpr, 4 * dpr]);
    const px = sx(t.x_m), py = sy(t.y_m), r = 7 * dpr;
    ctx.strokeStyle = "#ddd"; ctx.lineWidth = 2 * dpr; ctx.beginPath();
    ctx.moveTo(px - r, py - r); ctx.lineTo(px + r, py + r); ctx.moveTo(px - r, py + r); ctx.lineTo(px + r, py - r); ctx.stroke();
    placeLabel(`#${t.id} lost`, px, py, "#ddd", 12);
  }

  function drawTruth(g, dpr) {
    // simulator ground truth: a thin cross per object (people green, robot blue, boxes tan)
    const col = { person: "#7fe0a0", robot: "#9cc0ff", box: "#d8b784" };
    for (const o of g.objects) {
      const px = sx(o.x_m), py = sy(o.y_m), r = 6 * dpr;
      ctx.strokeStyle = col[o.kind] || "#ccc"; ctx.lineWidth = 1 * dpr; ctx.beginPath();
      ctx.moveTo(px - r, py - r); ctx.lineTo(px + r, py + r); ctx.moveTo(px - r, py + r); ctx.lineTo(px + r, py - r);
      ctx.stroke(); placeLabel(o.id, px, py, col[o.kind] || "#ccc", 10, [[7 * dpr, 12 * dpr]]);
    }
  }

  function drawRobotSelf(p, dpr, withLabel) {
    // the robot's own estimate (odometry corrected by fusion): an outline; the fused robot track is filled
    const px = sx(p.x_m), py = sy(p.y_m), h = p.heading_rad, r = 12 * dpr;
    ctx.strokeStyle = "#b9d2ff"; ctx.lineWidth = 1.5 * dpr; ctx.beginPath();
    ctx.moveTo(px + r * Math.cos(h), py - r * Math.sin(h));
    ctx.lineTo(px + r * Math.cos(h + 2.5), py - r * Math.sin(h + 2.5));
    ctx.lineTo(px + r * Math.cos(h - 2.5), py - r * Math.sin(h - 2.5));
    ctx.closePath(); ctx.stroke();
    if (withLabel) placeLabel(`${p.agent} (self)`, px, py, "#b9d2ff", 11, [[10 * dpr, 18 * dpr]]);
    canvas.dataset.robotPose = JSON.stringify([+p.x_m.toFixed(3), +p.y_m.toFixed(3), +h.toFixed(3)]);
  }

  // The robot's head (its status extra.head): the head camera's field of view as a wedge from the robot, and a ray
  // toward each person it hears speaking.
  function drawHead(v, dpr) {
    const row = v.agents && v.agents[v.robot || "robot"], h = row && row.head, p = v.robot_pose;
    if (!h || !p) { delete canvas.dataset.head; return; }
    const R = 2.5, rad = Math.PI / 180, a0 = (h.heading_site_deg - h.hfov_deg / 2) * rad;
    ctx.fillStyle = "rgba(255,209,102,0.13)"; ctx.strokeStyle = "rgba(255,209,102,0.6)"; ctx.lineWidth = 1 * dpr;
    ctx.beginPath(); ctx.moveTo(sx(p.x_m), sy(p.y_m));
    for (let k = 0; k <= 16; k++) {
      const a = a0 + (k / 16) * h.hfov_deg * rad;
      ctx.lineTo(sx(p.x_m + R * Math.cos(a)), sy(p.y_m + R * Math.sin(a)));
    }
    ctx.closePath(); ctx.fill(); ctx.stroke();
    ctx.strokeStyle = "#ffd166"; ctx.lineWidth = 2 * dpr;
    for (const b of h.speaking_site_deg || []) {
      const ex = p.x_m + 1.3 * R * Math.cos(b * rad), ey = p.y_m + 1.3 * R * Math.sin(b * rad);
      ctx.beginPath(); ctx.moveTo(sx(p.x_m), sy(p.y_m)); ctx.lineTo(sx(ex), sy(ey)); ctx.stroke();
      placeLabel("speaking", sx(ex), sy(ey), "#ffd166", 11, [[6 * dpr, -6 * dpr]]);
    }
    canvas.dataset.head = JSON.stringify({ heading_deg: h.heading_site_deg, hfov_deg: h.hfov_deg,
      speaking_deg: h.speaking_site_deg || [] });
  }

  function drawMeas(m) {
    const dpr = window.devicePixelRatio || 1, [sxm, sym, sh] = m.sensor;
    const [bx0, by0, bx1, by1] = dps.view.site.bounds, L = 1.5 * Math.hypot(bx1 - bx0, by1 - by0);
    for (const d of m.detections) {
      if (d.kind === "bearing") {
        const a = d.angle_site_rad, w = Math.min(d.sigma_rad * 1.96, 0.6);
        ctx.fillStyle = "rgba(233,162,59,0.10)"; ctx.beginPath(); ctx.moveTo(sx(sxm), sy(sym));
        ctx.arc(sx(sxm), sy(sym), L * dps.cam.s, -(a + w), -(a - w)); ctx.closePath(); ctx.fill();
        ctx.strokeStyle = "rgba(233,162,59,0.85)"; ctx.lineWidth = 1.2 * dpr; ctx.beginPath();
        ctx.moveTo(sx(sxm), sy(sym)); ctx.lineTo(sx(sxm + L * Math.cos(a)), sy(sym + L * Math.sin(a))); ctx.stroke();
      } else {
        ctx.lineWidth = 1 * dpr;
        ellipse(d.x_m, d.y_m, d.ellipse, "rgba(120,220,160,0.8)", null, [3 * dpr, 3 * dpr]);
        ctx.fillStyle = "rgb(120,220,160)"; ctx.beginPath(); ctx.arc(sx(d.x_m), sy(d.y_m), 2.5 * dpr, 0, 2 * Math.PI); ctx.fill();
      }
    }
  }

  // ------------------------------------------------------------------ zoom, pan, select
  let drag = null;
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const dpr = window.devicePixelRatio || 1, px = e.offsetX * dpr, py = e.offsetY * dpr;
    const k = Math.exp(-e.deltaY * 0.0015), x = wx(px), y = wy(py);
    dps.cam.s = Math.min(Math.max(dps.cam.s * k, 2), 2000);
    dps.cam.ox = px - dps.cam.s * x; dps.cam.oy = py + dps.cam.s * y; dps.cam.userMoved = true; schedule();
  }, { passive: false });
  canvas.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY, moved: false }; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    const dpr = window.devicePixelRatio || 1, dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 2) { drag.moved = true; canvas.classList.add("dragging"); }
    if (drag.moved) { dps.cam.ox += dx * dpr; dps.cam.oy += dy * dpr; drag.x = e.clientX; drag.y = e.clientY; dps.cam.userMoved = true; schedule(); }
  });
  window.addEventListener("mouseup", (e) => {
    if (drag && !drag.moved && e.target === canvas) pick(e.offsetX, e.offsetY);
    drag = null; canvas.classList.remove("dragging");
  });
  function pick(ox, oy) {
    if (!dps.view) return;
    const dpr = window.devicePixelRatio || 1; let best = null, bd = 18 * dpr;
    for (const t of Object.values(dps.view.tracks)) {
      const d = Math.hypot(sx(t.x_m) - ox * dpr, sy(t.y_m) - oy * dpr);
      if (d < bd && t.entity !== "robot") { bd = d; best = t.id; }
    }
    select(best, false);
  }
  function select(id, centre) {
    dps.selected = id;
    const t = id == null ? null : dps.view.tracks[String(id)] || dps.view.lost[String(id)];
    if (t && centre) { dps.cam.ox = canvas.width / 2 - dps.cam.s * t.x_m; dps.cam.oy = canvas.height / 2 + dps.cam.s * t.y_m; dps.cam.userMoved = true; }
    renderSelected();
    schedule();
  }
  dps.select = select;
  function renderSelected() {
    const id = dps.selected, t = id == null || !dps.view ? null : dps.view.tracks[String(id)];
    const lost = id == null || !dps.view ? null : dps.view.lost[String(id)];
    let txt = "no track selected";
    if (id != null && !t) txt = lost ? `track #${id} lost at ${lost.x_m.toFixed(2)}, ${lost.y_m.toFixed(2)} m ` +
      `(${new Date(lost.t * 1000).toLocaleTimeString()})` : `track #${id}: no data`;
    else if (t) {
      const v = Math.hypot(t.vx_mps, t.vy_mps), who = t.speaker ? `, voice ${t.speaker}` : "";
      const age = trackAge(t), style = trackStyle(t);
      txt = `selected #${id} (${style === "stale" ? "stale, last " + t.status : t.status}${age == null ? "" : ", " + age.toFixed(1) + " s since measured"}) at ${t.x_m.toFixed(2)}, ${t.y_m.toFixed(2)} m, ${v.toFixed(2)} m/s, ` +
        `95% ${t.ellipse[0].toFixed(2)} x ${t.ellipse[1].toFixed(2)} m${who}, from ${(t.sources || []).join("+") || "?"}`;
    }
    $("selected-info").textContent = txt;
  }
  $("fit-btn").onclick = () => { dps.cam.userMoved = false; fit(); };
  $("show-trails").onchange = schedule; $("show-fov").onchange = schedule; $("show-truth").onchange = schedule;

  // ------------------------------------------------------------------ panels
  function setText(id, text, cls) { const el = $(id); el.textContent = text; el.className = cls || ""; }
  function renderToggles() {
    const box = $("sensor-toggles"), agents = Object.keys(dps.view.meas).sort();
    if (box.dataset.agents === agents.join(",")) return;
    box.dataset.agents = agents.join(","); box.replaceChildren();
    for (const a of agents) {
      const l = document.createElement("label"), c = document.createElement("input");
      c.type = "checkbox"; c.checked = !!dps.rawOn[a]; c.dataset.agent = a; c.id = "raw-" + a;
      c.onchange = () => { dps.rawOn[a] = c.checked; schedule(); };
      l.append(c, " " + a); box.append(l);
    }
  }
  function fmtAge(s) { return s == null ? "-" : s < 10 ? s.toFixed(1) + " s" : s < 120 ? Math.round(s) + " s" : Math.round(s / 60) + " min"; }
  // One row per agent: online/offline comes from the server (state.py: status age + liveliness); the lifecycle
  // state (starting/ready/degraded/failed) and its reason from the agent's own status.
  function agentClass(a) {
    if (a.state === "failed") return "failed";
    if (a.online === false) return "offline";
    if (a.online == null) return "unknown";
    if (a.state === "degraded" || a.state === "starting") return a.state;
    return "online";
  }
  function fmtMs(v) { return v == null ? "-" : v < 1000 ? v.toFixed(0) : (v / 1000).toFixed(1) + "k"; }
  function renderAgents() {
    if (!dps.view) return;
    const tb = document.querySelector("#agents tbody"), now = serverNow();
    const rows = Object.values(dps.view.agents).sort((a, b) => a.agent.localeCompare(b.agent));
    // rows are updated in place (a guard's click or text selection survives the 1 Hz refresh)
    const want = [];
    for (const a of rows) {
      const cls = agentClass(a);
      const prev = prevOnline[a.agent];
      if (prev !== undefined && prev !== a.online) dps.agentFlips.push({ agent: a.agent, online: a.online, t: Date.now() / 1000 });
      prevOnline[a.agent] = a.online;
      let tr = agentEls[a.agent];
      if (!tr) { tr = agentEls[a.agent] = document.createElement("tr"); tr.dataset.agent = a.agent; }
      tr.className = cls + (a.online === false ? " offline" : ""); tr.dataset.online = String(a.online);
      tr.dataset.state = a.state || ""; tr.dataset.display = cls;
      const rej = Object.entries(a.rejected || {}).filter(([, n]) => n > 0).map(([k, n]) => `${k}: ${n}`).join(", ");
      const clock = a.clock_offset_s == null ? "-" : `${(1000 * a.clock_offset_s).toFixed(1)} ms ${a.clock_synced ? "sync" : "UNSYNCED"}`;
      const word = a.state === "failed" ? "failed" : a.online === false ? "offline" : a.online == null ? "no status" : (a.state || "online");
      const lat = a.capture_latency_ms ? `${fmtMs(a.capture_latency_ms.p50)} / ${fmtMs(a.capture_latency_ms.p95)} ms` : "-";
      const drops = [a.dropped_frames ? `${a.dropped_frames} fr` : "", a.dropped_blocks ? `${a.dropped_blocks} bl` : ""].filter(Boolean).join(", ") || "0";
      tr.title = a.role ? `${a.agent}: ${a.role}` : a.agent;
      const cells = [cls, String(a.agent), word,
        fmtAge(a.last_status_rx_t != null ? now - a.last_status_rx_t : a.last_rx_t == null ? null : now - a.last_rx_t),
        `${Number(a.rate_hz).toFixed(1)} Hz`, lat, drops, clock, rej || "0"];
      const key = JSON.stringify(cells);
      if (tr._key !== key) {
        tr.replaceChildren(elt("td", {}, elt("span", { cls: "dot " + cls, title: cls })),
          ...cells.slice(1).map((c, i) => elt("td", i === 1 ? { cls: "st", text: c } : { text: c })));
        tr._key = key;
      }
      want.push(tr);
      const showReason = !!(a.reason && a.state !== "ready");
      tr.classList.toggle("has-reason", showReason);
      if (showReason) {
        let r = reasonEls[a.agent];
        if (!r) { r = reasonEls[a.agent] = document.createElement("tr"); r.className = "reason"; r.dataset.reasonOf = a.agent; }
        if (r._key !== a.reason) { r.replaceChildren(elt("td"), elt("td", { colspan: "8", text: a.reason })); r._key = a.reason; }
        want.push(r);
      }
    }
    const have = Array.from(tb.children);
    if (have.length !== want.length || have.some((el, i) => el !== want[i])) {
      for (const el of have) if (!want.includes(el)) el.remove();
      want.forEach((el, i) => { if (tb.children[i] !== el) tb.insertBefore(el, tb.children[i] || null); });
    }
  }
  const agentEls = {}, reasonEls = {};
  const prevOnline = {};
  // Problems in words, worst first (state.py / health.py): the banner under the top bar.
  function renderHealth() {
    if (!dps.view) return;
    const box = $("health"), items = dps.view.health || [];
    box.replaceChildren();
    box.dataset.count = items.length; box.dataset.worst = items.length ? items[0].level : "ok";
    if (!items.length) {
      const s = document.createElement("span"); s.className = "h-ok";
      s.textContent = Object.keys(dps.view.agents).length ? "all agents working" : "no agent heard yet";
      box.append(s);
    }
    for (const it of items) {
      const s = document.createElement("span"); s.className = "h-item " + it.level;
      s.dataset.agent = it.agent; s.dataset.kind = it.kind; s.textContent = it.text;
      box.append(s);
    }
  }
  function addEventRow(e) {
    const li = document.createElement("li"), tm = new Date(e.t * 1000).toLocaleTimeString();
    li.dataset.trackId = e.track_id == null ? "" : e.track_id; li.dataset.kind = e.kind;
    li.append(elt("span", { cls: "tm", text: tm }), elt("span", { cls: "k", text: String(e.kind) }),
      (e.track_id == null ? "" : `#${e.track_id} `) + String(e.text || ""));
    li.onclick = () => { if (e.track_id != null) select(e.track_id, true); };
    const ol = $("events"); ol.prepend(li);
    while (ol.children.length > 300) ol.lastChild.remove();
  }
  // The event history (GET /api/events, SQLite on the monitor's disk): newest first, by kind and time, each
  // event linked to the recording (dps record's MCAP file) that covers its time when there is one.
  async function loadHistory() {
    const q = new URLSearchParams({ limit: "200" });
    const kind = $("history-kind").value, since = $("history-since").value, until = $("history-until").value;
    if (kind) q.set("kind", kind);
    if (since) q.set("since", String(new Date(since).getTime() / 1000));
    if (until) q.set("until", String(new Date(until).getTime() / 1000));
    const state = $("history-state");
    state.textContent = "loading...";
    let body;
    try {
      const r = await fetch("/api/events?" + q.toString(), { credentials: "same-origin", cache: "no-store" });
      if (!r.ok) { state.textContent = `history unavailable (HTTP ${r.status})`; return; }
      body = await r.json();
    } catch (err) { state.textContent = "history unavailable (no connection)"; return; }
    const sel = $("history-kind"), cur = sel.value;
    sel.replaceChildren(elt("option", { value: "", text: "every kind" }),
      ...body.kinds.map((k) => elt("option", { value: String(k), text: String(k) })));
    sel.value = cur;
    const ol = $("history-list");
    ol.replaceChildren();
    for (const e of body.items.slice().reverse()) {
      const li = elt("li", { data: { kind: String(e.kind), trackId: e.track_id == null ? "" : String(e.track_id) } },
        elt("span", { cls: "tm", text: new Date(e.t * 1000).toLocaleString() }),
        elt("span", { cls: "k", text: String(e.kind) }),
        (e.track_id == null ? "" : `#${e.track_id} `) + String(e.text || ""));
      if (e.recording) {
        li.append(" ", elt("a", { cls: "rec", href: "/api/recordings/" + encodeURIComponent(e.recording.file),
          download: String(e.recording.file), title: `${e.recording.file}, ${e.recording.offset_s} s into the file`,
          text: `recording +${e.recording.offset_s} s` }));
      }
      ol.append(li);
    }
    state.textContent = body.items.length ? `${body.items.length} events` + (body.stored ? "" : " (in memory only)")
      : "no event";
  }
  dps.loadHistory = loadHistory;
  $("history-form").addEventListener("submit", (ev) => { ev.preventDefault(); loadHistory(); });
  $("history").addEventListener("toggle", () => { if ($("history").open) loadHistory(); });
  // One figure per (agent, kind): robot close-ups first, then camera thumbnails / foregrounds.
  const KIND_ORDER = { closeup: 0, thumbnail: 1, foreground: 2 };
  // A camera's SVA image is frame | foreground | history side by side (attrs.panels): one pane at a time with
  // buttons to switch; a click on any image opens it large (the lightbox), Escape or a click closes it.
  const PANE_MAX_H_PX = 190;  // an image tile never pushes the agents and events far down
  function renderImage(img) {
    const box = $("images"), id = "fig-" + img.key.replace(/[^A-Za-z0-9_-]/g, "_");
    const panels = Array.isArray(img.attrs && img.attrs.panels) && img.attrs.panels.length > 1 ? img.attrs.panels.map(String) : null;
    let fig = document.getElementById(id);
    if (!fig) {
      fig = document.createElement("figure"); fig.id = id; fig.dataset.key = img.key; fig.dataset.kind = img.kind;
      fig.dataset.order = (KIND_ORDER[img.kind] ?? 9) + ":" + img.key;
      fig.append(elt("div", { cls: "pane-view" }, elt("img", { alt: `${img.kind} from ${img.agent}` })),
        elt("div", { cls: "panes" }), elt("figcaption"));
      const after = Array.from(box.querySelectorAll("figure")).find((f) => f.dataset.order > fig.dataset.order);
      box.insertBefore(fig, after || null);
      const none = $("no-images"); if (none) none.remove();
      fig.querySelector(".pane-view").onclick = () => openLightbox(img.key);
    }
    const el = fig.querySelector("img"), view = fig.querySelector(".pane-view"), bar = fig.querySelector(".panes");
    el.src = img.url; el.dataset.seq = img.seq;
    const n = panels ? panels.length : 1, w = img.width || 4, h = img.height || 3;
    let k = panels ? (dps.imagePane[img.key] ?? 0) : 0;
    if (k >= n) k = 0;
    fig.dataset.panes = n; fig.dataset.pane = panels ? panels[k] : "";
    view.style.aspectRatio = `${w / n} / ${h}`;
    view.style.width = `min(100%, ${Math.round(PANE_MAX_H_PX * (w / n) / h)}px)`; view.style.margin = "0 auto";
    el.style.width = `${100 * n}%`; el.style.left = `${-100 * k}%`;
    if (bar.dataset.panels !== String(panels)) {
      bar.dataset.panels = String(panels); bar.replaceChildren();
      (panels || []).forEach((name, i) => {
        const b = document.createElement("button"); b.type = "button"; b.textContent = name; b.dataset.pane = name;
        b.onclick = () => { dps.imagePane[img.key] = i; renderImage(dps.view.images[img.key]); };
        bar.append(b);
      });
    }
    bar.querySelectorAll("button").forEach((b, i) => b.classList.toggle("active", i === k));
    const score = img.score == null ? "" : ` match ${Number(img.score).toFixed(2)}`;
    const what = img.kind === "closeup" ? "close-up" : img.kind;
    fig.querySelector("figcaption").textContent = `${img.agent} ${what} ${new Date(img.t * 1000).toLocaleTimeString()}` +
      `${img.track_id != null ? " #" + img.track_id : ""}${score}`;
    const lb = $("lightbox");
    if (!lb.hidden && lb.dataset.key === img.key) openLightbox(img.key);
  }
  function openLightbox(key) {
    const img = dps.view && dps.view.images[key], lb = $("lightbox");
    if (!img) return;
    lb.dataset.key = key; lb.hidden = false;
    const el = lb.querySelector("img"), w = img.width || 640, h = img.height || 480;
    const k = Math.min(0.96 * window.innerWidth / w, 0.84 * window.innerHeight / h);  // as large as the window allows
    el.src = img.url; el.style.width = `${Math.round(w * k)}px`; el.style.height = `${Math.round(h * k)}px`;
    const panels = img.attrs && Array.isArray(img.attrs.panels) ? " (" + img.attrs.panels.join(" | ") + ")" : "";
    lb.querySelector("figcaption").textContent = `${img.agent} ${img.kind}${panels} ${new Date(img.t * 1000).toLocaleTimeString()}`;
  }
  dps.openLightbox = openLightbox;
  $("lightbox").onclick = () => { $("lightbox").hidden = true; };
  window.addEventListener("keydown", (e) => { if (e.key === "Escape") $("lightbox").hidden = true; });
  function renderCommand() {
    // the latest command sent to the robot (from any operator's browser), with its state until done/failed
    if (!dps.view) return;
    const cs = Object.values(dps.view.commands);
    if (!cs.length) return;
    const c = cs.reduce((a, b) => (b.t > a.t ? b : a));
    const el = $("cmd-state");
    const pct = c.state === "running" && c.progress ? ` ${(100 * c.progress).toFixed(0)} %` : "";
    const who = c.operator && c.operator !== "?" ? ` by ${c.operator}` : "";
    el.textContent = `${c.action}${who} (${c.request_id.slice(0, 8)}): ${c.state}${pct}${c.detail ? " - " + c.detail : ""}`;
    el.className = "cmd-state " + c.state; el.dataset.state = c.state; el.dataset.requestId = c.request_id;
  }
  function pct(arr, q) { if (!arr.length) return null; const s = arr.slice().sort((a, b) => a - b); return s[Math.min(s.length - 1, Math.floor(q * s.length))]; }
  dps.lagStats = () => { const l = dps.lags.map((x) => x.lag_ms); return { n: l.length, p50: pct(l, 0.5), p95: pct(l, 0.95) }; };
  function renderStatus() {
    if (!dps.view) return;
    const s = dps.view.status;
    setText("st-bus", s.bus_connected ? "bus: connected" : "bus: DISCONNECTED", s.bus_connected ? "ok" : "bad");
    // fusion server health from its AgentStatus: stream rates (pub:/sub:<Type>) and any *latency* number in extra
    const f = s.fusion || {}, rates = f.rates_hz || {}, ex = f.extra || {};
    const rin = rates["sub:Measurement"], rout = rates["pub:Track"];
    const parts = [];
    if (rin != null) parts.push(`in ${Number(rin).toFixed(0)} meas/s`);
    if (rout != null) parts.push(`out ${Number(rout).toFixed(0)} tracks/s`);
    // fusion_server/service.py: latency_ms = {p50, p90, p99, max, n} (arrival -> publication), live_tracks, too_late
    const lat = ex.latency_ms;
    if (lat && typeof lat === "object" && lat.p50 != null) parts.push(`latency p50 ${lat.p50.toFixed(1)} / p99 ${lat.p99.toFixed(1)} ms`);
    else if (typeof lat === "number") parts.push(`latency ${lat.toFixed(1)} ms`);
    if (ex.live_tracks != null) parts.push(`${ex.live_tracks} live`);
    if (ex.too_late) parts.push(`${ex.too_late} too late`);
    const fname = !f.agent ? "fusion" : f.agent === "fusion" ? "fusion" : `fusion (${f.agent})`;
    setText("st-fusion", f.agent ? `${fname}: ${parts.join(", ") || "up"}` : "fusion: no status");
    setText("st-lat", s.track_latency_ms_p50 == null ? "track latency: -" : `track in ${s.track_rate_hz.toFixed(1)} Hz, latency p50 ${s.track_latency_ms_p50.toFixed(1)} ms`);
    // the monitor's own rules (state.py, audio.py) and the payloads its bus node's codec refused ("bus ...")
    const rej = Object.entries(s.rejected || {}).concat(Object.entries(s.bus_rejected || {}).map(([k, n]) => ["bus " + k, n]))
      .map(([k, n]) => `${k} ${n}`).join(", ");
    $("st-rej").textContent = rej ? "rejected: " + rej : "";
  }
  setInterval(() => {
    renderAgents(); schedule();  // ages in the table and on the map labels
    const st = dps.lagStats();
    if (st.n) setText("st-lag", `display lag p50 ${st.p50.toFixed(0)} ms, p95 ${st.p95.toFixed(0)} ms`, st.p95 <= 100 ? "ok" : "bad");
  }, 1000);

  // ------------------------------------------------------------------ login, robot commands
  // The session is an HttpOnly cookie the page never sees; its CSRF token is kept in memory only and sent as
  // X-CSRF-Token with every state-changing request.
  dps.csrf = null;
  async function whoami() {
    const r = await fetch("/api/whoami", { credentials: "same-origin" });
    const j = await r.json();
    dps.role = j.role; dps.operator = j.name || null; dps.csrf = j.csrf || null; dps.mayView = j.may_view !== false;
    if (dps.mayView && !dps.ws) connect();
    else if (!dps.mayView && dps.ws) dps.ws.close();  // logged out of a site that needs a login to be seen
    const b = $("role-badge"); b.textContent = j.name ? `${j.role} ${j.name}` : "viewer"; b.className = "badge " + j.role;
    $("robot-panel").classList.toggle("locked", j.role !== "operator");
    const inn = !!j.name;
    $("logout-btn").hidden = !inn; $("login-name").hidden = inn; $("login-password").hidden = inn; $("login-btn").hidden = inn;
    $("audit-panel").hidden = j.role !== "operator";
    if (j.role === "operator") loadAudit();
    return j;
  }
  const post = (url, body) => fetch(url, {
    method: "POST", credentials: "same-origin",
    headers: Object.assign({ "Content-Type": "application/json" }, dps.csrf ? { "X-CSRF-Token": dps.csrf } : {}),
    body: JSON.stringify(body || {}),
  });
  $("login-form").onsubmit = async (e) => {
    e.preventDefault();
    const name = $("login-name").value.trim(), password = $("login-password").value;
    $("login-password").value = "";
    let r;
    try { r = await post("/api/login", { name, password }); } catch (err) { showCmd("login: network error", "error"); return; }
    const j = await r.json().catch(() => ({}));
    if (!r.ok) { showCmd(`login refused: ${j.detail || r.status}`, "refused"); return; }
    await whoami();
  };
  $("logout-btn").onclick = async () => { await post("/api/logout").catch(() => null); await whoami(); };
  function showCmd(text, cls) { const el = $("cmd-state"); el.textContent = text; el.className = "cmd-state " + cls; el.dataset.state = cls; }
  // the audit log (operators): reloaded after every command update, at most every 0.5 s
  let auditTimer = null;
  async function loadAudit() {
    auditTimer = null;
    if (dps.role !== "operator") return;
    const r = await fetch("/api/audit?limit=50", { credentials: "same-origin" }).catch(() => null);
    if (!r || !r.ok) return;
    const items = (await r.json()).items || [];
    const ol = $("audit");
    ol.replaceChildren(...items.slice().reverse().map((a) => {
      const tm = new Date(a.t * 1000).toLocaleTimeString();
      const what = a.action ? `${a.action}${a.args && Object.keys(a.args).length ? " " + JSON.stringify(a.args) : ""}` : "(no command)";
      const res = a.result === "refused" && a.refused ? `refused: ${a.refused}` : `${a.result || "?"}${a.detail ? ": " + a.detail : ""}`;
      return elt("li", { data: { result: String(a.result || ""), requestId: String(a.request_id || "") } },
        elt("span", { cls: "tm", text: tm }), elt("span", { cls: "k", text: String(a.operator || "anonymous") }),
        `${what} -> ${res}`);
    }));
  }
  dps.loadAudit = loadAudit;
  function auditSoon() { if (dps.role === "operator" && !auditTimer) auditTimer = setTimeout(loadAudit, 500); }

  async function sendCommand(action, args) {
    if (action === "goto_track" || action === "verify_voice") {
      const t = dps.selected == null ? null : dps.view.tracks[String(dps.selected)];
      if (!t) { showCmd("select a track on the map first", "error"); return; }
      args = { track_id: t.id };
    }
    showCmd(`${action}: sending`, "sent");
    let r;
    try {
      r = await post("/api/robot/command", { action, args: args || {} });
    } catch (err) { showCmd(`${action}: network error`, "error"); return; }
    const j = await r.json().catch(() => ({}));
    auditSoon();
    if (r.status === 403) {
      showCmd(`${action}: refused - ${j.detail || "operator login required"}`, "refused");
      if (dps.role === "operator") whoami();  // the session may have ended
      return;
    }
    if (!r.ok) { showCmd(`${action}: error ${r.status} ${j.detail || ""}`, "error"); return; }
    dps.lastCommandId = j.request_id;
    if (dps.view.commands[j.request_id]) renderCommand(); else showCmd(`${action} by ${j.operator}: sent`, "sent");
  }
  dps.sendCommand = sendCommand;
  document.querySelectorAll("#robot-panel button[data-action]").forEach((b) => {
    b.onclick = () => {
      const a = b.dataset.action;
      const st = dps.view && dps.view.nudge_step_m || 0.5;
      sendCommand(a, a === "nudge" ? { dx_m: st * Number(b.dataset.dx), dy_m: st * Number(b.dataset.dy) } : {});
    };
  });
  canvas.addEventListener("keydown", (e) => {
    const d = { ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [-1, 0], ArrowRight: [1, 0] }[e.key];
    const st = dps.view && dps.view.nudge_step_m || 0.5;
    if (d) { e.preventDefault(); sendCommand("nudge", { dx_m: st * d[0], dy_m: st * d[1] }); }
  });

  window.addEventListener("resize", resize);
  if (window.ResizeObserver) new ResizeObserver(resize).observe($("map-wrap"));
  function start() {  // who am I first: a site with anonymous_view off shows nothing before a login
    whoami().then(() => { if (!dps.mayView) setText("st-ws", "page: log in to see the site", "bad"); })
      .catch(() => setTimeout(start, 1000));
  }
  resize(); start();
})();
