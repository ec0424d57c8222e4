// The live view's state: what the daemon's messages say, reduced to what the page shows.
// Pure functions, no DOM, no three.js: tests/web/state.test.mjs runs them under Node.

export const HISTORY = 120; // chart points kept (30 s of status at 4 a second)

// Status bits of a stream frame entry (docs/protocol.md §5.5).
export const SATURATED = 0x01;
export const STALE = 0x02;
export const MAG_DISTURBED = 0x04;

export function createState() {
  return {
    schema: null,
    segments: [],
    parents: [],
    sensors: [],
    sensorSegments: [],
    pose: null, // the newest pose message
    truth: null, // the emulator's ground truth of the newest sample (the demo), if any
    poses: 0, // poses received
    poseVersion: 0,
    latencyMs: [], // wall-clock latency daemon -> page, newest last
    status: null,
    charts: { frameRate: [], poseRate: [], latencyP99: [], lost: [] },
    rates: { frame: null, pose: null, datagram: null },
    gyro: null, // per sensor: the router's gyro-bias calibration, as the page last heard of it
    lastReply: null,
    connected: false,
  };
}

function push(list, value, max = HISTORY) {
  list.push(value);
  if (list.length > max) list.splice(0, list.length - max);
}

// Apply one message (already parsed) at page time nowMs (Date.now(): the daemon's wall clock
// on the same machine, so wall_us gives the latency from dispatch to arrival).
export function applyMessage(state, msg, nowMs) {
  switch (msg.t) {
    case "hello":
      state.schema = msg.schema;
      state.segments = msg.segments;
      state.parents = msg.parents;
      state.sensors = msg.sensors;
      state.sensorSegments = msg.sensor_segments;
      break;
    case "pose":
      state.pose = msg;
      state.poses += 1;
      state.poseVersion += 1;
      if (typeof msg.wall_us === "number") push(state.latencyMs, nowMs - msg.wall_us / 1000, 512);
      break;
    case "status": {
      const prev = state.status;
      state.status = msg;
      const health = { ...(msg.health || {}) };
      if (prev && msg.at_s > prev.at_s) { // rates from the counters where the daemon gives none
        const dt = msg.at_s - prev.at_s;
        health.frame_rate_hz ??= (msg.frames - prev.frames) / dt;
        health.pose_rate_hz ??= (msg.poses - prev.poses) / dt;
        const sent = (st) => (st.outputs || []).reduce((a, o) => a + (o.sent || 0), 0);
        health.datagram_rate_hz = (sent(msg) - sent(prev)) / dt;
      }
      state.rates = { frame: health.frame_rate_hz ?? null, pose: health.pose_rate_hz ?? null,
        datagram: health.datagram_rate_hz ?? null };
      const cal = msg.calibration || {};
      if (/gyro/i.test(cal.kind || "")) {
        const n = (msg.sensors || []).length || 17;
        state.gyro = Array.from({ length: n }, (_, i) => {
          if (cal.state === "running") return "running";
          if (cal.ok_mask >> i & 1) return "calibrated";
          if (cal.failed_mask >> i & 1) return "failed: moved";
          return state.gyro ? state.gyro[i] : "not calibrated";
        });
      }
      const lat = msg.latency || {};
      const dec = msg.decoder || {};
      push(state.charts.frameRate, health.frame_rate_hz ?? null);
      push(state.charts.poseRate, health.pose_rate_hz ?? null);
      push(state.charts.latencyP99, lat.p99_us != null ? lat.p99_us / 1000 : null);
      push(state.charts.lost, dec.seq_lost ?? null);
      break;
    }
    case "truth":
      state.truth = msg;
      break;
    case "reply":
      state.lastReply = msg;
      break;
    default:
      break; // a newer daemon's message: ignored
  }
  return state;
}

// Percentile of a list of numbers (nearest rank), or null for an empty list.
export function percentile(values, p) {
  if (!values.length) return null;
  const sorted = [...values].sort((a, b) => a - b);
  const rank = Math.min(sorted.length - 1, Math.max(0, Math.ceil((p / 100) * sorted.length) - 1));
  return sorted[rank];
}

// One row per sensor: its name, a level for its colour and the cells of the table.
//   bad (red): not in the newest pose, or lost, or its value refused
//   warn (amber): saturated, magnetically disturbed, stale, battery under 20 %
//   ok (green); off (grey) before any pose
export function sensorRows(state) {
  const pose = state.pose;
  const st = state.status || {};
  const words = st.sensors || [];
  const health = st.sensor_health || {};
  const mags = st.magnetometers || [];
  const accs = st.accelerometers || [];
  return state.sensors.map((name, i) => {
    const present = pose ? pose.present[i] === 1 : false;
    const bits = pose ? pose.status[i] : 0;
    const word = words[i] || (pose ? "ok" : "no data");
    const h = health[String(i)] || {};
    const mag = mags[i] || {};
    const acc = accs[i] || {};
    const flags = [];
    if (bits & SATURATED) flags.push("saturated");
    if (bits & MAG_DISTURBED) flags.push("magnetic");
    if (bits & STALE) flags.push("stale");
    let level = "ok";
    if (!pose) level = "off";
    else if (!present || word === "lost" || word === "invalid") level = "bad";
    else if (flags.length || word !== "ok" || (h.battery_pct != null && h.battery_pct < 20)) level = "warn";
    return {
      index: i,
      name,
      level,
      present,
      state: present ? word : "missing",
      battery: h.battery_pct ?? null,
      rssi: h.rssi_dbm ?? null,
      temperature: h.temperature_c ?? null,
      flags,
      gyro: state.gyro ? state.gyro[i] : "not calibrated",
      mag: mag.calibrated ? `calibrated (${mag.source || "?"})`
        : mag.coverage != null ? `${Math.round(mag.coverage * 100)} % covered` : "not calibrated",
      // uncalibrated and laid in more than one way (the routine under way; a worn sensor is
      // still upright only): the sides it still needs up
      acc: acc.calibrated ? `calibrated (${acc.source || "?"})`
        : acc.poses > 1 && acc.missing && acc.missing.length ? `needs ${acc.missing.join(" ")} up`
          : "not calibrated",
    };
  });
}

// Joint positions of the newest pose (or of the emulator's truth) in three.js axes (x east,
// y up, z south: ENU's north is three's -z), and the bones as (parent, child) index pairs.
// offset: where the actor stands on the studio's floor, [east, north] metres.
export function skeleton(state, which = "pose", offset = [0, 0]) {
  const msg = which === "truth" ? state.truth : state.pose;
  if (!msg) return null;
  const [oe, on] = offset;
  const joints = msg.joints.map(([e, n, u]) => [e + oe, u, -(n + on)]);
  const bones = [];
  state.parents.forEach((p, i) => {
    if (p >= 0) bones.push([p, i]);
  });
  return { joints, bones };
}

// The words of the link line: state, rates, loss, latency, clock.
export function linkSummary(state) {
  const st = state.status;
  if (!st) return { state: state.connected ? "waiting for the daemon" : "not connected" };
  const dec = st.decoder || {};
  const lat = st.latency || {};
  const clock = st.clock || null;
  return {
    state: st.state,
    calibration: st.calibration_state,
    frameRate: state.rates.frame,
    poseRate: state.rates.pose,
    datagramRate: state.rates.datagram,
    lost: dec.seq_lost ?? 0,
    crcErrors: dec.crc_errors ?? 0,
    latencyP50: lat.p50_us != null ? lat.p50_us / 1000 : null,
    latencyP99: lat.p99_us != null ? lat.p99_us / 1000 : null,
    clockOffsetMs: clock ? clock.offset_us / 1000 : null,
    driftPpm: clock ? clock.drift_ppm : null,
    pageLatencyP99: percentile(state.latencyMs, 99),
  };
}

// The floor: one state per actor. A daemon's own page has one actor, "" (its messages name
// none); the studio's floor lists its actors in its hello and names one in every message.
export function createFloor() {
  return { hello: null, actors: [], states: new Map(), selected: null, connected: false };
}

export function actorState(floor, name) {
  let s = floor.states.get(name);
  if (!s) {
    s = createState();
    if (floor.hello) applyMessage(s, floor.hello, 0);
    floor.states.set(name, s);
    if (!floor.actors.some((a) => a.name === name)) {
      floor.actors.push({ name, id: null, offset: [0, 0] });
    }
    if (floor.selected == null) floor.selected = name;
  }
  s.connected = floor.connected;
  return s;
}

export function applyFloorMessage(floor, msg, nowMs) {
  if (msg.t === "hello") {
    floor.hello = msg;
    floor.actors = (msg.actors || [{ name: "", id: null, offset: [0, 0] }])
      .map((a) => ({ name: a.name, id: a.id ?? null, offset: a.offset || [0, 0] }));
    for (const a of floor.actors) applyMessage(actorState(floor, a.name), msg, nowMs);
    if (!floor.actors.some((a) => a.name === floor.selected)) floor.selected = floor.actors[0].name;
    return floor;
  }
  // a daemon's own status names its actor too: only the floor routes by it
  applyMessage(actorState(floor, isStudio(floor) ? msg.actor ?? "" : ""), msg, nowMs);
  return floor;
}

// Whether this page is the studio's floor (its requests must name an actor).
export function isStudio(floor) {
  return Boolean(floor.hello && floor.hello.actors);
}
