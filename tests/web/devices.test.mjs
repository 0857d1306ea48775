// Device mappings with recorded input sequences: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { createGamepad } from "../../gateway/web/js/devices/gamepad.js";
import { createKeyboard } from "../../gateway/web/js/devices/keyboard.js";
import { createPhone, orientationToQuat } from "../../gateway/web/js/devices/phone.js";
import { createSpaceMouse, parseReport } from "../../gateway/web/js/devices/spacemouse.js";
import { createVR } from "../../gateway/web/js/devices/vr.js";
import { createDevice } from "../../gateway/web/js/devices/index.js";
import { xrToRobot } from "../../gateway/web/js/devices/common.js";

const L = { linear: 0.1, angular: 0.5 };
const near = (a, b, eps = 1e-4) => a.every((x, i) => Math.abs(x - b[i]) < eps) || assert.fail(`${a} != ${b}`);

test("keyboard: WASD/QE translate, arrows/ZX rotate, space toggles the gripper, shift is the clutch", () => {
  const k = createKeyboard(L);
  const rec = (type, code, extra = {}) => k.handle({ type, code, ...extra });
  assert.deepEqual(k.command(), { mode: "twist", twist: { v: [0, 0, 0], w: [0, 0, 0] } });
  rec("keydown", "KeyW");
  rec("keydown", "KeyA");
  near(k.command().twist.v, [0.1, 0.1, 0]);
  rec("keydown", "KeyS"); // opposite keys cancel
  near(k.command().twist.v, [0, 0.1, 0]);
  rec("keyup", "KeyS");
  rec("keyup", "KeyA");
  rec("keydown", "KeyE");
  near(k.command().twist.v, [0.1, 0, -0.1]);
  rec("keydown", "ArrowLeft");
  rec("keydown", "KeyZ");
  near(k.command().twist.w, [0.5, 0, 0.5]);
  rec("keydown", "ShiftLeft");
  near(k.command().twist.v, [0, 0, 0]);
  near(k.command().twist.w, [0, 0, 0]);
  rec("keyup", "ShiftLeft");
  near(k.command().twist.v, [0.1, 0, -0.1]);
  assert.deepEqual(rec("keydown", "Space"), [{ type: "gripper", closed: true }]);
  assert.deepEqual(rec("keydown", "Space", { repeat: true }), []); // auto-repeat does not toggle
  rec("keyup", "Space");
  assert.deepEqual(rec("keydown", "Space"), [{ type: "gripper", closed: false }]);
  k.handle({ type: "blur" }); // focus lost: no stuck keys
  near(k.command().twist.v, [0, 0, 0]);
});

const pad = (axes, pressed = {}) => ({
  axes,
  buttons: Array.from({ length: 17 }, (_, i) => ({ pressed: !!pressed[i], value: pressed[i] ? (pressed[i] === true ? 1 : pressed[i]) : 0 })),
});

test("gamepad: sticks with dead zone, triggers for z, A toggles gripper once per press, B clutch", () => {
  const g = createGamepad(L);
  g.handle(pad([0.05, -0.08, 0, 0])); // stick noise
  near(g.command().twist.v, [0, 0, 0]);
  g.handle(pad([0, -1, 0.56, 0], { 7: 0.5 })); // full forward, right stick right, RT half
  const c = g.command().twist;
  near(c.v, [0.1, 0, 0.05]);
  near(c.w, [0, 0, -0.25]);
  assert.deepEqual(g.handle(pad([0, 0, 0, 0], { 0: true })), [{ type: "gripper", closed: true }]);
  assert.deepEqual(g.handle(pad([0, 0, 0, 0], { 0: true })), []); // still held
  g.handle(pad([0, 0, 0, 0]));
  assert.deepEqual(g.handle(pad([0, 0, 0, 0], { 0: true })), [{ type: "gripper", closed: false }]);
  assert.deepEqual(g.handle(pad([0, 0, 0, 0], { 3: true })), [{ type: "reset" }]);
  g.handle(pad([1, 1, 1, 1], { 1: true }));
  near(g.command().twist.v, [0, 0, 0]);
});

const report = (...int16s) => {
  const b = new DataView(new ArrayBuffer(int16s.length * 2));
  int16s.forEach((v, i) => b.setInt16(i * 2, v, true));
  return b;
};

test("spacemouse: WebHID reports (split and combined) map to robot axes; buttons", () => {
  assert.deepEqual(parseReport(1, report(350, 0, 0)), { t: [1, 0, 0] });
  assert.deepEqual(parseReport(3, new Uint8Array([2])), { buttons: 2 });
  const s = createSpaceMouse(L);
  s.handle({ reportId: 1, data: report(0, -350, 0) }); // cap pushed forward (away from the operator)
  near(s.command().twist.v, [0.1, 0, 0]);
  s.handle({ reportId: 1, data: report(175, 0, -350) }); // right and lifted
  near(s.command().twist.v, [0, -0.0474, 0.1], 1e-3);
  s.handle({ reportId: 2, data: report(0, 0, 350) }); // twisted clockwise seen from above
  near(s.command().twist.w, [0, 0, -0.5]);
  s.handle({ reportId: 1, data: report(0, 0, 0, 0, 0, 0) }); // newer devices: 12-byte report 1
  near(s.command().twist.w, [0, 0, 0]);
  assert.deepEqual(s.handle({ reportId: 3, data: new Uint8Array([1]) }), [{ type: "gripper", closed: true }]);
  s.handle({ reportId: 3, data: new Uint8Array([2]) });
  s.handle({ reportId: 1, data: report(0, -350, 0) });
  near(s.command().twist.v, [0, 0, 0]); // right button: clutch
  const g = createSpaceMouse(L); // the Gamepad API mapping of the same device
  g.handleGamepad({ axes: [0, -1, 0, 0, 0, 0], buttons: [] });
  near(g.command().twist.v, [0.1, 0, 0]);
});

test("xr frame to robot frame: forward is -z, left is -x, up is +y", () => {
  const { p, q } = xrToRobot({ x: 0.1, y: 0.2, z: -0.3 }, { x: 0, y: 0, z: 0, w: 1 });
  near(p, [0.3, -0.1, 0.2]);
  near(q, [1, 0, 0, 0]);
  // 90 degrees about XR's y (up) is 90 degrees about the robot's z (yaw)
  const s = Math.SQRT1_2;
  near(xrToRobot({ x: 0, y: 0, z: 0 }, { x: 0, y: s, z: 0, w: s }).q, [s, 0, 0, s]);
});

test("phone: WebXR pose with the clutch; iOS orientation plus touch drags", () => {
  const ph = createPhone({ metresPerPx: 0.001 });
  assert.equal(ph.command(), null); // nothing until a pose is known
  ph.handle({ type: "xrpose", position: { x: 0, y: 0, z: -0.05 }, orientation: { x: 0, y: 0, z: 0, w: 1 } });
  assert.deepEqual(ph.command(), { mode: "pose", pose: { p: [0.05, 0, 0], q: [1, 0, 0, 0] }, engaged: false });
  ph.handle({ type: "clutch", down: true });
  assert.equal(ph.command().engaged, true);
  const ios = createPhone({ metresPerPx: 0.001 });
  ios.handle({ type: "orientation", alpha: 90, beta: 0, gamma: 0 });
  near(ios.command().pose.q, [Math.SQRT1_2, 0, 0, Math.SQRT1_2]);
  ios.handle({ type: "drag", dx: 20, dy: -50, plane: "xy" }); // finger up and right
  ios.handle({ type: "drag", dx: 0, dy: -10, plane: "z" });
  near(ios.command().pose.p, [0.05, -0.02, 0.01]);
  near(orientationToQuat(0, 90, 0), [Math.SQRT1_2, Math.SQRT1_2, 0, 0]);
  assert.deepEqual(ios.handle({ type: "gripper" }), [{ type: "gripper", closed: true }]);
});

test("vr: squeeze engages, trigger closes with hysteresis, A resets", () => {
  const vr = createVR();
  const frame = (pos, buttons) => vr.handle({ type: "xrinput", position: pos, orientation: { x: 0, y: 0, z: 0, w: 1 }, buttons });
  const B = (trigger, squeeze, a = false) => [{ pressed: trigger > 0.5, value: trigger }, { pressed: squeeze, value: squeeze ? 1 : 0 }, {}, {}, { pressed: a, value: a ? 1 : 0 }];
  assert.deepEqual(frame({ x: 0, y: 1.2, z: -0.4 }, B(0, false)), []);
  assert.equal(vr.command().engaged, false);
  frame({ x: 0, y: 1.2, z: -0.5 }, B(0.2, true));
  near(vr.command().pose.p, [0.5, 0, 1.2]);
  assert.equal(vr.command().engaged, true);
  assert.deepEqual(frame({ x: 0, y: 1.2, z: -0.5 }, B(0.7, true)), [{ type: "gripper", closed: true }]);
  assert.deepEqual(frame({ x: 0, y: 1.2, z: -0.5 }, B(0.5, true)), []); // inside the hysteresis band
  assert.deepEqual(frame({ x: 0, y: 1.2, z: -0.5 }, B(0.3, true)), [{ type: "gripper", closed: false }]);
  assert.deepEqual(frame({ x: 0, y: 1.2, z: -0.5 }, B(0, true, true)), [{ type: "reset" }]);
});

test("every device fits the command schema's bounds", () => {
  for (const kind of ["keyboard", "gamepad", "spacemouse", "phone", "vr"]) {
    const d = createDevice(kind, L);
    const c = d.command();
    if (c === null) continue;
    for (const x of [...c.twist.v, ...c.twist.w]) assert.ok(Math.abs(x) <= 5);
  }
  assert.throws(() => createDevice("script", L));
});

test("motion scaling multiplies the motion since the engage point, latched per engage", async () => {
  const { motionScaler } = await import("../../gateway/web/js/devices/common.js");
  const s = motionScaler(0.5);
  assert.deepEqual(s.apply([1, 1, 1], false), [1, 1, 1]);
  assert.deepEqual(s.apply([1, 1, 1], true), [1, 1, 1]); // engage: no jump
  assert.deepEqual(s.apply([1.2, 1, 0.8], true), [1.1, 1, 0.9]);
  s.scale = 2; // mid-motion: latched until the next engage
  assert.deepEqual(s.apply([1.2, 1, 0.8], true), [1.1, 1, 0.9]);
  s.apply([1.2, 1, 0.8], false);
  assert.deepEqual(s.apply([0, 0, 0], true), [0, 0, 0]);
  assert.deepEqual(s.apply([0.1, 0, 0], true), [0.2, 0, 0]);
  s.scale = -1; // ignored
  assert.equal(s.scale, 2);
  const vr = createVR({ scale: 0.5 });
  const btn = (grip) => [{ pressed: false, value: 0 }, { pressed: grip, value: grip ? 1 : 0 }];
  vr.handle({ type: "xrinput", position: { x: 0, y: 0, z: 0 }, orientation: { x: 0, y: 0, z: 0, w: 1 }, buttons: btn(true) });
  vr.command();
  vr.handle({ type: "xrinput", position: { x: 0, y: 0, z: -0.2 }, orientation: { x: 0, y: 0, z: 0, w: 1 }, buttons: btn(true) });
  assert.deepEqual(vr.command().pose.p, [0.1, 0, 0]); // 20 cm forward -> 10 cm
});

test("align takes the phone's heading as forward: tilts then map to the robot's axes whatever the heading", () => {
  const ph = createPhone();
  ph.handle({ type: "orientation", alpha: 90, beta: 0, gamma: 0 });
  ph.handle({ type: "align" });
  ph.handle({ type: "orientation", alpha: 90, beta: 20, gamma: 0 });
  const ref = createPhone();
  ref.handle({ type: "orientation", alpha: 0, beta: 20, gamma: 0 });
  const close = (a, b) => a.every((x, i) => Math.abs(x - b[i]) < 1e-4);
  assert.ok(close(ph.command().pose.q, ref.command().pose.q), `${ph.command().pose.q} vs ${ref.command().pose.q}`);
  // not while engaged: re-aligning mid-motion would be a jump
  ph.handle({ type: "clutch", down: true });
  ph.handle({ type: "orientation", alpha: 0, beta: 20, gamma: 0 });
  const before = ph.command().pose.q;
  ph.handle({ type: "align" });
  ph.handle({ type: "orientation", alpha: 0, beta: 20, gamma: 0 });
  assert.deepEqual(ph.command().pose.q, before);
});
