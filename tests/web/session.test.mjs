// The page's session texts: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { controlStatus, episodeSummary, fatalBanner, handText, hapticFor, regionsFor } from "../../gateway/web/js/session.js";

test("fatal auth errors stop the page and ask for a token; other errors do not", () => {
  for (const code of ["not_authenticated", "auth_invalid", "auth_expired", "auth_revoked"]) {
    const b = fatalBanner({ type: "error", code, reason: "why", fatal: true });
    assert.ok(b.askToken && b.text.startsWith(`${code}: why`), code);
  }
  assert.equal(fatalBanner({ type: "error", code: "unknown_region", reason: "x", fatal: false }), null);
});

test("regions come from the welcome's pools", () => {
  const w = { regions: { lift: ["eu", "local"] } };
  assert.deepEqual(regionsFor(w, "lift"), ["eu", "local"]);
  assert.deepEqual(regionsFor(w, "stack"), []);
  assert.deepEqual(regionsFor({}, "lift"), ["local"]); // an older gateway without `regions`
});

test("a missing gamepad or 3D mouse is said instead of control ok", () => {
  assert.match(controlStatus("gamepad", { pads: [] }, { cutoff: false }).text, /no gamepad detected/);
  assert.equal(controlStatus("gamepad", { pads: [{ id: "Xbox" }] }, { cutoff: false }).text, "ok");
  assert.match(controlStatus("spacemouse", { pads: [{ id: "Xbox" }] }, {}).text, /no 3D mouse connected/);
  assert.equal(controlStatus("spacemouse", { hid: true }, { clamped: true }).text, "at workspace limit");
  assert.equal(controlStatus("keyboard", {}, { cutoff: true }).alert, true);
});

test("an episode summary says whether it was kept and shows both verdicts", () => {
  assert.match(episodeSummary({ episode: 2, kept: false, reason: "discard" }), /episode 2 not saved \(discard\)/);
  assert.match(episodeSummary({ episode: 3, kept: false, reason: "reset" }), /not saved \(reset: no motion\)/);
  const refused = { episode: 5, kept: false, reason: "end", error: "recording_failed: No space left on device" };
  assert.match(episodeSummary(refused), /episode 5 NOT RECORDED \(recording_failed: No space left on device\)/);
  const later = { episode: 6, kept: false, reason: "end", error: "recording_pending: StorageError: could not store the demo after 3 attempts" };
  assert.match(episodeSummary(later), /episode 6 recorded, saved later \(recording_pending: /);
  assert.doesNotMatch(episodeSummary(later), /NOT RECORDED/);
  // a curriculum attempt stored later: its operator sees the score now
  const scoredLater = { ...later, metrics: { score: 71.6 } };
  assert.match(episodeSummary(scoredLater), /saved later \(recording_pending: [^)]*\): score 72, the platform stores it/);
  assert.doesNotMatch(episodeSummary(later), /score/);
  const s = episodeSummary({ episode: 4, kept: true, demo: "demo_7", reason: "end", success: false,
    operator_success: true, metrics: { path_length_m: 0.5 } });
  assert.match(s, /saved as demo_7 \(end; simulator: no success, you said success\): path 0\.50 m/);
  const attempt = episodeSummary({ episode: 8, kept: true, demo: "demo_8", reason: "end", success: true, metrics: { score: 40 } });
  assert.match(attempt, /saved as demo_8 \(end; simulator: success\): score 40, path – m/);
});

test("the HUD's hand cell shows the worker's end-effector position and gripper opening", () => {
  assert.equal(handText(null), "–");
  assert.equal(handText({ ee: { p: [0.5, -0.01234, 0.3] }, gripper: 0.25 }), "x 0.500 y -0.012 z 0.300 m · gripper 25% open");
});

test("the phone buzzes once when the cut-off trips and once on success", () => {
  const s = (o) => ({ episode: 1, cutoff: false, success: false, ...o });
  assert.deepEqual(hapticFor(s(), s({ cutoff: true })), [80, 60, 80]);
  assert.equal(hapticFor(s({ cutoff: true }), s({ cutoff: true })), null);
  assert.deepEqual(hapticFor(s(), s({ success: true })), [250]);
  assert.equal(hapticFor(s({ success: true }), s({ success: true })), null);
  assert.deepEqual(hapticFor(s({ success: true }), s({ episode: 2, success: true })), [250]);
  assert.equal(hapticFor(s(), s()), null);
  assert.equal(hapticFor(null, null), null);
});
