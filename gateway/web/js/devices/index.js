// Every device behind one interface: handle(input) -> actions[], command() -> twist | pose | null.
import { createGamepad } from "./gamepad.js";
import { createKeyboard } from "./keyboard.js";
import { createPhone } from "./phone.js";
import { createSpaceMouse } from "./spacemouse.js";
import { createVR } from "./vr.js";

export function createDevice(kind, limits) {
  switch (kind) {
    case "keyboard":
      return createKeyboard(limits);
    case "gamepad":
      return createGamepad(limits);
    case "spacemouse":
      return createSpaceMouse(limits);
    case "phone":
      return createPhone();
    case "vr":
      return createVR();
    default:
      throw new Error(`no browser mapping for device ${kind}`);
  }
}
