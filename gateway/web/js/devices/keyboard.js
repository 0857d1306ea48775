// Keyboard -> twist. W/S: +x/-x (forward/back), A/D: +y/-y (left/right), Q/E: +z/-z (up/down);
// arrows Up/Down: pitch, Left/Right: yaw, Z/X: roll; Space toggles the gripper; holding Shift is
// the clutch: the arm holds still while it is down (re-grip the keys without moving the robot).
// Input: {type: "keydown" | "keyup", code, repeat} as in KeyboardEvent, or {type: "blur"}.
import { DEFAULT_LIMITS, twist } from "./common.js";

export const KEYMAP = {
  KeyW: ["v", 0, +1], KeyS: ["v", 0, -1],
  KeyA: ["v", 1, +1], KeyD: ["v", 1, -1],
  KeyQ: ["v", 2, +1], KeyE: ["v", 2, -1],
  KeyZ: ["w", 0, +1], KeyX: ["w", 0, -1],
  ArrowDown: ["w", 1, +1], ArrowUp: ["w", 1, -1],
  ArrowLeft: ["w", 2, +1], ArrowRight: ["w", 2, -1],
};

export function createKeyboard(limits = DEFAULT_LIMITS) {
  const down = new Set();
  let clutch = false;
  let gripperClosed = false;
  return {
    kind: "keyboard",
    // Returns the actions the event triggers; also tells the caller whether it consumed the key.
    handle(ev) {
      if (ev.type === "blur") {
        down.clear();
        clutch = false;
        return [];
      }
      const isDown = ev.type === "keydown";
      if (ev.code === "ShiftLeft" || ev.code === "ShiftRight") {
        clutch = isDown;
        return [];
      }
      if (ev.code === "Space") {
        if (isDown && !ev.repeat) {
          gripperClosed = !gripperClosed;
          return [{ type: "gripper", closed: gripperClosed }];
        }
        return [];
      }
      if (ev.code in KEYMAP) {
        if (isDown) down.add(ev.code);
        else down.delete(ev.code);
      }
      return [];
    },
    handles: (code) => code in KEYMAP || code === "Space" || code.startsWith("Shift"),
    command() {
      const v = [0, 0, 0];
      const w = [0, 0, 0];
      if (!clutch) {
        for (const code of down) {
          const [kind, axis, sign] = KEYMAP[code];
          (kind === "v" ? v : w)[axis] += sign;
        }
      }
      return twist(v, w, limits);
    },
    get gripperClosed() {
      return gripperClosed;
    },
  };
}
