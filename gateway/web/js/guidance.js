// Per-platform guidance: which browser and OS drive which device, said to the operator before they
// join (the join form and /devices), so a device that cannot work here is explained, not silent.
// Pure (node tests in tests/web/guidance.test.mjs): the shell passes what the browser has (`env`).
// docs/devices.md has the same table for people.

// The platform from the user agent; iPadOS reports a Mac, told apart by its touch screen.
export function platformOf(userAgent = "", maxTouchPoints = 0) {
  if (/iPhone|iPad|iPod/.test(userAgent) || (/Macintosh/.test(userAgent) && maxTouchPoints > 1)) return "ios";
  if (/OculusBrowser|Quest/.test(userAgent)) return "quest"; // before Android: older Quests say both
  if (/Android/.test(userAgent)) return "android";
  return "desktop";
}

// What the shell reads from the browser.
export function envOf(nav, win) {
  return {
    platform: platformOf(nav.userAgent, nav.maxTouchPoints),
    hid: "hid" in nav,
    xr: "xr" in nav,
    gamepad: "getGamepads" in nav,
    orientation: "DeviceOrientationEvent" in win,
    vibrate: typeof nav.vibrate === "function",
    wakeLock: !!nav.wakeLock?.request,
  };
}

// The guidance line for a device here: {text, ok} (ok false: this browser cannot drive it as is).
export function guidance(device, env) {
  const p = env.platform;
  switch (device) {
    case "keyboard":
      return { ok: true, text: "any desktop browser; click the page once so it has the keys" };
    case "gamepad":
      return env.gamepad
        ? { ok: true, text: "Chrome, Edge, Firefox or Safari on Windows, macOS or Linux: press a button once so the page sees the pad" }
        : { ok: false, text: "this browser has no Gamepad API" };
    case "spacemouse":
      if (env.hid) {
        return { ok: true, text: "WebHID (Chrome or Edge, desktop): press “Connect 3D mouse” and pick it; Linux needs read access to /dev/hidraw* (a udev rule); if no reports arrive, quit the 3Dconnexion driver, which can hold the device" };
      }
      return { ok: false, text: "this browser has no WebHID: use Chrome or Edge on Windows, macOS, Linux or ChromeOS (Firefox and Safari cannot read a 3D mouse)" };
    case "phone":
      if (p === "android") return { ok: env.xr, text: env.xr ? "Android Chrome: “Start XR” gives 6-DoF (ARCore); otherwise tilt + the pads; vibration and screen wake lock work" : "update Chrome for WebXR AR; tilt + the pads work meanwhile" };
      if (p === "ios") return { ok: env.orientation, text: "iPhone Safari (no WebXR): tilt turns the hand, the pads move it; allow motion when asked (first tap); no vibration on iOS; the screen stays on from iOS 16.4" };
      return { ok: false, text: "open this page on the phone itself (Android Chrome: 6-DoF AR; iPhone Safari: tilt + pads)" };
    case "vr":
      if (!env.xr) return { ok: false, text: "this browser has no WebXR: use the Meta Quest Browser (or Chrome with a PC VR headset on Windows)" };
      return { ok: true, text: "Meta Quest Browser (or Chrome + OpenXR on Windows): “Start XR”, the video is on a panel in front of you; B re-centres" };
    default:
      return { ok: false, text: "" };
  }
}

// What the phone can do for the operator while driving (the HUD's "phone" cell).
// wakeLock: "held" | "refused" | "absent"; vibrate: whether navigator.vibrate exists.
export function phoneFeatures({ wakeLock, vibrate }) {
  const screen = wakeLock === "held" ? "screen kept on" : wakeLock === "refused" ? "screen may dim (wake lock refused)" : "screen may dim (no wake lock here)";
  return `${screen} · ${vibrate ? "vibration on cut-off and success" : "no vibration here"}`;
}
