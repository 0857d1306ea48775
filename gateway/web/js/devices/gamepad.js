// Gamepad API (standard mapping) -> twist. Left stick: x/y translation (push up = forward), right
// stick: yaw (x) and pitch (y), triggers RT/LT: up/down, bumpers RB/LB: roll; A toggles the
// gripper, Y resets the episode, holding B is the clutch (hold still).
// Input: a snapshot {axes: number[], buttons: [{pressed, value}]} of navigator.getGamepads()[i].
import { DEFAULT_LIMITS, deadzone, edges, twist } from "./common.js";

export const BUTTON = { A: 0, B: 1, X: 2, Y: 3, LB: 4, RB: 5, LT: 6, RT: 7 };

export function snapshot(gp) {
  return {
    axes: Array.from(gp.axes),
    buttons: Array.from(gp.buttons, (b) => ({ pressed: b.pressed, value: b.value })),
  };
}

export function createGamepad(limits = DEFAULT_LIMITS, dz = 0.12) {
  const edge = edges();
  let state = { axes: [0, 0, 0, 0], buttons: [] };
  let gripperClosed = false;
  const btn = (i) => state.buttons[i] || { pressed: false, value: 0 };
  return {
    kind: "gamepad",
    handle(snap) {
      state = snap;
      const actions = [];
      if (edge("A", btn(BUTTON.A).pressed)) {
        gripperClosed = !gripperClosed;
        actions.push({ type: "gripper", closed: gripperClosed });
      }
      if (edge("Y", btn(BUTTON.Y).pressed)) actions.push({ type: "reset" });
      return actions;
    },
    command() {
      if (btn(BUTTON.B).pressed) return twist([0, 0, 0], [0, 0, 0], limits);
      const ax = (i) => deadzone(state.axes[i] || 0, dz);
      const v = [-ax(1), -ax(0), btn(BUTTON.RT).value - btn(BUTTON.LT).value];
      const w = [(btn(BUTTON.RB).pressed ? 1 : 0) - (btn(BUTTON.LB).pressed ? 1 : 0), -ax(3), -ax(2)];
      return twist(v, w, limits);
    },
  };
}
