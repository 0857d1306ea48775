// Pairing and arms on the page (gateway/web/js/pairing.js): node --test tests/web/
import assert from "node:assert/strict";
import { readFileSync, existsSync } from "node:fs";
import { test } from "node:test";

import {
  armForHand, armsOf, armText, armToPair, mine, pairJoinFrom, pairLink, withArm,
} from "../../gateway/web/js/pairing.js";

const TWO = { arms: ["right", "left"] };
const ONE = { arms: ["main"] };

test("a task's arms; tasks that predate arms have one", () => {
  assert.deepEqual(armsOf(TWO), ["right", "left"]);
  assert.deepEqual(armsOf({}), ["main"]);
  assert.deepEqual(armsOf(undefined), ["main"]);
});

test("which arms this device drives, as the HUD says it", () => {
  assert.deepEqual(mine({ taskInfo: TWO }), ["right", "left"]);
  assert.equal(armText({ taskInfo: TWO }), "right + left");
  const arms = { mine: ["right"], paired: ["left"] };
  assert.deepEqual(mine({ taskInfo: TWO, arms }), ["right"]);
  assert.equal(armText({ taskInfo: TWO, arms }), "right · paired device: left");
  assert.equal(armText({ taskInfo: TWO, pairedArm: "left" }), "left (paired device)");
  assert.equal(armText({ taskInfo: ONE, arms: { mine: [], paired: ["main"] } }), "none: a paired device drives main");
});

test("the pair button offers the last arm this device drives, never on a paired device", () => {
  assert.equal(armToPair({ taskInfo: TWO }), "left");
  assert.equal(armToPair({ taskInfo: ONE }), "main");
  assert.equal(armToPair({ taskInfo: TWO, arms: { mine: ["right"], paired: ["left"] } }), "right");
  assert.equal(armToPair({ taskInfo: TWO, pairedArm: "left" }), null);
  assert.equal(armToPair({ taskInfo: ONE, arms: { mine: [], paired: ["main"] } }), null);
});

test("a pairing link opens the page that joins as the arm", () => {
  const code = { code: "K7Q2M9XZ", url: "/?pair=K7Q2M9XZ&session=s1" };
  const link = pairLink("https://teleop.example.org", code);
  assert.equal(link, "https://teleop.example.org/?pair=K7Q2M9XZ&session=s1");
  const params = new URL(link).searchParams;
  assert.deepEqual(pairJoinFrom(params), { type: "pair_join", code: "K7Q2M9XZ", device: "phone", session: "s1" });
  assert.deepEqual(pairJoinFrom(new URLSearchParams("pair=abcd2345"), "vr"), { type: "pair_join", code: "abcd2345", device: "vr" });
  assert.equal(pairJoinFrom(new URLSearchParams("task=lift")), null);
});

test("VR: right controller -> right arm, left -> left; a one-arm task keeps the right controller", () => {
  assert.equal(armForHand("right", TWO, ["right", "left"]), "right");
  assert.equal(armForHand("left", TWO, ["right", "left"]), "left");
  assert.equal(armForHand("left", TWO, ["right"]), null); // a paired device drives the left arm
  assert.equal(armForHand("none", TWO, ["right", "left"]), null);
  assert.equal(armForHand("right", ONE, ["main"]), "main");
  assert.equal(armForHand("left", ONE, ["main"]), null);
});

test("only multi-arm tasks name the arm: single-arm messages are unchanged", () => {
  const g = { type: "gripper", closed: true };
  assert.deepEqual(withArm(g, "left", TWO), { ...g, arm: "left" });
  assert.deepEqual(withArm(g, "main", ONE), g);
  assert.deepEqual(withArm(g, null, TWO), g);
});

test("the vendored QR library is the npm package qrcode-generator, unmodified", () => {
  const vendored = readFileSync(new URL("../../gateway/web/vendor/qrcode-generator.js", import.meta.url), "utf8");
  assert.match(vendored, /Licensed under the MIT license/);
  const upstream = new URL("../../node_modules/qrcode-generator/dist/qrcode.mjs", import.meta.url);
  if (existsSync(upstream)) assert.equal(vendored, readFileSync(upstream, "utf8"));
});

test("the QR code of a pairing link encodes it", async () => {
  const { default: qrcode } = await import("../../gateway/web/vendor/qrcode-generator.js");
  const qr = qrcode(0, "M");
  qr.addData("https://teleop.example.org/?pair=K7Q2M9XZ&session=s1");
  qr.make();
  assert.ok(qr.getModuleCount() >= 25);
  assert.match(qr.createDataURL(4, 2), /^data:image\/gif;base64,/);
});
