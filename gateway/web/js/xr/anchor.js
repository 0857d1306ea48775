// Snap re-centre for the headset (pure; node tests in tests/web/xr.test.mjs).
// WebXR's `local` space keeps the yaw the session started with, so an operator who turns towards a
// more comfortable direction would push the controller "forward" and see the arm go sideways, and the
// video panel would be behind them. Re-centre takes the viewer's heading now as the new forward: the
// controller's pose is turned by -yaw about the vertical axis before the device mapping sees it, and
// the panel is placed in front of the viewer again. Only yaw is taken (a tilted head must not tilt the
// robot's frame), and never while the clutch is engaged: the mapping would jump under the held arm.
// Frames: WebXR (y up, -z forward, x right); poses {position: {x,y,z}, orientation: {x,y,z,w}}.

// The heading of an orientation: the angle about +y from -z to where its forward (-z) points, in rad.
export function yawOf(o) {
  // forward = R(o) * (0, 0, -1): the third column of R negated
  const fx = -2 * (o.x * o.z + o.w * o.y);
  const fz = -(1 - 2 * (o.x * o.x + o.y * o.y));
  return Math.atan2(-fx, -fz);
}

const yawQuat = (yaw) => ({ x: 0, y: Math.sin(yaw / 2), z: 0, w: Math.cos(yaw / 2) });

function mul(a, b) { // the Hamilton product a * b of {x,y,z,w} quaternions
  return {
    x: a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
    y: a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
    z: a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
    w: a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
  };
}

function rotY({ x, y, z }, yaw) { // a point turned by `yaw` about +y
  const c = Math.cos(yaw);
  const s = Math.sin(yaw);
  return { x: c * x + s * z, y, z: -s * x + c * z };
}

// The anchor: the heading taken as forward (0: the session's own) and how many times it was taken.
export const NO_ANCHOR = Object.freeze({ yaw: 0, count: 0 });

// Re-centre on the viewer's orientation now; refused (the same anchor back) while engaged.
export function recenter(anchor, viewerOrientation, engaged) {
  if (engaged || !viewerOrientation) return anchor;
  return { yaw: yawOf(viewerOrientation), count: anchor.count + 1 };
}

// A pose as the device mapping should see it: turned so that the anchor's heading is -z (forward).
export function anchored(anchor, pose) {
  if (!anchor.yaw) return pose;
  return {
    position: rotY(pose.position, -anchor.yaw),
    orientation: mul(yawQuat(-anchor.yaw), pose.orientation),
  };
}

// Where the video panel goes: `distance` metres ahead of the viewer along its heading, at eye height
// plus `drop` (slightly below the eyes is easier on the neck), facing the viewer.
export function panelPlacement(viewer, { distance = 1.3, drop = -0.1 } = {}) {
  const yaw = yawOf(viewer.orientation);
  const ahead = rotY({ x: 0, y: 0, z: -distance }, yaw);
  const p = viewer.position;
  return { position: [p.x + ahead.x, p.y + drop, p.z + ahead.z], yaw };
}

// The panel's model matrix (column-major, as WebGL takes it): a unit quad (x, y in -0.5..0.5, facing
// +z) scaled to width x height metres, turned by the placement's yaw and moved to its position.
export function panelMatrix(placement, width, height) {
  const c = Math.cos(placement.yaw);
  const s = Math.sin(placement.yaw);
  const [px, py, pz] = placement.position;
  return new Float32Array([
    c * width, 0, -s * width, 0,
    0, height, 0, 0,
    s, 0, c, 0,
    px, py, pz, 1,
  ]);
}

// The panel's size: `width` metres wide, the video's aspect ratio (square until the video has one).
export function panelSize(videoWidth, videoHeight, width = 1.0) {
  const aspect = videoWidth > 0 && videoHeight > 0 ? videoHeight / videoWidth : 1;
  return { width, height: width * aspect };
}
