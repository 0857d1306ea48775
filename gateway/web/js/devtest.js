// The device test page (/devices): shows live what each device sends, through the same mappings the
// client drives with, so an operator can check a setup before joining (no gateway connection needed).
// Shell only: the mappings are js/devices/*.js; this file wires browser APIs to them and to the cards.
import { createDevice } from "./devices/index.js";
import { snapshot } from "./devices/gamepad.js";
import { HID_FILTERS, MODE_NAMES } from "./devices/spacemouse.js";
import { envOf, guidance } from "./guidance.js";

const devices = Object.fromEntries(["keyboard", "gamepad", "spacemouse", "phone", "vr"].map((k) => [k, createDevice(k)]));
const seen = { keyboard: null, gamepad: null, spacemouse: null, phone: null, vr: null }; // last raw input per device
const page = { devices, seen, hid: null, xr: null };
window.devtest = page; // for tests and the curious

const card = (k) => document.getElementById(`card-${k}`);
const fmt = (xs) => xs.map((x) => x.toFixed(2)).join(" ");

function describe(cmd) {
  if (!cmd) return "command: none yet";
  if (cmd.mode === "twist") return `twist v ${fmt(cmd.twist.v)} m/s · w ${fmt(cmd.twist.w)} rad/s`;
  return `pose p ${fmt(cmd.pose.p)} m · q ${fmt(cmd.pose.q)} · ${cmd.engaged ? "engaged" : "clutch released"}`;
}

function show(kind, ok, stateText) {
  const el = card(kind).querySelector(".state");
  el.textContent = stateText;
  el.className = `state ${ok ? "ok" : "none"}`;
  card(kind).querySelector(".raw").textContent = seen[kind] ? `input: ${seen[kind]}` : "input: –";
  const act = lastAction[kind] ? `\nlast action: ${lastAction[kind]}` : "";
  card(kind).querySelector(".cmd").textContent = describe(devices[kind].command()) + act;
}

const lastAction = {}; // the latest one-shot action (gripper, reset) per device
const note = (kind, acts) => acts?.forEach((a) => (lastAction[kind] = JSON.stringify(a)));

// keyboard
for (const type of ["keydown", "keyup"]) {
  window.addEventListener(type, (ev) => {
    if (!devices.keyboard.handles(ev.code)) return;
    ev.preventDefault();
    seen.keyboard = `${type} ${ev.code}`;
    note("keyboard", devices.keyboard.handle({ type, code: ev.code, repeat: ev.repeat }));
  });
}

// 3D mouse: WebHID reports (replayable: page.onHidReport is what the inputreport listener calls)
page.onHidReport = (reportId, data) => {
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  seen.spacemouse = `report ${reportId}: ${Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join(" ")}`;
  note("spacemouse", devices.spacemouse.handle({ reportId, data }));
};
document.getElementById("hid-btn").onclick = async () => {
  if (!("hid" in navigator)) return show("spacemouse", false, "this browser has no WebHID (use Chrome or Edge)");
  const [dev] = await navigator.hid.requestDevice({ filters: HID_FILTERS });
  if (!dev) return;
  await dev.open();
  page.hid = dev;
  dev.addEventListener("inputreport", (ev) => page.onHidReport(ev.reportId, ev.data));
};

document.getElementById("sm-mode-btn").onclick = (ev) => {
  devices.spacemouse.handle({ type: "mode" });
  ev.target.textContent = `mode: ${MODE_NAMES[devices.spacemouse.mode]}`;
};

// Per card: which browser and OS drive the device, and whether this one can (js/guidance.js).
for (const kind of Object.keys(devices)) {
  const g = guidance(kind, envOf(navigator, window));
  const el = Object.assign(document.createElement("p"), { className: g.ok ? "guide msg ok" : "guide msg", textContent: g.text });
  card(kind).querySelector("h2").after(el);
}

// phone motion (iOS asks for permission from a tap)
document.getElementById("motion-btn").onclick = async () => {
  if (typeof DeviceOrientationEvent?.requestPermission === "function") await DeviceOrientationEvent.requestPermission();
  page.motion = true;
  devices.phone.handle({ type: "clutch", down: true }); // engaged, so the pose shows as it would drive
  window.addEventListener("deviceorientation", (ev) => {
    if (ev.alpha == null && ev.beta == null) return;
    seen.phone = `alpha ${ev.alpha.toFixed(1)}° beta ${ev.beta.toFixed(1)}° gamma ${ev.gamma.toFixed(1)}°`;
    devices.phone.handle({ type: "orientation", alpha: ev.alpha, beta: ev.beta, gamma: ev.gamma });
  });
};

// XR: the right controller (VR) or the viewer (AR), as the client reads them
async function startXR(mode) {
  const s = await navigator.xr.requestSession(mode, { optionalFeatures: ["local-floor"] });
  page.xr = s;
  s.addEventListener("end", () => (page.xr = null));
  const canvas = document.createElement("canvas");
  const gl = canvas.getContext("webgl2", { xrCompatible: true }) || canvas.getContext("webgl", { xrCompatible: true });
  await gl.makeXRCompatible?.();
  await s.updateRenderState({ baseLayer: new XRWebGLLayer(s, gl) }); // no frames without one
  const space = await s.requestReferenceSpace("local").catch(() => s.requestReferenceSpace("viewer"));
  const onFrame = (_t, frame) => {
    s.requestAnimationFrame(onFrame);
    for (const src of s.inputSources) {
      if (!src.gripSpace || src.handedness === "left") continue;
      const pose = frame.getPose(src.gripSpace, space);
      if (!pose) continue;
      const { position: p, orientation: o } = pose.transform;
      const buttons = src.gamepad ? Array.from(src.gamepad.buttons, (b) => ({ pressed: b.pressed, value: b.value })) : [];
      seen.vr = `right controller at ${fmt([p.x, p.y, p.z])} · trigger ${(buttons[0]?.value ?? 0).toFixed(2)} · squeeze ${(buttons[1]?.value ?? 0).toFixed(2)}`;
      note("vr", devices.vr.handle({ type: "xrinput", position: { x: p.x, y: p.y, z: p.z },
        orientation: { x: o.x, y: o.y, z: o.z, w: o.w }, buttons }));
    }
  };
  s.requestAnimationFrame(onFrame);
}
const xrError = (e) => show("vr", false, `XR: ${e}`);
document.getElementById("vr-btn").onclick = () => startXR("immersive-vr").catch(xrError);
document.getElementById("ar-btn").onclick = () => startXR("immersive-ar").catch(xrError);

function refresh() {
  show("keyboard", true, "always there: W/S A/D Q/E move, arrows and Z/X turn, Space gripper, Shift clutch");
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
  const pad = pads.find((p) => !/3dconnexion|space/i.test(p.id));
  if (pad) {
    const snap = snapshot(pad);
    seen.gamepad = `${pad.id} · axes ${fmt(snap.axes)} · pressed ${snap.buttons.map((b, i) => (b.pressed ? i : null)).filter((i) => i !== null).join(",") || "none"}`;
    note("gamepad", devices.gamepad.handle(snap));
  }
  show("gamepad", !!pad, pad ? `connected: ${pad.id}` : "not detected: connect one and press a button");
  const sm = pads.find((p) => /3dconnexion|space/i.test(p.id));
  if (sm && !page.hid) note("spacemouse", devices.spacemouse.handleGamepad(snapshot(sm)));
  const smOk = !!page.hid || !!sm || !!seen.spacemouse;
  show("spacemouse", smOk, page.hid ? `connected: ${page.hid.productName}` : sm ? `connected (gamepad API): ${sm.id}` :
    seen.spacemouse ? "reports arriving" : "not detected: press “Connect 3D mouse”");
  show("phone", !!seen.phone, seen.phone ? "motion arriving" : page.motion ? "no motion events: is this a phone?" :
    "DeviceOrientationEvent" in window ? "press “Enable motion”" : "this browser has no motion sensors");
  show("vr", !!seen.vr, seen.vr ? "controller tracked" : page.xr ? "session running: waiting for the controller" :
    "xr" in navigator ? "press “Start VR” (headset) or “Start AR” (Android phone)" : "no WebXR in this browser");
}
setInterval(refresh, 100);
refresh();
