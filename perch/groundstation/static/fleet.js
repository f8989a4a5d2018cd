// perch fleet ground station page: plain JS, nothing fetched from elsewhere.
// The fleet snapshot comes over /ws/fleet; each vehicle's commands go over its own control
// link, /vehicles/<id>/ws/control (auth with the one token, take control, then the command).
"use strict";

const $ = (id) => document.getElementById(id);
const WS_BASE = (location.protocol === "https:" ? "wss://" : "ws://") + location.host;
const COLORS = ["#4fa3ff", "#f0a03b", "#6fd36f", "#e06fd3", "#f06f6f", "#6fe0e0"];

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
  $("token-state").textContent = token ? "token set" : "no token";
  $("token-state").className = "pill " + (token ? "ok" : "bad");
  if (token) { sessionStorage.setItem("perch-token", token); } else { sessionStorage.removeItem("perch-token"); }
  for (const link of Object.values(links)) { link.ws.close(); }
}
$("token-form").addEventListener("submit", (e) => { e.preventDefault(); setToken($("token").value); });

// ---------------------------------------------------------------- per-vehicle control links
const links = {};  // vehicle id -> {ws, ready, inControl, queue}
function link(vid) {
  let l = links[vid];
  if (l && l.ws.readyState <= WebSocket.OPEN) { return l; }
  const ws = new WebSocket(WS_BASE + "/vehicles/" + encodeURIComponent(vid) + "/ws/control");
  l = { ws: ws, ready: false, inControl: false, queue: [] };
  links[vid] = l;
  ws.onopen = () => ws.send(JSON.stringify({ type: "auth", token: token }));
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (_) { return; }
    if (msg.type === "auth") { l.ready = true; ws.send(JSON.stringify({ type: "take_control" })); }
    else if (msg.type === "control") {
      l.inControl = msg.in_control;
      if (l.inControl) { while (l.queue.length) { ws.send(JSON.stringify(l.queue.shift())); } }
    } else if (msg.type === "error") { showError(`${vid}: ${msg.error}: ${msg.reason}`); }
    else if (msg.type === "result" && !msg.accepted) { showError(`${vid}: refused: ${msg.reason}`); }
  };
  ws.onclose = () => { if (links[vid] === l) { delete links[vid]; } };
  return l;
}
function command(vid, cmd) {
  if (!token) { showError("missing token: enter the token perch printed at start"); return; }
  const l = link(vid);
  if (l.inControl && l.ws.readyState === WebSocket.OPEN) { l.ws.send(JSON.stringify(cmd)); }
  else { l.queue.push(cmd); }
}

// ---------------------------------------------------------------- cards
const cards = {};
function card(v, k) {
  if (cards[v.id]) { return cards[v.id]; }
  const node = $("card").content.firstElementChild.cloneNode(true);
  node.querySelector(".vid").textContent = v.id;
  node.querySelector(".vid").style.color = COLORS[k % COLORS.length];
  node.querySelectorAll("button[data-cmd]").forEach((b) => b.addEventListener("click", () => {
    const what = b.dataset.cmd;
    if (what === "takeoff") {
      command(v.id, { type: "takeoff", height_m: Number(node.querySelector(".takeoff-h").value) });
    } else if (what === "autonomous") { command(v.id, { type: "set_mode", mode: "autonomous" }); }
    else { command(v.id, { type: what }); }
  }));
  $("vehicles").appendChild(node);
  cards[v.id] = { node: node, frame: 0 };
  return cards[v.id];
}
function showVehicle(v, k, row) {
  const c = card(v, k);
  const q = (s) => c.node.querySelector(s);
  q(".robot").textContent = row ? "over " + row.robot : "";
  const ok = row ? row.link_ok && !row.failed : true;
  q(".link-state").textContent = row ? (row.failed ? "failed: " + row.failed : (row.link_ok ? "link ok" : "link lost")) : "?";
  q(".link-state").className = "link-state pill " + (ok ? "ok" : "bad");
  q(".state").textContent = `${v.mode} / ${v.state}` + (row && row.held_land ? " (land held: landing order)" : "");
  const h = row && row.z_m != null ? `${row.z_m.toFixed(2)} m (autopilot)` : "–";
  q(".height").textContent = h + (v.estimate ? `, ${v.estimate.z_m.toFixed(2)} m over its pattern` : "");
  q(".operator").textContent = v.operator || "nobody";
  q(".last").textContent = v.last_command ? `${v.last_command.text}: ${v.last_command.accepted ? "accepted" : "refused"} ${v.last_command.reason || ""}` : "–";
  if (v.frame_seq && v.frame_seq !== c.frame) {
    c.frame = v.frame_seq;
    q(".cam").src = "/vehicles/" + encodeURIComponent(v.id) + "/api/camera.jpg?seq=" + v.frame_seq;
  }
  const list = q(".events");
  list.textContent = "";
  for (const e of v.events.slice(-6)) {
    const li = document.createElement("li");
    li.textContent = `${e.t_s.toFixed(1)} ${e.source}: ${e.text}`;
    list.appendChild(li);
  }
}

// ---------------------------------------------------------------- plan view
function drawPlan(plan, ids) {
  const svg = $("plan");
  const pts = [];
  for (const v of plan.vehicles || []) { if (v.x_m != null) { pts.push([v.x_m, v.y_m]); } }
  for (const r of plan.robots || []) { pts.push([r.x_m, r.y_m]); }
  let xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  if (!pts.length) { xs = [0]; ys = [0]; }
  const cx = (Math.min(...xs) + Math.max(...xs)) / 2, cy = (Math.min(...ys) + Math.max(...ys)) / 2;
  const span = Math.max(10, Math.max(...xs) - Math.min(...xs) + 4, Math.max(...ys) - Math.min(...ys) + 4);
  const sx = (x) => 200 + (x - cx) * 380 / span, sy = (y) => 200 - (y - cy) * 380 / span;
  let out = `<text x="6" y="394">${span.toFixed(0)} m across</text>`;
  for (const r of plan.robots || []) {
    const k = ids.indexOf(r.of), col = COLORS[k % COLORS.length];
    out += `<rect x="${sx(r.x_m) - 6}" y="${sy(r.y_m) - 6}" width="12" height="12" fill="none" stroke="${col}" stroke-width="2"/>`;
  }
  for (const v of plan.vehicles || []) {
    if (v.x_m == null) { continue; }
    const k = ids.indexOf(v.id), col = COLORS[k % COLORS.length];
    const x = sx(v.x_m), y = sy(v.y_m), a = -(v.yaw_rad || 0);
    const p = [[10, 0], [-6, 6], [-6, -6]].map(([u, w]) =>
      `${x + u * Math.cos(a) - w * Math.sin(a)},${y + u * Math.sin(a) + w * Math.cos(a)}`).join(" ");
    out += `<polygon points="${p}" fill="${v.failed ? "#777" : col}"/>`;
    out += `<text x="${x + 9}" y="${y - 8}">${v.id} ${v.z_m != null ? v.z_m.toFixed(1) + " m" : ""}</text>`;
  }
  svg.innerHTML = out;
  const s = plan.separation || {};
  $("separation").textContent = s.min_m != null ? `separation: closest ${s.closest_m != null ? s.closest_m.toFixed(2) + " m" : "–"} (minimum ${s.min_m} m)` + ((s.close_now || []).length ? " — TOO CLOSE: " + s.close_now.map((p) => p.join("/")).join(", ") : "") : "";
}

// ---------------------------------------------------------------- the fleet stream
function show(data) {
  const plan = data.plan || {};
  const rows = {};
  for (const r of plan.vehicles || []) { rows[r.id] = r; }
  const ids = data.vehicles.map((v) => v.id);
  data.vehicles.forEach((v, k) => showVehicle(v, k, rows[v.id]));
  drawPlan(plan, ids);
}
function openFleet() {
  const ws = new WebSocket(WS_BASE + "/ws/fleet");
  ws.onopen = () => { $("link").textContent = "live"; $("link").className = "pill ok"; };
  ws.onmessage = (ev) => { try { show(JSON.parse(ev.data)); } catch (e) { showError(String(e)); } };
  ws.onclose = () => { $("link").textContent = "disconnected"; $("link").className = "pill bad"; setTimeout(openFleet, 2000); };
}
const m = location.hash.match(/token=([^&]+)/);
if (m) { setToken(decodeURIComponent(m[1])); history.replaceState(null, "", location.pathname); }
else { setToken(sessionStorage.getItem("perch-token") || ""); }
$("token").value = token;
openFleet();
