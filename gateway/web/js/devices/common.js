// Shared pieces of the device mappings: every device ends in one of two command shapes (pure).
//   twist: {mode: "twist", twist: {v: [vx, vy, vz] m/s, w: [wx, wy, wz] rad/s}}
//   pose:  {mode: "pose", pose: {p: [x, y, z] m, q: [w, x, y, z]}, engaged}
// Robot frame: x forward (away from the operator), y left, z up. Actions are one-shot messages:
//   {type: "gripper", closed}, {type: "reset"}, {type: "end", success}.

// m/s, rad/s. Devices use 30 % of the task maxima: at 0.3 m/s the Panda sags ~10 cm while tracking.
export const DEFAULT_LIMITS = { linear: 0.15, angular: 0.8 };

export function limitsFrom(taskInfo = {}, scale = 0.3) {
  const lin = taskInfo.max_linear_speed ?? 0.25;
  const ang = taskInfo.max_angular_speed ?? 1.3;
  return { linear: lin * scale, angular: ang * scale };
}

export const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));
const round = (x) => Math.round(x * 1e5) / 1e5 || 0; // also turns -0 into 0

// Radial dead zone with rescaling, so small stick noise is 0 and full deflection is still 1.
export function deadzone(x, dz = 0.12) {
  const a = Math.abs(x);
  if (a <= dz) return 0;
  return (Math.sign(x) * (a - dz)) / (1 - dz);
}

export function twist(v, w, limits = DEFAULT_LIMITS) {
  return {
    mode: "twist",
    twist: {
      v: v.map((x) => round(clamp(x, -1, 1) * limits.linear)),
      w: w.map((x) => round(clamp(x, -1, 1) * limits.angular)),
    },
  };
}

export function normalize(q) {
  const n = Math.hypot(...q) || 1;
  const out = q.map((c) => c / n);
  return out[0] < 0 ? out.map((c) => -c) : out; // w >= 0: one sign per rotation
}

export function pose(p, q, engaged) {
  return { mode: "pose", pose: { p: p.map(round), q: normalize(q).map(round) }, engaged: !!engaged };
}

export function quatMul(a, b) {
  const [aw, ax, ay, az] = a;
  const [bw, bx, by, bz] = b;
  return [
    aw * bw - ax * bx - ay * by - az * bz,
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
  ];
}

export function axisAngle(axis, angle) {
  const s = Math.sin(angle / 2);
  return [Math.cos(angle / 2), axis[0] * s, axis[1] * s, axis[2] * s];
}

// WebXR reference spaces are y up, -z forward, x right. To the robot frame (x forward, y left,
// z up): x_r = -z, y_r = -x, z_r = y (a proper rotation, so a quaternion's vector part maps alike).
export function xrToRobot(position, orientation) {
  const p = [-position.z, -position.x, position.y];
  const o = orientation; // DOMPointReadOnly-like {x, y, z, w}
  const q = [o.w, -o.z, -o.x, o.y];
  return { p, q };
}

// Edge detector for buttons: true once per press.
export function edges() {
  const prev = new Map();
  return (name, pressed) => {
    const was = prev.get(name) || false;
    prev.set(name, !!pressed);
    return !!pressed && !was;
  };
}

// Motion scaling for the pose devices (phone, VR): while engaged the output position is the engage
// point plus `scale` times the device's motion since then, so 0.5 makes big arm motions fine and 2
// reaches further. The scale is latched at each engage: changing it mid-motion would be a jump (the
// worker's cut-off). Disengaged, the device position passes through (the worker holds anyway).
export function motionScaler(initial = 1) {
  let scale = initial;
  let active = null; // {anchor, scale} while engaged
  return {
    set scale(s) {
      if (Number.isFinite(s) && s > 0) scale = s;
    },
    get scale() {
      return scale;
    },
    apply(p, engaged) {
      if (!engaged) {
        active = null;
        return p;
      }
      if (!active) active = { anchor: p.slice(), scale };
      return p.map((c, i) => active.anchor[i] + active.scale * (c - active.anchor[i]));
    },
  };
}
