// The robot station's HUD line and frame report: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { LatencyMeter } from "../../gateway/web/js/latency.js";
import { ShownFrame, robotControl } from "../../gateway/web/js/robot.js";
import { controlStatus } from "../../gateway/web/js/session.js";

const OK = { text: "ok", alert: false };
const robot = (over) => ({ hold: null, estop: false, fault: null, recover: null, cutoff: false, ...over });

test("a simulation state keeps the simulation's line", () => {
  assert.deepEqual(robotControl({ cutoff: false }, OK), OK);
  assert.deepEqual(robotControl(null, OK), OK);
  assert.deepEqual(robotControl(robot({}), OK), OK); // a robot under control
});

test("holds say why", () => {
  assert.equal(robotControl(robot({ hold: "stale_video" }), OK).text, "held: stale video (your picture froze or has not started)");
  assert.match(robotControl(robot({ hold: "stale_command" }), OK).text, /^held: stale command/);
  assert.match(robotControl(robot({ hold: "link_lost" }), OK).text, /^held: the station lost its bus/);
  assert.equal(robotControl(robot({ hold: "no_command" }), OK).alert, false);
  assert.equal(robotControl(robot({ hold: "some_new_gate" }), OK).text, "held: some new gate");
});

test("estop and faults say how to recover, ahead of everything", () => {
  const missing = controlStatus("gamepad", { pads: [] }, null);
  assert.deepEqual(robotControl(robot({ estop: true, hold: "estop" }), missing), { text: "STOPPED: press Reset to resume", alert: true });
  const fault = { mode: "reflex", errors: ["cartesian_reflex"], message: "aborted", recover: "send reset" };
  assert.equal(robotControl(robot({ hold: "fault", fault }), OK).text, "reflex: cartesian_reflex — press Reset");
  const lost = { mode: "disconnected", errors: [], message: "NetworkException: UDP receive: Timeout", recovery_failed: true };
  assert.equal(
    robotControl(robot({ hold: "fault", fault: lost }), OK).text,
    "fault: the station lost its connection to the arm — press Reset (the recovery did not take: press it again)",
  );
  const frozen = { mode: "stale_state", errors: ["stale_state"], message: "the arm's state stopped updating" };
  assert.equal(
    robotControl(robot({ hold: "fault", fault: frozen }), OK).text,
    "fault: the arm stopped answering (its state froze) — press Reset",
  );
});

test("a missing device and the cut-off keep their own words", () => {
  const missing = controlStatus("gamepad", { pads: [] }, null);
  assert.deepEqual(robotControl(robot({ hold: "stale_command" }), missing), missing);
  const cut = controlStatus("keyboard", {}, robot({ hold: "cutoff", cutoff: true }));
  assert.deepEqual(robotControl(robot({ hold: "cutoff", cutoff: true }), cut), cut);
});

test("the shown frame is reported as the worker's tick, -1 before the first", () => {
  let cb = null;
  const el = { requestVideoFrameCallback: (f) => (cb = f) };
  const shown = new ShownFrame(el);
  const meter = new LatencyMeter();
  assert.equal(shown.tick(meter), -1);
  meter.setClock({ rtp: 1000, tick: 50, rtp_per_tick: 4500 });
  assert.equal(shown.tick(meter), -1); // a clock but no frame yet
  cb(0, { rtpTimestamp: 1000 + 3 * 4500 });
  assert.equal(shown.tick(meter), 53);
  cb(0, { rtpTimestamp: 1000 + 4 * 4500 }); // it keeps watching
  assert.equal(shown.tick(meter), 54);
  shown.reset();
  assert.equal(shown.tick(meter), -1);
  assert.equal(new ShownFrame({}).tick(meter), undefined); // no requestVideoFrameCallback: not reported
});
