// 3Dconnexion SpaceMouse -> twist, from WebHID input reports or from its Gamepad API mapping.
// HID reports (little-endian int16, about +-350 full scale; the report id is not in `data`):
//   id 1: tx, ty, tz (6 bytes) or tx, ty, tz, rx, ry, rz (12 bytes, newer devices)
//   id 2: rx, ry, rz;   id 3: button bitmask (bit 0 left, bit 1 right)
// The device frame is x right, y toward the operator, z down; the robot's is x forward, y left,
// z up, so robot = (-y, -x, -z) for both translation and rotation (a proper rotation).
// Left button toggles the gripper, holding the right button is the clutch (hold still).
// Mode (as 3Dconnexion's driver offers it): 6-DoF, translation only or rotation only, so a push that
// tilts the cap a little does not also turn the hand; {type: "mode"} cycles, {type: "mode", mode} sets.
import { DEFAULT_LIMITS, clamp, deadzone, edges, twist } from "./common.js";

export const VENDOR_IDS = [0x046d, 0x256f];
export const HID_FILTERS = VENDOR_IDS.map((vendorId) => ({ vendorId, usagePage: 0x01, usage: 0x08 }));
export const FULL_SCALE = 350;
export const MODES = ["6dof", "translation", "rotation"];
export const MODE_NAMES = { "6dof": "6-DoF", translation: "translation only", rotation: "rotation only" };

const int16 = (view, i) => view.getInt16(i * 2, true);

function asView(data) {
  if (data instanceof DataView) return data;
  const bytes = data instanceof Uint8Array ? data : Uint8Array.from(data);
  return new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
}

// One report -> partial device state {t?: [x,y,z], r?: [x,y,z], buttons?} in [-1, 1].
export function parseReport(reportId, data) {
  const view = asView(data);
  const axes = (n, from = 0) =>
    Array.from({ length: n }, (_, i) => clamp(int16(view, from + i) / FULL_SCALE, -1, 1));
  if (reportId === 1 && view.byteLength >= 12) {
    const a = axes(6);
    return { t: a.slice(0, 3), r: a.slice(3, 6) };
  }
  if (reportId === 1 && view.byteLength >= 6) return { t: axes(3) };
  if (reportId === 2 && view.byteLength >= 6) return { r: axes(3) };
  if (reportId === 3 && view.byteLength >= 1) {
    let buttons = 0;
    for (let i = 0; i < Math.min(4, view.byteLength); i++) buttons |= view.getUint8(i) << (8 * i);
    return { buttons };
  }
  return {};
}

export function createSpaceMouse(limits = DEFAULT_LIMITS, dz = 0.05) {
  const edge = edges();
  const dev = { t: [0, 0, 0], r: [0, 0, 0], buttons: 0 };
  let gripperClosed = false;
  let mode = "6dof";
  const toRobot = ([x, y, z]) => [-y, -x, -z].map((c) => deadzone(c, dz));
  const buttonActions = () => {
    if (edge("left", dev.buttons & 1)) {
      gripperClosed = !gripperClosed;
      return [{ type: "gripper", closed: gripperClosed }];
    }
    return [];
  };
  return {
    kind: "spacemouse",
    // {reportId, data} from a WebHID `inputreport` event, or {type: "mode", mode?}
    handle({ type, mode: next, reportId, data }) {
      if (type === "mode") {
        mode = MODES.includes(next) ? next : MODES[(MODES.indexOf(mode) + 1) % MODES.length];
        return [];
      }
      Object.assign(dev, parseReport(reportId, data));
      return buttonActions();
    },
    // The same device through the Gamepad API (Chrome maps it to axes 0..5, buttons 0..1).
    handleGamepad(snap) {
      const a = (i) => clamp(snap.axes[i] || 0, -1, 1);
      dev.t = [a(0), a(1), a(2)];
      dev.r = [a(3), a(4), a(5)];
      dev.buttons = (snap.buttons[0]?.pressed ? 1 : 0) | (snap.buttons[1]?.pressed ? 2 : 0);
      return buttonActions();
    },
    command() {
      const zero = [0, 0, 0];
      if (dev.buttons & 2) return twist(zero, zero, limits);
      return twist(mode === "rotation" ? zero : toRobot(dev.t), mode === "translation" ? zero : toRobot(dev.r), limits);
    },
    get mode() {
      return mode;
    },
  };
}
