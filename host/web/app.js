// The live view's page: one WebSocket to the daemon (or to the studio's floor, which relays
// every actor's daemon), state.js to understand it, view3d.js to draw the skeletons, the DOM
// for the rest. The panels and buttons are the selected actor's. window.suitlink exposes the
// state for tests.
import {
  actorState, applyFloorMessage, createFloor, createState, isStudio, linkSummary, sensorRows,
  skeleton,
} from "./state.js";
import { SkeletonView } from "./view3d.js";

const floor = createFloor();
const token = new URLSearchParams(location.hash.slice(1)).get("token");
const view = new SkeletonView(document.getElementById("view"));
let socket = null;
let nextId = 1;
const pending = new Map();
// what the page saw when, for tests and for the curious: per sensor of the selected actor, the
// daemon's time of the first pose without it and the page's time its row turned red
const seen = { missingSinceWallMs: {}, redAtMs: {}, backAtMs: {} };
const empty = createState();
function selected() {
  return floor.selected == null ? empty : actorState(floor, floor.selected);
}
window.suitlink = {
  floor, view, requests: pending, seen,
  get state() { return selected(); }, // the selected actor's
  select(name) { choose(name); },
};

function connect() {
  socket = new WebSocket(`ws://${location.host}/ws`);
  socket.onopen = () => { floor.connected = true; };
  socket.onclose = () => {
    floor.connected = false;
    for (const s of floor.states.values()) s.connected = false;
    setTimeout(connect, 1000); // the daemon restarted, or the network blinked
  };
  socket.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    applyFloorMessage(floor, msg, Date.now());
    if (msg.t === "hello") showActors();
    if (msg.t === "pose" && (isStudio(floor) ? msg.actor : "") === floor.selected) {
      msg.present.forEach((p, i) => {
        if (!p && seen.missingSinceWallMs[i] == null) seen.missingSinceWallMs[i] = msg.wall_us / 1000;
      });
    }
  };
}

function send(command) {
  if (!socket || socket.readyState !== WebSocket.OPEN) {
    document.getElementById("reply").textContent = "not connected to the daemon";
    return;
  }
  const id = nextId++;
  const who = isStudio(floor) ? floor.selected : null;
  pending.set(id, who ? `${who}: ${command}` : command);
  socket.send(JSON.stringify(who ? { id, command, token, actor: who } : { id, command, token }));
  document.getElementById("reply").textContent = `${pending.get(id)}: sent`;
}

// The studio's actors, one button each: the panels, the buttons and the camera are the
// selected one's. A daemon's own page has no such row.
function showActors() {
  const nav = document.getElementById("actors");
  nav.hidden = !isStudio(floor);
  nav.innerHTML = "";
  for (const a of floor.actors) {
    if (!isStudio(floor)) break;
    const b = document.createElement("button");
    b.textContent = a.name;
    b.dataset.actor = a.name;
    b.addEventListener("click", () => choose(a.name));
    nav.appendChild(b);
  }
  markSelected();
}

function markSelected() {
  for (const b of document.querySelectorAll("#actors button")) {
    const st = actorState(floor, b.dataset.actor).status;
    b.className = `${b.dataset.actor === floor.selected ? "selected " : ""}` +
      `${st && st.state === "streaming" ? "ok" : "off"}`;
  }
}

function choose(name) {
  if (!floor.states.has(name) && !floor.actors.some((a) => a.name === name)) return;
  floor.selected = name;
  for (const k of Object.keys(seen)) seen[k] = {};
  shownStatus = shownReply = null;
  markSelected();
}

document.getElementById("ghost").addEventListener("change", (ev) => {
  view.setGhostVisible(ev.target.checked);
});

for (const b of document.querySelectorAll("button[data-command]")) {
  b.addEventListener("click", () => send(b.dataset.command));
}

function fmt(v, digits = 1, unit = "") {
  return v == null ? "–" : `${Number(v).toFixed(digits)}${unit}`;
}

function drawChart(canvas, values) {
  const ctx = canvas.getContext("2d");
  const w = (canvas.width = canvas.clientWidth), h = (canvas.height = canvas.clientHeight);
  ctx.clearRect(0, 0, w, h);
  const pts = values.filter((v) => v != null);
  if (!pts.length) return;
  const hi = Math.max(...pts) || 1;
  ctx.strokeStyle = "#58a6ff";
  ctx.beginPath();
  values.forEach((v, i) => {
    if (v == null) return;
    const x = (i / Math.max(values.length - 1, 1)) * w, y = h - 2 - (v / hi) * (h - 4);
    i ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
  });
  ctx.stroke();
  ctx.fillStyle = "#8b949e";
  ctx.fillText(fmt(pts[pts.length - 1]), w - 40, 10);
}

let shownReply = null;
let shownStatus = null;

function refreshPanels() {
  const state = selected();
  const link = linkSummary(state);
  const badge = document.getElementById("link");
  badge.textContent = (isStudio(floor) ? `${floor.selected}: ` : "") + link.state;
  badge.className = `badge ${link.state === "streaming" ? "ok" : state.connected ? "off" : "bad"}`;
  document.getElementById("calibration").textContent = link.calibration || "";
  document.getElementById("rates").textContent =
    `frames ${fmt(link.frameRate)}/s · poses ${fmt(link.poseRate)}/s · ` +
    `datagrams ${fmt(link.datagramRate)}/s · lost ${link.lost} · ` +
    `latency p50 ${fmt(link.latencyP50, 2)} ms p99 ${fmt(link.latencyP99, 2)} ms · ` +
    `page p99 ${fmt(link.pageLatencyP99, 1)} ms`;
  const rec = Object.entries((state.status && state.status.recordings) || {})
    .filter(([, path]) => path).map(([kind, path]) => `${kind} → ${path}`);
  document.getElementById("recordings").textContent = rec.length ? rec.join("; ") : "not recording";
  document.getElementById("clock").textContent = link.clockOffsetMs == null ? "clock: not synced"
    : `clock offset ${fmt(link.clockOffsetMs, 3)} ms, drift ${fmt(link.driftPpm, 2)} ppm`;
  const rows = sensorRows(state);
  const body = document.querySelector("#sensors tbody");
  if (body.rows.length !== rows.length) {
    body.innerHTML = rows.map(() => "<tr>" + "<td></td>".repeat(9) + "</tr>").join("");
  }
  rows.forEach((r, i) => {
    const tr = body.rows[i];
    if (r.level === "bad" && tr.dataset.level !== "bad" && seen.redAtMs[i] == null) {
      seen.redAtMs[i] = Date.now();
    }
    if (r.level !== "bad" && tr.dataset.level === "bad" && seen.redAtMs[i] != null) {
      seen.backAtMs[i] = Date.now();
    }
    tr.className = r.level;
    tr.dataset.level = r.level;
    const cells = [r.name, r.state, fmt(r.battery, 0, " %"), fmt(r.rssi, 0, " dBm"),
      fmt(r.temperature, 1), r.flags.join(", "), r.gyro, r.mag, r.acc];
    cells.forEach((c, k) => { if (tr.cells[k].textContent !== c) tr.cells[k].textContent = c; });
  });
  if (state.status !== shownStatus) {
    shownStatus = state.status;
    for (const c of document.querySelectorAll("canvas[data-chart]")) {
      drawChart(c, state.charts[c.dataset.chart]);
    }
  }
  if (state.lastReply !== shownReply) {
    shownReply = state.lastReply;
    const r = shownReply;
    const what = pending.get(r.id) || r.command || "request";
    const body = r.reply;
    const text = body && typeof body === "object"
      ? (body.error || (typeof body.ok === "string" ? body.ok : JSON.stringify(body))) : body;
    document.getElementById("reply").textContent =
      `${what}: ${r.ok ? "" : "refused: "}${r.error || text || ""}`;
  }
  return rows;
}

const drawn = new Map(); // actor -> the pose version last drawn
let followed = null;
function frame() {
  const rows = refreshPanels();
  if (isStudio(floor)) markSelected();
  for (const a of floor.actors) {
    const st = actorState(floor, a.name);
    const follow = a.name === floor.selected;
    if (st.poseVersion === drawn.get(a.name) && !(follow && followed !== a.name)) continue;
    drawn.set(a.name, st.poseVersion);
    if (follow) followed = a.name;
    view.update(skeleton(st, "pose", a.offset), follow ? rows : sensorRows(st),
      st.sensorSegments, a.name, follow);
    if (st.truth) {
      view.updateGhost(skeleton(st, "truth", a.offset), a.name, follow);
      document.getElementById("ghost-control").hidden = false;
    }
  }
  view.render();
  requestAnimationFrame(frame);
}

connect();
requestAnimationFrame(frame);
