// A robot station in the page (pure; node tests in tests/web/robot.test.mjs). Two jobs:
// - the HUD's control line says why the arm is held and how to recover, from the state's `estop`,
//   `fault` and `hold` (docs/protocol.md, docs/robot.md), so the operator is never left guessing;
// - each command reports the newest video frame the operator saw (`frame`, a worker tick), so the
//   station holds the arm when the operator's own video froze, not only when its camera did.

const HELD = {
  no_command: "waiting for your first command",
  stale_command: "stale command (your commands stopped arriving)",
  stale_video: "stale video (your picture froze or has not started)",
  link_lost: "the station lost its bus (Redis)",
};

// Faults an operator cannot read from the driver's own words (the state's `fault.message` keeps them).
const FAULTS = {
  stale_state: "the arm stopped answering (its state froze)",
  disconnected: "the station lost its connection to the arm",
};

// The control line for `state`; `device` is the simulation's line (session.js controlStatus), kept
// for a missing device, the cut-off and normal control. States without `hold` are not a robot's.
export function robotControl(state, device) {
  if (!state || !("hold" in state)) return device;
  if (state.estop) return { text: "STOPPED: press Reset to resume", alert: true };
  const f = state.fault;
  if (f) {
    const what = FAULTS[f.mode] || (f.errors?.length ? f.errors.join(", ") : f.message || f.mode);
    const again = f.recovery_failed ? " (the recovery did not take: press it again)" : "";
    return { text: `${f.mode === "reflex" ? "reflex" : "fault"}: ${what} — press Reset${again}`, alert: true };
  }
  if (device.alert || !state.hold || state.hold === "cutoff") return device;
  return { text: `held: ${HELD[state.hold] || state.hold.replaceAll("_", " ")}`, alert: state.hold !== "no_command" };
}

// The newest frame shown in a <video> element: requestVideoFrameCallback's RTP timestamp, mapped to
// the worker's tick by the latency meter's frame_clock. tick() is -1 before the first frame, and
// undefined where the browser cannot tell (the field is then left out of the command).
export class ShownFrame {
  constructor(el) {
    this.rtp = null;
    this.supported = typeof el?.requestVideoFrameCallback === "function";
    if (!this.supported) return;
    const onFrame = (_now, md) => {
      if (typeof md?.rtpTimestamp === "number") this.rtp = md.rtpTimestamp;
      el.requestVideoFrameCallback(onFrame);
    };
    el.requestVideoFrameCallback(onFrame);
  }

  reset() { // a new peer connection: the old one's timestamps mean nothing
    this.rtp = null;
  }

  tick(meter) {
    if (!this.supported) return undefined;
    const t = this.rtp == null ? null : meter.tickOf(this.rtp);
    return t == null ? -1 : t;
  }
}
