// Per-platform device guidance: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { envOf, guidance, phoneFeatures, platformOf } from "../../gateway/web/js/guidance.js";

const UA = {
  iphone: "Mozilla/5.0 (iPhone; CPU iPhone OS 17_4 like Mac OS X) AppleWebKit/605.1.15 (KHTML, like Gecko) Version/17.4 Mobile/15E148 Safari/604.1",
  ipad: "Mozilla/5.0 (Macintosh; Intel Mac OS X 10_15_7) AppleWebKit/605.1.15 (KHTML, like Gecko) Version/17.4 Safari/605.1.15",
  android: "Mozilla/5.0 (Linux; Android 14; Pixel 8) AppleWebKit/537.36 (KHTML, like Gecko) Chrome/124.0 Mobile Safari/537.36",
  quest: "Mozilla/5.0 (X11; Linux x86_64; Quest 3) AppleWebKit/537.36 (KHTML, like Gecko) OculusBrowser/33.0 Chrome/124.0 VR Safari/537.36",
  quest2old: "Mozilla/5.0 (Linux; Android 10; Quest 2) AppleWebKit/537.36 (KHTML, like Gecko) OculusBrowser/23.0 Chrome/104.0 Mobile VR Safari/537.36",
  firefox: "Mozilla/5.0 (X11; Linux x86_64; rv:125.0) Gecko/20100101 Firefox/125.0",
};

test("platforms: iPhone, iPadOS (a Mac with touch), Android, Quest (old and new), desktop", () => {
  assert.equal(platformOf(UA.iphone), "ios");
  assert.equal(platformOf(UA.ipad, 5), "ios");
  assert.equal(platformOf(UA.ipad, 0), "desktop"); // a real Mac
  assert.equal(platformOf(UA.android), "android");
  assert.equal(platformOf(UA.quest), "quest");
  assert.equal(platformOf(UA.quest2old), "quest");
  assert.equal(platformOf(UA.firefox), "desktop");
});

test("the 3D mouse needs WebHID: Firefox and Safari are told to use Chrome or Edge", () => {
  const firefox = envOf({ userAgent: UA.firefox, maxTouchPoints: 0, getGamepads() {} }, {});
  const g = guidance("spacemouse", firefox);
  assert.equal(g.ok, false);
  assert.match(g.text, /Chrome or Edge/);
  assert.equal(guidance("spacemouse", { ...firefox, hid: true }).ok, true);
  assert.equal(guidance("gamepad", firefox).ok, true);
});

test("phones: Android gets AR 6-DoF, iOS tilt + pads with the permission prompt and no vibration", () => {
  const ios = envOf({ userAgent: UA.iphone, maxTouchPoints: 5 }, { DeviceOrientationEvent: class {} });
  assert.deepEqual([ios.platform, ios.xr, ios.orientation, ios.vibrate], ["ios", false, true, false]);
  const gi = guidance("phone", ios);
  assert.ok(gi.ok && /allow motion/.test(gi.text) && /no vibration/.test(gi.text), gi.text);
  const android = envOf({ userAgent: UA.android, xr: {}, vibrate() {}, wakeLock: { request() {} } }, {});
  assert.deepEqual([android.vibrate, android.wakeLock], [true, true]);
  assert.match(guidance("phone", android).text, /6-DoF/);
  assert.equal(guidance("phone", { ...android, platform: "desktop" }).ok, false); // a laptop is no phone
  assert.equal(guidance("vr", { ...android, xr: false }).ok, false);
});

test("the phone's HUD says whether the screen stays on and whether it vibrates", () => {
  assert.equal(phoneFeatures({ wakeLock: "held", vibrate: true }), "screen kept on · vibration on cut-off and success");
  assert.match(phoneFeatures({ wakeLock: "absent", vibrate: false }), /no wake lock here\) · no vibration here/);
  assert.match(phoneFeatures({ wakeLock: "refused", vibrate: true }), /wake lock refused/);
});
