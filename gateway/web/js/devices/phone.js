// Phone -> absolute pose with a clutch (hold the on-screen "move" button to engage).
// Android Chrome: WebXR immersive-ar viewer pose (position in metres, orientation), mapped from the
// XR frame to the robot frame. iOS (no WebXR): DeviceOrientation gives the rotation, and on-screen
// touch drags give translation (a virtual position integrated from the drags: 1 px = `metresPerPx`).
// Inputs: {type: "xrpose", position: {x,y,z}, orientation: {x,y,z,w}}
//         {type: "orientation", alpha, beta, gamma}  (degrees, as in DeviceOrientationEvent)
//         {type: "drag", dx, dy, plane: "xy" | "z"}  (pixels; screen x right, y down)
//         {type: "clutch", down}   {type: "gripper"} (toggle)   {type: "align"} (heading now = forward)
import { axisAngle, motionScaler, pose, quatMul, xrToRobot } from "./common.js";

const DEG = Math.PI / 180;

// DeviceOrientation (intrinsic Z-X'-Y'': alpha about z, beta about x', gamma about y'') to a
// quaternion [w,x,y,z] in the earth frame (x east, y north, z up), taken as the robot frame; only
// rotations relative to the engage moment matter, so the heading offset cancels.
export function orientationToQuat(alpha, beta, gamma) {
  const qz = axisAngle([0, 0, 1], (alpha || 0) * DEG);
  const qx = axisAngle([1, 0, 0], (beta || 0) * DEG);
  const qy = axisAngle([0, 1, 0], (gamma || 0) * DEG);
  return quatMul(quatMul(qz, qx), qy);
}

export function createPhone({ metresPerPx = 0.0005, scale = 1 } = {}) {
  const scaler = motionScaler(scale);
  let p = [0, 0, 0];
  let q = [1, 0, 0, 0];
  let havePose = false;
  let engaged = false;
  let gripperClosed = false;
  let alpha = 0; // the latest compass heading (degrees) and the one "align" took as forward
  let yaw = 0;
  return {
    kind: "phone",
    handle(ev) {
      switch (ev.type) {
        case "xrpose": {
          ({ p, q } = xrToRobot(ev.position, ev.orientation));
          havePose = true;
          return [];
        }
        case "orientation":
          if (ev.alpha == null && ev.beta == null) return [];
          alpha = ev.alpha || 0;
          q = quatMul(axisAngle([0, 0, 1], -yaw * DEG), orientationToQuat(ev.alpha, ev.beta, ev.gamma));
          havePose = true;
          return [];
        case "drag":
          // screen up = forward (+x), screen right = right (-y); the z pad: screen up = up (+z)
          if (ev.plane === "z") p = [p[0], p[1], p[2] - ev.dy * metresPerPx];
          else p = [p[0] - ev.dy * metresPerPx, p[1] - ev.dx * metresPerPx, p[2]];
          p = p.map((c) => Math.max(-9.9, Math.min(9.9, c)));
          havePose = true;
          return [];
        case "align": // one tap: the way the phone points now is the robot's forward (not while engaged: a jump)
          if (!engaged) yaw = alpha;
          return [];
        case "clutch":
          engaged = !!ev.down;
          return [];
        case "gripper":
          gripperClosed = !gripperClosed;
          return [{ type: "gripper", closed: gripperClosed }];
        default:
          return [];
      }
    },
    command() {
      return havePose ? pose(scaler.apply(p, engaged), q, engaged) : null;
    },
    scaler, // the operator's motion scaling (translation; rotation is 1:1)
  };
}
