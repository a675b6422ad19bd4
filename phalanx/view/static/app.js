// Phalanx cockpit: draws what /events pushes; the joystick POSTs to /api/*. No external assets.
"use strict";
const Q = location.search;                 // carries ?token=... when the server needs one
const $ = (id) => document.getElementById(id);
const state = { setup: null, frame: null, frames: 0, history: [], view: null, posts: 0, lastReply: null, client: "" };
window.phalanx = state;                    // tests read the page's state here
const HISTORY_S = 30;
const PALETTE = ["#58a6ff", "#3fb950", "#e3b341", "#f85149", "#bc8cff", "#39c5cf", "#ff9bce", "#d29922",
                 "#8ddb8c", "#ffa657", "#a5d6ff", "#ffdf5d", "#7ee787", "#d2a8ff", "#ff7b72", "#56d4dd"];

// ------------------------------------------------------------------ stream
function connect() {
  const es = new EventSource("events" + Q);
  es.addEventListener("hello", (ev) => { state.client = JSON.parse(ev.data).client; });  // this page's stream: POSTs name it
  es.addEventListener("setup", (ev) => { state.setup = JSON.parse(ev.data); state.history = []; onSetup(); });
  es.addEventListener("frame", (ev) => { const f = JSON.parse(ev.data); state.frame = f; state.frames++; onFrame(f); });
  es.onerror = () => { $("verdict").className = "badge down"; $("verdict").textContent = "disconnected"; };
}

function onSetup() {
  const s = state.setup;
  $("fleet").textContent = `fleet ${s.fleet} · ${s.robots.length} robots · ${s.shape_name} · ${s.sensor}`;
  const replay = s.mode === "replay";
  document.body.classList.toggle("replay", replay);
  $("replaybar").hidden = !replay;
  $("mode").textContent = replay ? "REPLAY" : "LIVE";
  const canDrive = !!s.operator;
  $("controls").classList.toggle("disabled", !canDrive);
  $("viewonly").hidden = canDrive;
  $("viewonly").textContent = s.operator_note || "";
  if (replay) $("drive").hidden = true;
}

function onFrame(f) {
  const tShown = f.replay ? f.replay.t : f.t;
  $("clock").textContent = tShown == null ? "" : `t = ${tShown.toFixed(1)} s`;
  const v = $("verdict");
  v.className = "badge " + f.health.verdict;
  v.textContent = f.health.verdict;
  $("reasons").textContent = f.health.reasons.join(" · ");
  if (f.command) {
    $("sent").textContent = f.command.sent_seq == null ? "nothing yet" : `seq ${f.command.sent_seq}: ${f.command.sent_label}`;
    $("inforce").textContent = f.command.in_force;
  } else if (f.robots.length) {
    const seqs = new Set(f.robots.filter((r) => r.operator_seq != null).map((r) => r.operator_seq));
    $("inforce").textContent = seqs.size ? `robots report seq ${[...seqs].join(", ")}` : "–";
  }
  if (f.replay) updateReplay(f.replay);
  if (f.t != null) record(f);
  table(f);
}

function record(f) {
  const h = state.history;
  const t = f.replay ? f.replay.t : f.t;
  if (h.length && t < h[h.length - 1].t) h.length = 0;   // a replay seeked back
  h.push({ t, err: f.edges.map((e) => e.err), mu: f.edges.map((e) => e.muhat), c: f.centroid });
  while (h.length && h[0].t < t - HISTORY_S) h.shift();
}

function table(f) {
  const body = $("robots").tBodies[0];
  const newest = Math.max(...f.robots.map((r) => (r.operator_seq == null ? -1 : r.operator_seq)));
  const rows = f.robots.map((r) => {
    if (r.tracked == null) return `<tr><td>${r.id}</td><td class="bad" colspan="7">no telemetry</td></tr>`;
    const tr = r.tracked < r.neighbors ? "bad" : "";
    const lost = r.lost > 5 ? "bad" : r.lost > 0 ? "warn" : "";
    const gaps = r.gaps > 5 ? "bad" : r.gaps > 0 ? "warn" : "";
    const ot = r.on_time < 90 ? "warn" : "";
    const age = r.silent ? "bad" : "";
    return `<tr><td>${r.id}</td><td class="${tr}">${r.tracked}/${r.neighbors}</td><td class="${lost}">${r.lost.toFixed(1)}%</td>` +
      `<td class="${gaps}">${r.gaps.toFixed(1)}%</td>` +
      `<td class="${ot}">${r.on_time.toFixed(0)}%</td><td class="${age}">${r.age.toFixed(1)} s</td>` +
      `<td>${r.scale.toFixed(2)}</td>` +
      (r.operator_seq < 0 ? `<td class="bad">none</td>` : r.operator_seq === newest ? `<td>newest</td>` : `<td class="warn">older</td>`) + `</tr>`;
  });
  body.innerHTML = rows.join("");
}

// ------------------------------------------------------------------ drawing
function errColor(e) {
  const a = Math.min(Math.abs(e) / 0.06, 1);            // 0 .. 6 cm
  const g = [63, 185, 80], y = [227, 179, 65], r = [248, 81, 73];
  const mix = (p, q, t) => p.map((v, i) => Math.round(v + (q[i] - v) * t));
  const c = a < 0.5 ? mix(g, y, a * 2) : mix(y, r, (a - 0.5) * 2);
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

function sizeCanvas(c) {
  const dpr = window.devicePixelRatio || 1;
  const w = c.clientWidth, h = c.clientHeight;
  if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
  const ctx = c.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return [ctx, w, h];
}

function drawMap() {
  const c = $("map");
  const [ctx, W, H] = sizeCanvas(c);
  ctx.clearRect(0, 0, W, H);
  const s = state.setup, f = state.frame;
  if (!s || !f || !f.robots.length || f.robots[0].x == null) {
    ctx.fillStyle = "#8b949e"; ctx.font = "16px system-ui"; ctx.textAlign = "center";
    ctx.fillText(s ? "waiting for the world's truth…" : "waiting for the fleet (world/meta)…", W / 2, H / 2);
    return;
  }
  // view: fit the robots with a margin, eased so the picture does not jump
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  for (const r of f.robots) { x0 = Math.min(x0, r.x); x1 = Math.max(x1, r.x); y0 = Math.min(y0, r.y); y1 = Math.max(y1, r.y); }
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const span = Math.max(x1 - x0, y1 - y0, 1.5) + 1.2;
  // the camera holds still (so motion shows against the grid) until the robots near the edge
  const target = { cx, cy, span };
  let v = state.view || target;
  const margin = 0.3 * v.span;
  if (x0 < v.cx - margin || x1 > v.cx + margin || y0 < v.cy - margin || y1 > v.cy + margin ||
      span > v.span * 1.05 || span < v.span * 0.6 || state.easing) {
    const k = 0.12;
    v = { cx: v.cx + (target.cx - v.cx) * k, cy: v.cy + (target.cy - v.cy) * k, span: v.span + (target.span - v.span) * k };
    state.easing = Math.hypot(target.cx - v.cx, target.cy - v.cy) > 0.01 * v.span || Math.abs(target.span - v.span) > 0.01 * v.span;
  }
  state.view = v;
  const scale = Math.min(W, H) / state.view.span;
  const X = (x) => W / 2 + (x - state.view.cx) * scale;
  const Y = (y) => H / 2 - (y - state.view.cy) * scale;
  // grid
  const step = state.view.span > 8 ? 1 : 0.5;
  ctx.lineWidth = 1; ctx.strokeStyle = "#1f252e"; ctx.fillStyle = "#4b5563"; ctx.font = "10px system-ui"; ctx.textAlign = "left";
  const gx0 = Math.floor((state.view.cx - W / scale / 2) / step) * step, gx1 = state.view.cx + W / scale / 2;
  const gy0 = Math.floor((state.view.cy - H / scale / 2) / step) * step, gy1 = state.view.cy + H / scale / 2;
  for (let x = gx0; x <= gx1; x += step) { ctx.beginPath(); ctx.moveTo(X(x), 0); ctx.lineTo(X(x), H); ctx.stroke(); ctx.fillText(`${x.toFixed(1)}`, X(x) + 2, H - 4); }
  for (let y = gy0; y <= gy1; y += step) { ctx.beginPath(); ctx.moveTo(0, Y(y)); ctx.lineTo(W, Y(y)); ctx.stroke(); ctx.fillText(`${y.toFixed(1)}`, 4, Y(y) - 2); }
  ctx.fillText("world frame [m]", W - 95, 16);
  // obstacles
  ctx.fillStyle = "#3a3f4a"; ctx.strokeStyle = "#5a6170"; ctx.lineWidth = 2;
  for (const o of s.obstacles) {
    ctx.beginPath();
    if (o.type === "circle") { ctx.arc(X(o.center[0]), Y(o.center[1]), o.radius * scale, 0, 2 * Math.PI); ctx.fill(); ctx.stroke(); }
    else if (o.type === "rectangle") {
      ctx.save(); ctx.translate(X(o.center[0]), Y(o.center[1])); ctx.rotate(-o.angle);
      ctx.rect(-o.size[0] * scale / 2, -o.size[1] * scale / 2, o.size[0] * scale, o.size[1] * scale); ctx.fill(); ctx.stroke(); ctx.restore();
    } else { ctx.moveTo(X(o.start[0]), Y(o.start[1])); ctx.lineTo(X(o.end[0]), Y(o.end[1])); ctx.lineWidth = 4; ctx.stroke(); ctx.lineWidth = 2; }
  }
  const byId = {}; f.robots.forEach((r) => { byId[r.id] = r; });
  // scans
  if ($("show-scans").checked) {
    for (const r of f.robots) {
      if (!r.scan) continue;
      ctx.fillStyle = PALETTE[(r.id - 1) % PALETTE.length] + "99";
      for (const [px, py] of r.scan) ctx.fillRect(X(px) - 1, Y(py) - 1, 2, 2);
    }
  }
  // ghost: the desired shape fitted to the robots
  if ($("show-ghost").checked && f.ghost) {
    ctx.setLineDash([6, 5]); ctx.strokeStyle = "#8b949e88"; ctx.lineWidth = 1.5;
    for (const [a, b] of s.edges) { ctx.beginPath(); ctx.moveTo(X(f.ghost[a - 1][0]), Y(f.ghost[a - 1][1])); ctx.lineTo(X(f.ghost[b - 1][0]), Y(f.ghost[b - 1][1])); ctx.stroke(); }
    ctx.setLineDash([]);
    for (const [gx, gy] of f.ghost) { ctx.beginPath(); ctx.arc(X(gx), Y(gy), 6, 0, 2 * Math.PI); ctx.stroke(); }
    // the shape frame, in which the joystick translates
    const th = f.shape_theta, L = 0.35 * scale, ox = X(f.centroid[0]), oy = Y(f.centroid[1]);
    arrow(ctx, ox, oy, ox + L * Math.cos(th), oy - L * Math.sin(th), "#f8514988", "x");
    arrow(ctx, ox, oy, ox - L * Math.sin(th), oy - L * Math.cos(th), "#3fb95088", "y");
  }
  // the centroid's track over the plotted history
  ctx.strokeStyle = "#58a6ff66"; ctx.lineWidth = 2; ctx.beginPath();
  let pen = false;
  for (const p of state.history) { if (!p.c) continue; if (pen) ctx.lineTo(X(p.c[0]), Y(p.c[1])); else { ctx.moveTo(X(p.c[0]), Y(p.c[1])); pen = true; } }
  ctx.stroke();
  // edges coloured by their true error
  ctx.lineWidth = 4; ctx.font = "11px system-ui"; ctx.textAlign = "center";
  for (const e of f.edges) {
    const a = byId[e.a], b = byId[e.b];
    if (!a || !b || a.x == null || b.x == null) continue;
    ctx.strokeStyle = e.err == null ? "#8b949e" : errColor(e.err);
    ctx.beginPath(); ctx.moveTo(X(a.x), Y(a.y)); ctx.lineTo(X(b.x), Y(b.y)); ctx.stroke();
    if ($("show-labels").checked && e.err != null) {
      ctx.fillStyle = "#c9d1d9"; ctx.fillText(`${(100 * e.err).toFixed(1)} cm`, (X(a.x) + X(b.x)) / 2, (Y(a.y) + Y(b.y)) / 2 - 4);
    }
  }
  // robots: chassis, LIDAR housing, heading
  const body = s.body;
  for (const r of f.robots) {
    if (r.x == null) continue;
    const col = PALETTE[(r.id - 1) % PALETTE.length];
    ctx.save(); ctx.translate(X(r.x), Y(r.y)); ctx.rotate(-r.h);
    ctx.fillStyle = r.silent ? "#5a1e1e" : "#222a36"; ctx.strokeStyle = col; ctx.lineWidth = 2;
    const Lc = body.length * scale, Wc = body.width * scale;
    ctx.beginPath(); ctx.rect(-body.offset * scale - Lc / 2, -Wc / 2, Lc, Wc); ctx.fill(); ctx.stroke();
    ctx.beginPath(); ctx.arc(0, 0, Math.max(body.sensor_radius * scale, 4), 0, 2 * Math.PI); ctx.fillStyle = col; ctx.fill();
    ctx.beginPath(); ctx.moveTo(0, 0); ctx.lineTo(Math.max(Lc * 0.6, 18), 0); ctx.strokeStyle = "#ffffff"; ctx.stroke();
    ctx.restore();
    ctx.fillStyle = "#ffffff"; ctx.font = "bold 12px system-ui"; ctx.textAlign = "left";
    ctx.fillText(String(r.id), X(r.x) + 9, Y(r.y) - 9);
  }
}

function arrow(ctx, x0, y0, x1, y1, color, label) {
  ctx.strokeStyle = color; ctx.fillStyle = color; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
  const a = Math.atan2(y1 - y0, x1 - x0);
  ctx.beginPath(); ctx.moveTo(x1, y1); ctx.lineTo(x1 - 8 * Math.cos(a - 0.4), y1 - 8 * Math.sin(a - 0.4)); ctx.lineTo(x1 - 8 * Math.cos(a + 0.4), y1 - 8 * Math.sin(a + 0.4)); ctx.fill();
  ctx.font = "11px system-ui"; ctx.fillText(label, x1 + 4, y1 - 4);
}

function drawPlot(id, pick, unit) {
  const [ctx, W, H] = sizeCanvas($(id));
  ctx.clearRect(0, 0, W, H);
  const h = state.history, s = state.setup;
  if (!s || h.length < 2) return;
  const t1 = h[h.length - 1].t, t0 = Math.max(h[0].t, t1 - HISTORY_S), span = Math.max(t1 - t0, 1e-3);
  let lo = Infinity, hi = -Infinity;
  for (const p of h) for (const v of pick(p)) if (v != null) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!isFinite(lo)) { ctx.fillStyle = "#6e7681"; ctx.font = "11px system-ui"; ctx.fillText("nothing estimated", 8, 16); return; }
  const pad = Math.max((hi - lo) * 0.1, 0.002);
  lo -= pad; hi += pad;
  const X = (t) => 30 + (t - t0) / span * (W - 36), Y = (v) => H - 14 - (v - lo) / (hi - lo) * (H - 22);
  ctx.strokeStyle = "#30363d"; ctx.lineWidth = 1; ctx.fillStyle = "#6e7681"; ctx.font = "10px system-ui"; ctx.textAlign = "right";
  for (const v of [lo + pad, (lo + hi) / 2, hi - pad]) { ctx.beginPath(); ctx.moveTo(30, Y(v)); ctx.lineTo(W, Y(v)); ctx.stroke(); ctx.fillText((v * unit).toFixed(1), 28, Y(v) + 3); }
  if (lo < 0 && hi > 0) { ctx.strokeStyle = "#555"; ctx.beginPath(); ctx.moveTo(30, Y(0)); ctx.lineTo(W, Y(0)); ctx.stroke(); }
  ctx.textAlign = "left"; ctx.fillText(`last ${span.toFixed(0)} s`, 34, H - 3);
  const series = pick(h[h.length - 1]).length;
  for (let k = 0; k < series; k++) {
    ctx.strokeStyle = PALETTE[k % PALETTE.length]; ctx.lineWidth = 1.5; ctx.beginPath();
    let pen = false;
    for (const p of h) { const v = pick(p)[k]; if (v == null) { pen = false; continue; } if (pen) ctx.lineTo(X(p.t), Y(v)); else { ctx.moveTo(X(p.t), Y(v)); pen = true; } }
    ctx.stroke();
  }
}

function render() {
  drawMap();
  drawPlot("plot-err", (p) => p.err, 100);
  drawPlot("plot-mu", (p) => p.mu.flat(), 100);
  pollGamepad();
  requestAnimationFrame(render);
}

// ------------------------------------------------------------------ joystick
const input = { stick: [0, 0], rot: 0, keys: new Set(), pad: [0, 0, 0], held: false };

function post(verb, body) {
  state.posts++;
  return fetch(`api/${verb}${Q}`, { method: "POST", headers: { "Content-Type": "application/json", "X-Phalanx-Client": state.client }, body: JSON.stringify(body), keepalive: true })
    .then((r) => r.json()).then((j) => { state.lastReply = j; if (j.error) $("input").textContent = j.error; return j; })
    .catch(() => null);
}

function combined() {
  const k = input.keys;
  let x = input.stick[0] + input.pad[0] + (k.has("right") ? 0.5 : 0) - (k.has("left") ? 0.5 : 0);
  let y = input.stick[1] + input.pad[1] + (k.has("up") ? 0.5 : 0) - (k.has("down") ? 0.5 : 0);
  let w = input.rot + input.pad[2] + (k.has("q") ? 0.5 : 0) - (k.has("e") ? 0.5 : 0);
  const clamp = (v) => Math.max(-1, Math.min(1, v));
  return [clamp(x), clamp(y), clamp(w)];
}

let wasActive = false;
setInterval(() => {
  if (!state.setup || !state.setup.operator) return;
  const [x, y, w] = combined();
  const active = x !== 0 || y !== 0 || w !== 0;
  if (active) { post("drive", { x, y, w }); $("input").textContent = `stick x ${x.toFixed(2)} y ${y.toFixed(2)} rotate ${w.toFixed(2)}`; }
  else if (wasActive) { post("drive", { x: 0, y: 0, w: 0 }); $("input").textContent = "released: stop sent"; }
  wasActive = active;
}, 100);

function stickAt(ev) {
  const r = $("stick").getBoundingClientRect();
  const R = r.width / 2;
  let dx = (ev.clientX - r.left - R) / (R - 27), dy = -(ev.clientY - r.top - R) / (R - 27);
  const n = Math.hypot(dx, dy);
  if (n > 1) { dx /= n; dy /= n; }
  if (Math.hypot(dx, dy) < 0.08) { dx = 0; dy = 0; }
  input.stick = [dx, dy];
  $("knob").style.transform = `translate(${dx * (R - 27)}px, ${-dy * (R - 27)}px)`;
}
function stickRelease() { input.stick = [0, 0]; $("knob").style.transform = ""; $("stick").classList.remove("active"); }
$("stick").addEventListener("pointerdown", (ev) => { $("stick").setPointerCapture(ev.pointerId); $("stick").classList.add("active"); stickAt(ev); });
$("stick").addEventListener("pointermove", (ev) => { if ($("stick").classList.contains("active")) stickAt(ev); });
$("stick").addEventListener("pointerup", stickRelease);
$("stick").addEventListener("pointercancel", stickRelease);
$("stick").addEventListener("lostpointercapture", stickRelease);
$("rot").addEventListener("input", () => { input.rot = -parseFloat($("rot").value); });
const rotRelease = () => { $("rot").value = 0; input.rot = 0; };
$("rot").addEventListener("pointerup", rotRelease);
$("rot").addEventListener("change", rotRelease);
$("scale-up").addEventListener("click", () => post("scale", { dir: 1 }));
$("scale-down").addEventListener("click", () => post("scale", { dir: -1 }));
$("stop").addEventListener("click", () => { stickRelease(); rotRelease(); input.keys.clear(); post("stop", {}); });

const KEYS = { ArrowUp: "up", w: "up", ArrowDown: "down", s: "down", ArrowLeft: "left", a: "left", ArrowRight: "right", d: "right", q: "q", e: "e" };
document.addEventListener("keydown", (ev) => {
  if (ev.target.tagName === "INPUT" && ev.target.type !== "checkbox" || ev.target.tagName === "SELECT") return;
  const k = KEYS[ev.key] || KEYS[ev.key.toLowerCase()];
  if (k) { input.keys.add(k); ev.preventDefault(); }
  else if (ev.key === "+" || ev.key === "=") post("scale", { dir: 1 });
  else if (ev.key === "-" || ev.key === "_") post("scale", { dir: -1 });
  else if (ev.key === " ") { input.keys.clear(); post("stop", {}); ev.preventDefault(); }
});
document.addEventListener("keyup", (ev) => { const k = KEYS[ev.key] || KEYS[ev.key.toLowerCase()]; if (k) input.keys.delete(k); });
window.addEventListener("blur", () => { input.keys.clear(); stickRelease(); });
// dead-man: a hidden or closing page stops the formation (the server also stops on silence)
document.addEventListener("visibilitychange", () => { if (document.hidden && wasActive) { stickRelease(); input.keys.clear(); post("stop", {}); } });
window.addEventListener("pagehide", () => { if (wasActive) post("stop", {}); });

let padButtons = [];
function pollGamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  const g = [...pads].find((p) => p && p.connected);
  if (!g) { input.pad = [0, 0, 0]; return; }
  const dz = (v) => (Math.abs(v) < 0.15 ? 0 : v);
  input.pad = [dz(g.axes[0] || 0), -dz(g.axes[1] || 0), -dz(g.axes[2] || 0)];
  const pressed = g.buttons.map((b) => b.pressed);
  const edge = (i) => pressed[i] && !padButtons[i];
  if (edge(5)) post("scale", { dir: 1 });
  if (edge(4)) post("scale", { dir: -1 });
  if (edge(1)) post("stop", {});
  padButtons = pressed;
}

// ------------------------------------------------------------------ replay
let seeking = false;
function updateReplay(r) {
  $("play").textContent = r.playing ? "pause" : (r.ended ? "replay" : "play");
  if (document.activeElement !== $("speed")) $("speed").value = String(r.speed);
  $("seek").max = String(r.duration);
  if (!seeking) $("seek").value = String(r.t);
  $("rtime").textContent = `${r.t.toFixed(1)} / ${r.duration.toFixed(1)} s${r.ended ? " (end)" : ""}`;
}
$("play").addEventListener("click", () => post("replay", { action: "toggle" }));
$("speed").addEventListener("change", () => post("replay", { action: "speed", value: parseFloat($("speed").value) }));
$("seek").addEventListener("input", () => { seeking = true; });
$("seek").addEventListener("change", () => { seeking = false; state.history = []; post("replay", { action: "seek", value: parseFloat($("seek").value) }); });

connect();
requestAnimationFrame(render);
