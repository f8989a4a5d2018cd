// perch ground station page: plain JS, no build step, nothing fetched from elsewhere.
// Telemetry and camera come over websockets (/ws/telemetry, /ws/camera); commands go to
// POST /api/command with the token and this tab's control link id; teleoperation streams
// over /ws/control. One operator (one control link) is in control at a time.
"use strict";

const $ = (id) => document.getElementById(id);
const WS_BASE = (location.protocol === "https:" ? "wss://" : "ws://") + location.host;
const TELEOP_PERIOD_MS = 66;     // ~15 Hz while input is held
const PLOT_WINDOW_S = 30;        // scrolling plots: the last 30 s of flight time
const GAMEPAD_DEADZONE = 0.12;
const YAW_RATE_PER_SPEED = 1.0;  // rad/s of yaw per m/s of the speed field

// ---------------------------------------------------------------- errors
let errorTimer = null;
function showError(text) {
  $("error-text").textContent = text;
  $("error").hidden = false;
  clearTimeout(errorTimer);
  errorTimer = setTimeout(() => { $("error").hidden = true; }, 8000);
}
$("error-close").addEventListener("click", () => { $("error").hidden = true; });

// ---------------------------------------------------------------- token
let token = "";
function setToken(value) {
  token = (value || "").trim();
  const pill = $("token-state");
  pill.textContent = token ? "token set" : "no token";
  pill.className = "pill " + (token ? "ok" : "bad");
  if (token) { sessionStorage.setItem("perch-token", token); } else {
    sessionStorage.removeItem("perch-token");
  }
  openControl();
}
function initToken() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) {
    setToken(decodeURIComponent(m[1]));
    history.replaceState(null, "", location.pathname);  // keep it out of the address bar
  } else {
    setToken(sessionStorage.getItem("perch-token") || "");
  }
  $("token").value = token;
}
$("token-form").addEventListener("submit", (e) => { e.preventDefault(); setToken($("token").value); });

// ---------------------------------------------------------------- commands
function describeError(status, body) {
  if (body && body.reason) { return `${body.error || "error"} (${status}): ${body.reason}`; }
  return `HTTP ${status}`;
}
async function sendCommand(command) {
  if (!token) { showError("missing token: enter the token perch printed at start"); return null; }
  let response;
  try {
    response = await fetch("/api/command", {
      method: "POST",
      headers: Object.assign({ "Content-Type": "application/json", "Authorization": "Bearer " + token },
                             operatorId ? { "X-Perch-Operator": operatorId } : {}),
      body: JSON.stringify(command),
    });
  } catch (err) {
    showError("cannot reach the ground station: " + err);
    return null;
  }
  let body = null;
  try { body = await response.json(); } catch (_) { body = null; }
  if (!response.ok) {
    if (response.status === 401 || response.status === 403) {
      $("token-state").textContent = "token refused";
      $("token-state").className = "pill bad";
    }
    showError("command not sent: " + describeError(response.status, body));
    return body;
  }
  if (body && !body.accepted) { showError(`${command.type} refused: ${body.reason}`); }
  return body;
}
function num(id) {
  const v = $(id).value.trim();
  return v === "" ? NaN : Number(v);
}
function numberOrError(id, label) {
  const v = num(id);
  if (!Number.isFinite(v)) { showError(`${label}: enter a number`); return null; }
  return v;
}
document.querySelectorAll("button[data-mode]").forEach((b) => {
  b.addEventListener("click", () => sendCommand({ type: "set_mode", mode: b.dataset.mode }));
});
$("takeoff").addEventListener("click", () => {
  const h = numberOrError("takeoff-height", "take-off height");
  if (h !== null) { sendCommand({ type: "takeoff", height_m: h }); }
});
$("follow").addEventListener("click", () => {
  const vals = [["sp-x", "x"], ["sp-y", "y"], ["sp-z", "z"], ["sp-yaw", "yaw"]]
    .map(([id, label]) => numberOrError(id, "set-point " + label));
  if (vals.some((v) => v === null)) { return; }
  sendCommand({ type: "goto", x_m: vals[0], y_m: vals[1], z_m: vals[2], yaw_deg: vals[3] });
});
$("land").addEventListener("click", () => sendCommand({ type: "land" }));
$("hold").addEventListener("click", () => sendCommand({ type: "hold" }));
$("abort").addEventListener("click", () => sendCommand({ type: "abort_landing" }));

// ---------------------------------------------------------------- teleoperation
let control = null;        // the /ws/control websocket once authenticated
let controlReady = false;
let lastTeleopError = "";
let operatorName = "";     // this tab's control link: its name ("operator 2") and id
let operatorId = "";
let holder = null;         // who is in control (telemetry; null: nobody)
function inControl() { return Boolean(operatorName) && holder === operatorName; }
function showControl() {
  $("control").textContent = holder ? (holder === operatorName ? `you (${holder})` : holder)
    : "nobody";
  const pill = $("control-state");
  pill.textContent = inControl() ? "in control"
    : (operatorName ? `watching as ${operatorName}` : "watching");
  pill.className = "pill" + (inControl() ? " ok" : "");
}
function sendControl(type) {
  if (!token) { showError("missing token: enter the token perch printed at start"); return; }
  if (!(controlReady && control && control.readyState === WebSocket.OPEN)) {
    showError("control link not connected yet: try again in a moment");
    return;
  }
  control.send(JSON.stringify({ type: type }));
}
$("take-control").addEventListener("click", () => sendControl("take_control"));
$("release-control").addEventListener("click", () => sendControl("release_control"));
let controlRetry = null;   // one reconnect timer, never two links
function openControl() {
  clearTimeout(controlRetry);
  if (control) { control.onclose = null; control.close(); control = null; controlReady = false; }
  operatorName = ""; operatorId = ""; showControl();
  if (!token) { return; }
  const ws = new WebSocket(WS_BASE + "/ws/control");
  control = ws;
  ws.onopen = () => ws.send(JSON.stringify({ type: "auth", token: token }));
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (_) { return; }
    if (msg.type === "auth") {
      controlReady = true; lastTeleopError = "";
      operatorName = msg.operator || ""; operatorId = msg.operator_id || ""; showControl();
    } else if (msg.type === "control") {
      if (msg.in_control) { holder = msg.operator; } else if (holder === msg.operator) { holder = null; }
      showControl();
    }
    else if (msg.type === "error") {
      showError(`teleop link: ${msg.error}: ${msg.reason}`);
      if (msg.error === "forbidden" || msg.error === "unauthorized") {
        $("token-state").textContent = "token refused";
        $("token-state").className = "pill bad";
      }
    } else if (msg.type === "result" && !msg.accepted && msg.reason !== lastTeleopError) {
      lastTeleopError = msg.reason;
      showError("teleop refused: " + msg.reason);
    } else if (msg.type === "result" && msg.accepted) { lastTeleopError = ""; }
  };
  ws.onclose = () => {
    controlReady = false;
    operatorName = ""; operatorId = ""; showControl();
    if (control === ws) { control = null; controlRetry = setTimeout(openControl, 2000); }
  };
}

const held = new Set();
const KEYS = new Set(["w", "a", "s", "d", "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"]);
function keyName(e) { return e.key.length === 1 ? e.key.toLowerCase() : e.key; }
function typing(e) {
  const t = e.target;
  return t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.isContentEditable);
}
window.addEventListener("keydown", (e) => {
  const k = keyName(e);
  if (!KEYS.has(k) || typing(e)) { return; }
  held.add(k);
  e.preventDefault();
});
window.addEventListener("keyup", (e) => { held.delete(keyName(e)); });
window.addEventListener("blur", () => held.clear());

function gamepadInput() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const pad of pads) {
    if (!pad || pad.axes.length < 4) { continue; }
    $("gamepad-state").textContent = "gamepad: " + pad.id.slice(0, 30);
    const dz = (v) => (Math.abs(v) < GAMEPAD_DEADZONE ? 0 : v);
    // left stick: forward/left; right stick: up/yaw (up on a stick is negative).
    return [-dz(pad.axes[1]), -dz(pad.axes[0]), -dz(pad.axes[3]), -dz(pad.axes[2])];
  }
  return [0, 0, 0, 0];
}
function teleopInput() {
  const k = (a, b) => (held.has(a) ? 1 : 0) - (held.has(b) ? 1 : 0);
  const keys = [k("w", "s"), k("a", "d"), k("ArrowUp", "ArrowDown"), k("ArrowLeft", "ArrowRight")];
  const pad = gamepadInput();
  const s = Math.max(0, num("teleop-speed") || 0);
  const v = keys.map((x, i) => Math.max(-1, Math.min(1, x + pad[i])));
  return { type: "teleop", vx_m_s: v[0] * s, vy_m_s: v[1] * s, vz_m_s: v[2] * s,
           wz_rad_s: v[3] * s * YAW_RATE_PER_SPEED };
}
let teleopActive = false;
let teleopWarned = false;
let flying = { mode: "", state: "" };  // from the telemetry
setInterval(() => {
  const cmd = teleopInput();
  let moving = Boolean(cmd.vx_m_s || cmd.vy_m_s || cmd.vz_m_s || cmd.wz_rad_s);
  const pill = $("teleop-state");
  const allowed = flying.mode === "teleoperated" && flying.state === "teleop" && inControl();
  if (moving && !inControl()) {
    // The server would refuse every message from a tab that is not in control.
    if (!teleopWarned) {
      showError(`teleop: take control first (${holder ? holder + " is" : "nobody is"} in control)`);
      teleopWarned = true;
    }
    moving = false;
  } else if (moving && !allowed) {
    // The controller would refuse every message: say it once instead of 15 times a second.
    if (!teleopWarned) {
      showError(`teleop: only in teleoperated mode while flying (mode ${flying.mode}, ` +
                `state ${flying.state})`);
      teleopWarned = true;
    }
    moving = false;
  } else if (!moving) { teleopWarned = false; }
  if (moving || (teleopActive && allowed)) {
    if (!token) { if (moving) { showError("missing token: teleoperation needs it"); } }
    else if (controlReady && control && control.readyState === WebSocket.OPEN) {
      control.send(JSON.stringify(cmd));
    }
  }
  teleopActive = moving;   // one zero set-point after release, then silence
  pill.textContent = moving ? "sending" : "idle";
  pill.className = "pill" + (moving ? " live" : "");
}, TELEOP_PERIOD_MS);

// ---------------------------------------------------------------- plots
class Plot {
  constructor(canvas, series) {
    this.canvas = canvas;
    this.series = series;  // [{key, label, color}]
    this.t = [];
    this.values = series.map(() => []);
  }
  push(t, row) {
    if (this.t.length && t <= this.t[this.t.length - 1]) {
      if (t < this.t[this.t.length - 1] - 1) { this.t = []; this.values = this.series.map(() => []); }
      else { return; }
    }
    this.t.push(t);
    row.forEach((v, i) => this.values[i].push(v));
    while (this.t.length && this.t[0] < t - PLOT_WINDOW_S) {
      this.t.shift();
      this.values.forEach((a) => a.shift());
    }
  }
  draw() {
    const c = this.canvas, g = c.getContext("2d");
    const w = c.width, h = c.height, left = 44, right = 90, top = 8, bottom = 18;
    g.clearRect(0, 0, w, h);
    if (!this.t.length) { return; }
    const t1 = this.t[this.t.length - 1], t0 = t1 - PLOT_WINDOW_S;
    let lo = Infinity, hi = -Infinity;
    this.values.forEach((a) => a.forEach((v) => {
      if (v !== null && Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    }));
    if (!Number.isFinite(lo)) { lo = -1; hi = 1; }
    if (hi - lo < 0.2) { const m = (hi + lo) / 2; lo = m - 0.1; hi = m + 0.1; }
    const pad = 0.05 * (hi - lo); lo -= pad; hi += pad;
    const X = (t) => left + (w - left - right) * (t - t0) / PLOT_WINDOW_S;
    const Y = (v) => top + (h - top - bottom) * (hi - v) / (hi - lo);
    g.strokeStyle = "#2a3038"; g.fillStyle = "#8a949d"; g.font = "11px sans-serif"; g.lineWidth = 1;
    for (let k = 0; k <= 4; k++) {
      const v = lo + (hi - lo) * k / 4, y = Y(v);
      g.beginPath(); g.moveTo(left, y); g.lineTo(w - right, y); g.stroke();
      g.fillText(v.toFixed(2), 2, y + 4);
    }
    if (lo < 0 && hi > 0) {
      g.strokeStyle = "#4a525c"; g.beginPath(); g.moveTo(left, Y(0)); g.lineTo(w - right, Y(0)); g.stroke();
    }
    g.fillText(`t ${t1.toFixed(1)} s`, w - right - 60, h - 4);
    this.series.forEach((s, i) => {
      g.strokeStyle = s.color; g.lineWidth = 1.5; g.beginPath();
      let pen = false;
      this.t.forEach((t, j) => {
        const v = this.values[i][j];
        if (v === null || !Number.isFinite(v)) { pen = false; return; }
        if (pen) { g.lineTo(X(t), Y(v)); } else { g.moveTo(X(t), Y(v)); pen = true; }
      });
      g.stroke();
      g.fillStyle = s.color;
      g.fillText(s.label, w - right + 8, top + 12 + 14 * i);
    });
  }
}
const COLORS = ["#4c9be8", "#f0a03b", "#5ccf6a", "#e8574c"];
const posePlot = new Plot($("plot-pose"), ["x (m)", "y (m)", "z (m)", "yaw (rad)"]
  .map((label, i) => ({ label, color: COLORS[i] })));
const spPlot = new Plot($("plot-setpoint"), ["vx (m/s)", "vy (m/s)", "vz (m/s)", "wz (rad/s)"]
  .map((label, i) => ({ label, color: COLORS[i] })));

// ---------------------------------------------------------------- telemetry
const fmt = (v, d = 2) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));
let lastEventSeq = 0;
function showTelemetry(m) {
  $("t").textContent = fmt(m.t_s, 2) + " s";
  flying = { mode: m.mode, state: m.state };
  holder = m.operator || null;
  showControl();
  showCounters(m.counters || {});
  $("mode").textContent = m.mode;
  $("state").textContent = m.state;
  $("action").textContent = m.action;
  $("mode-teleoperated").classList.toggle("active", m.mode === "teleoperated");
  $("mode-autonomous").classList.toggle("active", m.mode === "autonomous");
  const c = m.last_command;
  $("last-command").textContent = c
    ? `${c.text}: ${c.accepted ? "accepted" : "refused"}${c.reason ? " (" + c.reason + ")" : ""}` : "–";
  const e = m.estimate;
  $("estimate").textContent = e
    ? `x ${fmt(e.x_m)} y ${fmt(e.y_m)} z ${fmt(e.z_m)} m, yaw ${fmt(e.yaw_rad * 180 / Math.PI, 1)}°, ` +
      `age ${fmt(e.age_s)} s` : "none";
  const s = m.setpoint;
  $("setpoint").textContent = s
    ? `vx ${fmt(s.vx_m_s)} vy ${fmt(s.vy_m_s)} vz ${fmt(s.vz_m_s)} m/s, wz ${fmt(s.wz_rad_s)} rad/s` : "none";
  const fresh = e && e.age_s !== null && e.age_s < 0.5;
  posePlot.push(m.t_s, fresh ? [e.x_m, e.y_m, e.z_m, e.yaw_rad] : [null, null, null, null]);
  spPlot.push(m.t_s, s ? [s.vx_m_s, s.vy_m_s, s.vz_m_s, s.wz_rad_s] : [null, null, null, null]);
  const info = m.info || {};
  $("flight").textContent = info.flight
    ? `${info.flight}${info.scenario ? ": " + info.scenario : ""}${info.speedup && info.speedup !== 1 ? " ×" + info.speedup : ""}` : "";
  const list = $("events");
  for (const ev of m.events) {
    if (ev.seq <= lastEventSeq) { continue; }
    lastEventSeq = ev.seq;
    const li = document.createElement("li");
    li.textContent = `${fmt(ev.t_s, 2)} s  [${ev.source}] ${ev.text}`;
    if (/refused|dead-man|lost|abort|failed/.test(ev.text)) { li.className = "refused"; }
    list.insertBefore(li, list.firstChild);
    while (list.children.length > 200) { list.removeChild(list.lastChild); }
  }
}
function showCounters(counters) {
  const list = $("counters");
  const names = Object.keys(counters).sort();
  list.replaceChildren();
  if (!names.length) {
    const li = document.createElement("li");
    li.className = "muted"; li.textContent = "none reported";
    list.appendChild(li);
  }
  for (const name of names) {
    const li = document.createElement("li");
    li.textContent = `${name.replace(/_/g, " ")}: ${counters[name]}`;
    li.dataset.name = name;
    if (counters[name] > 0) { li.className = "bad"; }
    list.appendChild(li);
  }
}
function openTelemetry() {
  const ws = new WebSocket(WS_BASE + "/ws/telemetry");
  ws.onopen = () => { $("link").textContent = "connected"; $("link").className = "pill ok"; };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (_) { return; }
    if (msg.type === "telemetry") { showTelemetry(msg); }
  };
  ws.onclose = () => {
    $("link").textContent = "disconnected"; $("link").className = "pill bad";
    setTimeout(openTelemetry, 1000);
  };
}
function openCamera() {
  const ws = new WebSocket(WS_BASE + "/ws/camera");
  ws.binaryType = "blob";
  let frames = 0;
  ws.onmessage = (ev) => {
    const img = $("camera");
    const old = img.src;
    img.src = URL.createObjectURL(ev.data);
    if (old && old.startsWith("blob:")) { URL.revokeObjectURL(old); }
    frames += 1;
    $("frame-seq").textContent = String(frames);
    img.dataset.frames = String(frames);
  };
  ws.onclose = () => setTimeout(openCamera, 1000);
}
function drawLoop() {
  posePlot.draw();
  spPlot.draw();
  requestAnimationFrame(drawLoop);
}
initToken();
openTelemetry();
openCamera();
requestAnimationFrame(drawLoop);
