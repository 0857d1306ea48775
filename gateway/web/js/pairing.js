// Pairing and arms on the page: pure functions of protocol messages (node tests in tests/web/).
// A session of a two-arm task may be driven by two devices (docs/protocol.md, "Pairing"): the page
// says which arm this device drives, offers a code (and its QR link) for a second device, and in VR
// gives each controller its own arm.

// The arms of a task (task_info.arms, robot order); tasks that predate arms have one, "main".
export function armsOf(taskInfo) {
  const arms = taskInfo?.arms;
  return Array.isArray(arms) && arms.length ? arms : ["main"];
}

// The arms this device drives: a paired device its one arm; the first device every arm no paired
// device drives (`arms` messages say which once a device paired).
export function mine({ taskInfo, pairedArm = null, arms = null }) {
  if (pairedArm) return [pairedArm];
  if (arms) return arms.mine;
  return armsOf(taskInfo);
}

// The HUD's "arm" cell.
export function armText({ taskInfo, pairedArm = null, arms = null }) {
  const all = armsOf(taskInfo);
  const own = mine({ taskInfo, pairedArm, arms });
  if (!own.length) return "none: a paired device drives " + all.join(" and ");
  const which = all.length === 1 ? own[0] : own.join(" + ");
  const others = arms?.paired?.length ? ` · paired device: ${arms.paired.join(" + ")}` : "";
  return `${which}${pairedArm ? " (paired device)" : ""}${others}`;
}

// Which arm "pair a second device" offers: the last arm this device drives (the left of a two-arm
// task; a one-arm task's only arm, handed over); null for a paired device or when it drives none.
export function armToPair({ taskInfo, pairedArm = null, arms = null }) {
  if (pairedArm) return null;
  const own = mine({ taskInfo, pairedArm, arms });
  return own.length ? own[own.length - 1] : null;
}

// The absolute join link of a `pair_code` (its url is relative to the web client).
export function pairLink(origin, code) {
  return new URL(code.url, origin).href;
}

// The `pair_join` a page opened from a pairing link sends instead of `join` (null: not a pairing link).
export function pairJoinFrom(params, device = "phone") {
  const code = params.get("pair");
  if (!code) return null;
  const msg = { type: "pair_join", code: code.trim(), device };
  const session = params.get("session");
  if (session) msg.session = session;
  return msg;
}

// VR with both controllers: which arm a controller drives (right hand -> "right", left -> "left"),
// only on a task with those arms and only when this device drives it; null: the controller is idle.
// A one-arm task keeps today's mapping (the right controller drives the arm, without an `arm` field).
export function armForHand(handedness, taskInfo, own) {
  const arms = armsOf(taskInfo);
  if (arms.length === 1) return handedness === "left" ? null : arms[0];
  return arms.includes(handedness) && own.includes(handedness) ? handedness : null;
}

// A command for an arm: the `arm` field only on multi-arm tasks (single-arm bytes stay unchanged).
export function withArm(msg, arm, taskInfo) {
  return armsOf(taskInfo).length > 1 && arm ? { ...msg, arm } : msg;
}
