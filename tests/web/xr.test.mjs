// Snap re-centre and the headset's video panel placement: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { xrToRobot } from "../../gateway/web/js/devices/common.js";
import { NO_ANCHOR, anchored, panelMatrix, panelPlacement, panelSize, recenter, yawOf } from "../../gateway/web/js/xr/anchor.js";

const near = (a, b, eps = 1e-6) => a.every((x, i) => Math.abs(x - b[i]) < eps) || assert.fail(`${a} != ${b}`);
const yawQ = (yaw) => ({ x: 0, y: Math.sin(yaw / 2), z: 0, w: Math.cos(yaw / 2) });
const pitchQ = (a) => ({ x: Math.sin(a / 2), y: 0, z: 0, w: Math.cos(a / 2) });
const mulQ = (a, b) => ({
  x: a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
  y: a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
  z: a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
  w: a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
});

test("yawOf: the heading about +y, whatever the head's pitch", () => {
  for (const yaw of [0, 0.3, Math.PI / 2, -2.5]) {
    assert.ok(Math.abs(yawOf(yawQ(yaw)) - yaw) < 1e-9, `${yaw}`);
    assert.ok(Math.abs(yawOf(mulQ(yawQ(yaw), pitchQ(-0.4))) - yaw) < 1e-9, `looking down at ${yaw}`);
  }
});

test("re-centre: after turning 90° left and re-centring, moving the hand where you face is robot forward", () => {
  const turned = yawQ(Math.PI / 2); // facing -x in WebXR (turned left)
  const a = recenter(NO_ANCHOR, turned, false);
  assert.equal(a.count, 1);
  const at = (x, z) => xrToRobot(anchored(a, { position: { x, y: 1, z }, orientation: turned }).position, { x: 0, y: 0, z: 0, w: 1 }).p;
  const d = at(-0.1, 0).map((c, i) => c - at(0, 0)[i]); // 10 cm towards where the operator faces
  near(d, [0.1, 0, 0]);
  // without the re-centre the same motion is robot +y (left): the arm would go sideways
  near(xrToRobot({ x: -0.1, y: 0, z: 0 }, { x: 0, y: 0, z: 0, w: 1 }).p, [0, 0.1, 0]);
  // the controller held the way the operator faces reads as the identity heading
  const q = anchored(a, { position: { x: 0, y: 0, z: 0 }, orientation: turned }).orientation;
  assert.ok(Math.abs(yawOf(q)) < 1e-9);
  // heights are untouched
  assert.equal(anchored(a, { position: { x: 0.3, y: 1.4, z: 0.2 }, orientation: turned }).position.y, 1.4);
});

test("re-centre is refused while the clutch is engaged, and the session's forward is the identity", () => {
  const a = recenter(NO_ANCHOR, yawQ(1), true);
  assert.equal(a, NO_ANCHOR);
  const pose = { position: { x: 1, y: 2, z: 3 }, orientation: yawQ(0.5) };
  assert.deepEqual(anchored(NO_ANCHOR, pose), pose);
  assert.equal(recenter(NO_ANCHOR, null, false), NO_ANCHOR); // no viewer pose yet: nothing to take
});

test("the panel goes in front of the viewer, at about eye height, facing them", () => {
  const pl = panelPlacement({ position: { x: 0, y: 1.6, z: 0 }, orientation: yawQ(Math.PI / 2) }, { distance: 1.3, drop: -0.1 });
  near(pl.position, [-1.3, 1.5, 0]);
  const m = panelMatrix(pl, 1.0, 0.5);
  near([m[12], m[13], m[14]], pl.position); // translation
  near([m[8], m[9], m[10]], [1, 0, 0]); // the quad's normal (+z) points back at the viewer (+x here)
  near([Math.hypot(m[0], m[1], m[2]), Math.hypot(m[4], m[5], m[6])], [1.0, 0.5]); // its size
  near([panelSize(256, 128).height, panelSize(0, 0).height], [0.5, 1.0]);
});
