// The operator console's page logic: a plain renderer of what the server's /ws sends (no build step).
//
// Messages: {"type": "hello"} once (graph layout), {"type": "state"} at ~20 Hz (see
// services/operator_side/console/model.py), and binary [channel, encoding, image bytes...]
// (channel 1 = robot camera, 2 = operator frame; encoding 0 = JPEG, 1 = PNG). The page sends
// {"type": "control", "action": "stop" | "resume"}. It reconnects by itself when the operator
// service restarts, and shows services as offline while they are away.
"use strict";

const CHANNEL_ROBOT = 1;
const CHANNEL_OPERATOR = 2;
const MIME = ["image/jpeg", "image/png"];
const HISTORY_S = 10;

const $ = (id) => document.getElementById(id);
const layout = { nodes: [], edges: [], objectNode: 7, staleS: 1.0 };
const endpointHistory = []; // [time, x, y, z]
let operatorFrame = null; // { bitmap, at }
let ws = null;
let lastState = null;

// Counters the browser test (and a curious operator, from devtools) can read.
window.consoleStats = { connects: 0, states: 0, robotImages: 0, operatorImages: 0, errors: 0, phases: [] };

function fmtMs(v) { return v === null || v === undefined ? "–" : `${v.toFixed(1)} ms`; }
function setText(id, text) { const el = $(id); if (el.textContent !== text) el.textContent = text; }
// Old data (the model's `stale` flags): fade what shows it and show the "stale" note by its title.
function markStale(el, noteId, stale) { el.classList.toggle("stale", stale); $(noteId).hidden = !stale; }
function markAllStale() {
  markStale(document.querySelector("section.recognition"), "recognition-stale", true);
  markStale(document.querySelector("section.robotstate"), "robot-stale", true);
  markStale($("robot-camera"), "camera-stale", true);
}

// ---------------------------------------------------------------------------- connection
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(`${proto}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { window.consoleStats.connects += 1; $("svc-console").dataset.online = "true"; };
  ws.onclose = () => {
    $("svc-console").dataset.online = "false";
    for (const name of ["router", "recognizer", "robot"]) $(`svc-${name}`).dataset.online = "false";
    setCue({ phase: "offline", fill: 0, text: "console link lost: reconnecting…" });
    if (lastState) markAllStale();
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") onJson(JSON.parse(ev.data));
    else onImage(new Uint8Array(ev.data));
  };
}

function onJson(msg) {
  if (msg.type === "hello") {
    layout.nodes = msg.nodes; layout.edges = msg.edges;
    layout.objectNode = msg.object_node; layout.staleS = msg.stale_s;
  } else if (msg.type === "state") {
    window.consoleStats.states += 1;
    lastState = msg;
    render(msg);
  } else if (msg.type === "control_sent") {
    setText("control-status", `${msg.action} sent (command ${msg.command_id})`);
  } else if (msg.type === "error") {
    window.consoleStats.errors += 1;
    setText("control-status", `error: ${msg.error}`);
  }
}

async function onImage(bytes) {
  const channel = bytes[0];
  const blob = new Blob([bytes.subarray(2)], { type: MIME[bytes[1]] || "image/jpeg" });
  let bitmap;
  try { bitmap = await createImageBitmap(blob); } catch (e) { window.consoleStats.errors += 1; return; }
  if (channel === CHANNEL_ROBOT) {
    window.consoleStats.robotImages += 1;
    const c = $("robot-camera");
    if (c.width !== bitmap.width || c.height !== bitmap.height) { c.width = bitmap.width; c.height = bitmap.height; }
    c.getContext("2d").drawImage(bitmap, 0, 0);
    bitmap.close();
  } else if (channel === CHANNEL_OPERATOR) {
    window.consoleStats.operatorImages += 1;
    const c = $("skeleton"); // the frame's own size and aspect, so normalised nodes land exactly
    if (c.width !== bitmap.width || c.height !== bitmap.height) { c.width = bitmap.width; c.height = bitmap.height; }
    if (operatorFrame) operatorFrame.bitmap.close();
    operatorFrame = { bitmap, at: performance.now() };
  }
}

function sendControl(action) {
  if (ws && ws.readyState === WebSocket.OPEN) {
    ws.send(JSON.stringify({ type: "control", action }));
  } else {
    fetch("/api/control", { method: "POST", body: JSON.stringify({ action }), headers: { "Content-Type": "application/json" } })
      .then((r) => r.json()).then((r) => setText("control-status", r.error ? `error: ${r.error}` : `${action} sent (command ${r.command_id})`))
      .catch(() => setText("control-status", `${action} not sent: console unreachable`));
  }
  setText("control-status", `${action}: sending…`);
}

// ---------------------------------------------------------------------------- rendering
function render(s) {
  for (const [name, info] of Object.entries(s.services)) {
    const el = $(`svc-${name}`);
    if (el) { el.dataset.online = String(info.online); el.title = info.heartbeat_age_s === null ? "no heartbeat yet" : `heartbeat ${info.heartbeat_age_s.toFixed(1)} s ago`; }
  }
  setCue(s.cue);
  drawSkeleton(s.skeleton, s.cue.phase);
  renderRecognition(s.recognition, s.fsm);
  renderRobot(s.robot, s.control, s.time);
  const l = s.latency;
  setText("lat-capture", fmtMs(l.capture_to_recognition_ms));
  setText("lat-start", l.recognition_to_robot_start_ms === null ? "–" : `${fmtMs(l.recognition_to_robot_start_ms)} (${l.recognition_to_robot_start_action})`);
  setText("lat-rtt", fmtMs(l.robot_api_round_trip_ms));
  setText("lat-ack", fmtMs(l.control_ack_ms));
}

function setCue(cue) {
  const box = $("cue");
  const phases = window.consoleStats.phases;
  if (phases[phases.length - 1] !== cue.phase) phases.push(cue.phase);
  box.dataset.phase = cue.phase;
  $("skeleton").dataset.phase = cue.phase;
  const title = { offline: "not recognising", get_ready: "get ready", recognising: "recognising", unsure: "unsure" }[cue.phase];
  setText("cue-title", cue.phase === "get_ready" && cue.seconds_left !== null ? `${title} · ${cue.seconds_left.toFixed(1)} s` : title);
  setText("cue-text", cue.text);
  $("cue-fill").style.width = `${Math.round((cue.fill || 0) * 100)}%`;
}

function renderRecognition(rec, fsm) {
  const probs = $("probs");
  if (!rec) { setText("label", "–"); setText("confidence", ""); probs.replaceChildren(); setText("fsm", "–"); return; }
  setText("label", rec.label !== null ? (rec.unsure ? `unsure (${rec.label}?)` : rec.label) : rec.window_fill >= (rec.ready_fill ?? 1) ? "(not classifiable)" : "(window filling)");
  setText("confidence", rec.label === null ? "" : `${(rec.confidence * 100).toFixed(0)} %` + (rec.unsure && rec.familiarity !== null ? ` · familiarity ${rec.familiarity}` : ""));
  markStale(document.querySelector("section.recognition"), "recognition-stale", rec.stale);
  if (rec.probabilities) {
    if (probs.childElementCount !== rec.classes.length * 3) {
      probs.replaceChildren();
      for (const name of rec.classes) {
        const n = document.createElement("span"); n.textContent = name;
        const t = document.createElement("div"); t.className = "track"; t.dataset.cls = name;
        const v = document.createElement("div"); v.className = "val"; t.appendChild(v);
        const num = document.createElement("span"); num.className = "num";
        probs.append(n, t, num);
      }
    }
    const top = rec.probabilities.indexOf(Math.max(...rec.probabilities));
    rec.classes.forEach((name, i) => {
      const p = rec.probabilities[i] ?? 0;
      const track = probs.children[i * 3 + 1];
      track.classList.toggle("top", i === top);
      track.firstChild.style.width = `${(p * 100).toFixed(1)}%`;
      probs.children[i * 3 + 2].textContent = `${(p * 100).toFixed(0)} %`;
    });
  }
  const f = $("fsm");
  f.dataset.state = fsm.state;
  setText("fsm", fsm.text);
}

function renderRobot(r, control, now) {
  if (!r) { setText("robot-mode", "–"); return; }
  const m = $("robot-mode");
  m.dataset.mode = r.mode;
  setText("robot-mode", r.stopped_by_operator ? "stopped (latched: resume to release)" : r.mode);
  markStale(document.querySelector("section.robotstate"), "robot-stale", r.stale);
  markStale($("robot-camera"), "camera-stale", r.camera_frames > 0 && r.camera_stale);
  const idleText = r.stopped_by_operator ? "nothing: recognised actions are ignored until resume" : "nothing";
  setText("robot-action", r.executing ? `${r.executing} ${(r.progress * 100).toFixed(0)} %` : idleText);
  $("robot-progress").style.width = `${(r.executing ? r.progress * 100 : 0).toFixed(1)}%`;
  const origin = r.last_command_origin || "–";
  setText("robot-command", `last command from ${origin}${origin === "recognizer" ? ` (#${r.last_command_id})` : ""}`);
  setText("camera-info", r.camera_frames ? `frame ${r.camera_seq} (${r.camera_frames} received)` : "no image");
  if (control) {
    const applied = control.acked ? "applied" : "not yet acknowledged";
    setText("control-status", `${control.action} (command ${control.command_id}) ${applied}`);
  }
  if (r.age_s !== null && r.age_s < layout.staleS) {
    const last = endpointHistory[endpointHistory.length - 1];
    if (!last || now - last[0] >= 0.05) endpointHistory.push([now, ...r.endpoint]);
  }
  while (endpointHistory.length && now - endpointHistory[0][0] > HISTORY_S) endpointHistory.shift();
  drawEndpoint(now);
}

function drawSkeleton(sk, phase) {
  const c = $("skeleton");
  const g = c.getContext("2d");
  const W = c.width, H = c.height;
  g.fillStyle = "#0d0f12"; g.fillRect(0, 0, W, H);
  if (operatorFrame && performance.now() - operatorFrame.at < 1000) {
    g.drawImage(operatorFrame.bitmap, 0, 0, W, H);
  } else {
    g.strokeStyle = "#1b2027"; g.lineWidth = 1;
    for (let i = 1; i < 10; i++) {
      g.beginPath(); g.moveTo((i * W) / 10, 0); g.lineTo((i * W) / 10, H); g.stroke();
      g.beginPath(); g.moveTo(0, (i * H) / 10); g.lineTo(W, (i * H) / 10); g.stroke();
    }
  }
  if (!sk) { g.fillStyle = "#8b94a3"; g.font = "18px system-ui"; g.fillText("no observation yet", 20, 34); return; }
  const stale = sk.age_s !== null && sk.age_s > layout.staleS;
  g.globalAlpha = stale ? 0.35 : 1.0;
  const P = (n) => (n ? [n[0] * W, n[1] * H] : null);
  if (sk.box) {
    const [x1, y1, x2, y2] = sk.box;
    const trusted = sk.nodes[layout.objectNode] !== null;  // null: perception found the score too low
    g.strokeStyle = "#f0a500"; g.lineWidth = 2; g.setLineDash(trusted ? [] : [4, 4]);
    g.strokeRect(x1 * W, y1 * H, (x2 - x1) * W, (y2 - y1) * H);
    g.setLineDash([]);
    if (sk.box_score !== null && sk.box_score !== undefined) {
      g.fillStyle = "#f0a500"; g.font = "13px system-ui";
      g.fillText(`${sk.box_score.toFixed(2)}${trusted ? "" : " (not used)"}`, x1 * W + 2, Math.max(12, y1 * H - 4));
    }
  }
  const edgeColour = phase === "recognising" ? "#2fbf71" : phase === "get_ready" ? "#f0a500" : "#8b94a3";
  for (const [a, b] of layout.edges) {
    const pa = P(sk.nodes[a]), pb = P(sk.nodes[b]);
    if (!pa || !pb) continue;
    const objectEdge = a === layout.objectNode || b === layout.objectNode;
    g.strokeStyle = objectEdge ? "#4ea1ff" : edgeColour;
    g.lineWidth = objectEdge ? 2 : 4;
    g.setLineDash(objectEdge ? [8, 6] : []);
    g.beginPath(); g.moveTo(...pa); g.lineTo(...pb); g.stroke();
  }
  g.setLineDash([]);
  sk.nodes.forEach((n, i) => {
    const p = P(n);
    if (!p) return;
    g.beginPath();
    if (i === layout.objectNode) { g.fillStyle = "#4ea1ff"; g.rect(p[0] - 9, p[1] - 9, 18, 18); }
    else { g.fillStyle = "#ffffff"; g.arc(p[0], p[1], 6, 0, 2 * Math.PI); }
    g.fill();
  });
  const missing = sk.nodes.filter((n) => !n).length;
  g.globalAlpha = 1.0;
  g.fillStyle = "#8b94a3"; g.font = "14px system-ui";
  g.fillText(`${sk.source} · frame ${sk.seq}${missing ? ` · ${missing} node(s) missing` : ""}${stale ? " · stale" : ""}`, 10, H - 10);
  setText("operator-source", sk.source);
}

function drawEndpoint(now) {
  const c = $("endpoint");
  const g = c.getContext("2d");
  const W = c.width, H = c.height;
  g.fillStyle = "#0d0f12"; g.fillRect(0, 0, W, H);
  if (endpointHistory.length < 2) return;
  let lo = Infinity, hi = -Infinity;
  for (const s of endpointHistory) for (let k = 1; k < 4; k++) { lo = Math.min(lo, s[k]); hi = Math.max(hi, s[k]); }
  const pad = Math.max(0.02, (hi - lo) * 0.1);
  lo -= pad; hi += pad;
  const X = (t) => W - ((now - t) / HISTORY_S) * W;
  const Y = (v) => H - ((v - lo) / (hi - lo)) * H;
  g.fillStyle = "#59616d"; g.font = "11px system-ui";
  g.fillText(`${hi.toFixed(2)}`, 4, 12); g.fillText(`${lo.toFixed(2)}`, 4, H - 4);
  ["#ff6b6b", "#51cf66", "#4ea1ff"].forEach((colour, k) => {
    g.strokeStyle = colour; g.lineWidth = 2; g.beginPath();
    endpointHistory.forEach((s, i) => (i ? g.lineTo(X(s[0]), Y(s[k + 1])) : g.moveTo(X(s[0]), Y(s[k + 1]))));
    g.stroke();
  });
}

$("stop").addEventListener("click", () => sendControl("stop"));
$("resume").addEventListener("click", () => sendControl("resume"));
document.addEventListener("keydown", (ev) => { if (ev.code === "Escape") { ev.preventDefault(); sendControl("stop"); } });
connect();
