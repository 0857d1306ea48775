// The 3D mouse's translation/rotation mode switch: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { MODES, createSpaceMouse } from "../../gateway/web/js/devices/spacemouse.js";

const L = { linear: 0.1, angular: 0.5 };
const report = (...int16s) => {
  const b = new DataView(new ArrayBuffer(int16s.length * 2));
  int16s.forEach((v, i) => b.setInt16(i * 2, v, true));
  return b;
};
const near = (a, b, eps = 1e-4) => a.every((x, i) => Math.abs(x - b[i]) < eps) || assert.fail(`${a} != ${b}`);

test("spacemouse mode: 6-DoF, then translation only, then rotation only, then 6-DoF again", () => {
  const s = createSpaceMouse(L);
  // one combined report: the cap pushed away (device -y) and twisted (device -z: robot yaw +)
  s.handle({ reportId: 1, data: report(0, -350, 0, 0, 0, -350) });
  assert.equal(s.mode, "6dof");
  near(s.command().twist.v, [0.1, 0, 0]);
  near(s.command().twist.w, [0, 0, 0.5]);
  assert.deepEqual(s.handle({ type: "mode" }), []); // no action is sent for a mode change
  assert.equal(s.mode, "translation");
  near(s.command().twist.v, [0.1, 0, 0]);
  near(s.command().twist.w, [0, 0, 0]);
  s.handle({ type: "mode" });
  assert.equal(s.mode, "rotation");
  near(s.command().twist.v, [0, 0, 0]);
  near(s.command().twist.w, [0, 0, 0.5]);
  s.handle({ type: "mode" });
  assert.equal(s.mode, "6dof");
  s.handle({ type: "mode", mode: "rotation" }); // set directly
  assert.equal(s.mode, "rotation");
  s.handle({ type: "mode", mode: "nonsense" }); // unknown: cycles on like a button press
  assert.equal(s.mode, MODES[0]);
});

test("spacemouse mode: the clutch still holds in every mode, and the gamepad path obeys the mode too", () => {
  const s = createSpaceMouse(L);
  s.handle({ type: "mode", mode: "translation" });
  s.handleGamepad({ axes: [0, -1, 0, 0, 0, -1], buttons: [] });
  near(s.command().twist.v, [0.1, 0, 0]);
  near(s.command().twist.w, [0, 0, 0]);
  s.handleGamepad({ axes: [0, -1, 0, 0, 0, -1], buttons: [{ pressed: false }, { pressed: true }] });
  near(s.command().twist.v, [0, 0, 0]);
});
