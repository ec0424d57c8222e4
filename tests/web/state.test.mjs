// The live view's state logic (host/web/state.js), under Node's own test runner.
import { test } from "node:test";
import assert from "node:assert/strict";

import {
  HISTORY, actorState, applyFloorMessage, applyMessage, createFloor, createState, isStudio,
  linkSummary, percentile, sensorRows, skeleton,
} from "../../host/web/state.js";

const SEGMENTS = Array.from({ length: 23 }, (_, i) => `seg${i}`);
const PARENTS = [-1, ...Array.from({ length: 22 }, (_, i) => i)];
const SENSORS = Array.from({ length: 17 }, (_, i) => `sensor${i}`);

function hello(state) {
  return applyMessage(state, { t: "hello", schema: 1, segments: SEGMENTS, parents: PARENTS,
    sensors: SENSORS, sensor_segments: SENSORS.map((_, i) => i) }, 0);
}

function pose(seq, { present = Array(17).fill(1), status = Array(17).fill(0), wallUs = 0 } = {}) {
  return { t: "pose", seq, wall_us: wallUs, present, status,
    joints: SEGMENTS.map((_, i) => [i, 2 * i, 3 * i]) };
}

test("a pose counts, keeps the newest and measures its latency", () => {
  const s = hello(createState());
  applyMessage(s, pose(1, { wallUs: 1_000_000 }), 1_004);
  applyMessage(s, pose(2, { wallUs: 1_010_000 }), 1_012);
  assert.equal(s.poses, 2);
  assert.equal(s.pose.seq, 2);
  assert.deepEqual(s.latencyMs, [4, 2]);
  assert.equal(percentile(s.latencyMs, 99), 4);
});

test("the skeleton is in three.js axes: east, up, south", () => {
  const s = hello(createState());
  assert.equal(skeleton(s), null);
  applyMessage(s, pose(1), 0);
  const sk = skeleton(s);
  assert.deepEqual(sk.joints[2], [2, 6, -4]); // ENU (2, 4, 6) -> (e, u, -n)
  assert.equal(sk.bones.length, 22);
  assert.deepEqual(sk.bones[0], [0, 1]);
});

test("a sensor missing from the pose is red, saturated or disturbed amber", () => {
  const s = hello(createState());
  assert.ok(sensorRows(s).every((r) => r.level === "off"));
  const present = Array(17).fill(1);
  present[5] = 0;
  const status = Array(17).fill(0);
  status[3] = 0x01;
  status[4] = 0x04;
  applyMessage(s, pose(1, { present, status }), 0);
  applyMessage(s, { t: "status", sensors: Array(17).fill("ok"),
    sensor_health: { 7: { battery_pct: 12, rssi_dbm: -60, temperature_c: 31 } },
    magnetometers: SENSORS.map((_, i) => (i === 0 ? { calibrated: true, source: "file" }
      : { calibrated: false, coverage: 0.5 })),
    accelerometers: SENSORS.map((_, i) => (i === 0 ? { calibrated: true, source: "fit", poses: 18, missing: [] }
      : i === 1 ? { calibrated: false, poses: 4, missing: ["−y", "−z"] }
        : { calibrated: false, poses: 1, missing: ["+x", "−x", "+y", "−y", "−z"] })) }, 0);
  const rows = sensorRows(s);
  assert.equal(rows[5].level, "bad");
  assert.equal(rows[5].state, "missing");
  assert.equal(rows[3].level, "warn");
  assert.deepEqual(rows[3].flags, ["saturated"]);
  assert.deepEqual(rows[4].flags, ["magnetic"]);
  assert.equal(rows[7].level, "warn"); // a low battery
  assert.equal(rows[7].battery, 12);
  assert.equal(rows[0].mag, "calibrated (file)");
  assert.equal(rows[1].mag, "50 % covered");
  assert.equal(rows[0].acc, "calibrated (fit)");
  assert.equal(rows[1].acc, "needs −y −z up");
  assert.equal(rows[2].acc, "not calibrated");
  assert.equal(rows[2].level, "ok");
});

test("status feeds the charts, bounded, and the link line", () => {
  const s = hello(createState());
  for (let k = 0; k < HISTORY + 10; k++) {
    applyMessage(s, { t: "status", state: "streaming", health: { frame_rate_hz: 100 + k },
      latency: { p50_us: 900, p99_us: 2500 }, decoder: { seq_lost: k },
      clock: { offset_us: 1500, drift_ppm: 3.5 } }, 0);
  }
  assert.equal(s.charts.frameRate.length, HISTORY);
  assert.equal(s.charts.frameRate.at(-1), 100 + HISTORY + 9);
  const l = linkSummary(s);
  assert.equal(l.state, "streaming");
  assert.equal(l.latencyP99, 2.5);
  assert.equal(l.clockOffsetMs, 1.5);
  assert.equal(l.lost, HISTORY + 9);
});

test("replies are kept and unknown messages ignored", () => {
  const s = createState();
  applyMessage(s, { t: "reply", id: 3, ok: false, error: "no" }, 0);
  applyMessage(s, { t: "from-the-future", x: 1 }, 0);
  assert.equal(s.lastReply.id, 3);
  assert.equal(linkSummary(s).state, "not connected");
});

test("without the daemon's health figures, the rates come from the counters", () => {
  const s = createState();
  applyMessage(s, { t: "status", at_s: 1.0, frames: 100, poses: 90, health: null,
    outputs: [{ sent: 10 }, { sent: 5 }] }, 0);
  applyMessage(s, { t: "status", at_s: 1.5, frames: 150, poses: 130, health: null,
    outputs: [{ sent: 40 }, { sent: 35 }] }, 0);
  assert.equal(s.rates.frame, 100);
  assert.equal(s.rates.pose, 80);
  assert.equal(s.rates.datagram, 120);
  assert.equal(linkSummary(s).frameRate, 100);
});

test("the router's gyro-bias calibration, per sensor, is remembered", () => {
  const s = hello(createState());
  applyMessage(s, pose(1), 0);
  assert.equal(sensorRows(s)[0].gyro, "not calibrated");
  const sensors = Array(17).fill("ok");
  applyMessage(s, { t: "status", sensors, calibration: { kind: "gyro", state: "running" } }, 0);
  assert.equal(sensorRows(s)[3].gyro, "running");
  applyMessage(s, { t: "status", sensors,
    calibration: { kind: "gyro", state: "done", ok_mask: 0b1011, failed_mask: 0b0100 } }, 0);
  const rows = sensorRows(s);
  assert.deepEqual(rows.slice(0, 4).map((r) => r.gyro),
    ["calibrated", "calibrated", "failed: moved", "calibrated"]);
  applyMessage(s, { t: "status", sensors, calibration: { kind: "mag", state: "running" } }, 0);
  assert.equal(sensorRows(s)[2].gyro, "failed: moved"); // a later magnetometer run keeps it
});

test("the emulator's truth is a second skeleton", () => {
  const s = hello(createState());
  applyMessage(s, { t: "truth", seq: 4, joints: SEGMENTS.map((_, i) => [i, 0, 1]) }, 0);
  assert.equal(skeleton(s), null); // no pose yet
  const ghost = skeleton(s, "truth");
  assert.deepEqual(ghost.joints[3], [3, 1, -0]);
});

test("the floor keeps a state per actor, routed by the message's actor", () => {
  const f = createFloor();
  applyFloorMessage(f, { t: "hello", schema: 1, segments: SEGMENTS, parents: PARENTS,
    sensors: SENSORS, sensor_segments: SENSORS.map((_, i) => i),
    actors: [{ name: "alice", id: 1, offset: [0, 0] }, { name: "bob", id: 2, offset: [1.5, 0] }] },
  0);
  assert.ok(isStudio(f));
  assert.equal(f.selected, "alice");
  applyFloorMessage(f, { ...pose(1), actor: "bob" }, 0);
  applyFloorMessage(f, { ...pose(2), actor: "bob" }, 0);
  applyFloorMessage(f, { t: "status", state: "streaming", actor: "alice" }, 0);
  assert.equal(actorState(f, "bob").poses, 2);
  assert.equal(actorState(f, "alice").poses, 0);
  assert.equal(actorState(f, "alice").status.state, "streaming");
  assert.equal(actorState(f, "bob").status, null);
  // every actor's state knows the skeleton from the one hello
  assert.equal(actorState(f, "bob").parents.length, 23);
  // bob stands 1.5 m east of alice: his joints move by the offset, in three.js axes
  const sk = skeleton(actorState(f, "bob"), "pose", [1.5, 2.0]);
  assert.deepEqual(sk.joints[2], [3.5, 6, -6]); // ENU (2+1.5, 4+2, 6) -> (e, u, -n)
});

test("a daemon's own page is a floor of one unnamed actor", () => {
  const f = createFloor();
  applyFloorMessage(f, { t: "hello", schema: 1, segments: SEGMENTS, parents: PARENTS,
    sensors: SENSORS, sensor_segments: SENSORS.map((_, i) => i) }, 0);
  assert.ok(!isStudio(f));
  assert.equal(f.selected, "");
  applyFloorMessage(f, pose(1), 0);
  applyFloorMessage(f, { t: "status", state: "streaming", actor: "suit" }, 0);
  assert.equal(actorState(f, "").poses, 1);
  assert.equal(actorState(f, "").status.state, "streaming"); // the daemon's name is not a route
  assert.deepEqual(f.actors.map((a) => a.name), [""]);
});
