// VR controller (WebXR immersive-vr, e.g. Quest browser) -> absolute pose with a clutch.
// The controller's grip-space pose is mapped from the XR frame to the robot frame; squeeze (grip
// button, xr-standard button 1) held = engaged; the trigger (button 0) closes the gripper while
// pulled past 0.6 and opens it below 0.4 (hysteresis); A/X (button 4) resets the episode.
// Input: {type: "xrinput", position: {x,y,z}, orientation: {x,y,z,w}, buttons: [{pressed, value}]}
import { edges, motionScaler, pose, xrToRobot } from "./common.js";

export function createVR({ scale = 1 } = {}) {
  const scaler = motionScaler(scale);
  const edge = edges();
  let last = null;
  let engaged = false;
  let gripperClosed = false;
  return {
    kind: "vr",
    handle(ev) {
      if (ev.type !== "xrinput") return [];
      const b = (i) => ev.buttons?.[i] || { pressed: false, value: 0 };
      const actions = [];
      engaged = b(1).pressed || b(1).value > 0.5;
      const trigger = b(0).value ?? (b(0).pressed ? 1 : 0);
      if (!gripperClosed && trigger > 0.6) {
        gripperClosed = true;
        actions.push({ type: "gripper", closed: true });
      } else if (gripperClosed && trigger < 0.4) {
        gripperClosed = false;
        actions.push({ type: "gripper", closed: false });
      }
      if (edge("A", b(4).pressed)) actions.push({ type: "reset" });
      if (ev.position && ev.orientation) last = xrToRobot(ev.position, ev.orientation);
      return actions;
    },
    command() {
      return last ? pose(scaler.apply(last.p, engaged), last.q, engaged) : null;
    },
    scaler, // the operator's motion scaling (translation; rotation is 1:1)
  };
}
