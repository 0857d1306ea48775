// What the page says about its session: pure functions of protocol messages (node tests in tests/web/).

// Errors after which reconnecting with the same token cannot help: the page stops and asks.
export const FATAL_HINTS = {
  not_authenticated: "this gateway requires a token: paste yours below",
  auth_invalid: "the token was refused: paste a valid one below",
  auth_expired: "the token has expired: paste a new one below",
  auth_revoked: "the token was revoked: paste a new one below",
};

// The banner for an error message, and whether the page must stop reconnecting and show the token field.
export function fatalBanner(err) {
  if (!err || !err.fatal) return null;
  const hint = FATAL_HINTS[err.code] || "the gateway closed the session";
  return { text: `${err.code}: ${err.reason} — ${hint}`, askToken: err.code in FATAL_HINTS };
}

// The regions a task can be joined in (welcome.regions), "local" when the gateway lists none.
export function regionsFor(welcome, task) {
  const served = welcome?.regions?.[task];
  return served && served.length ? served : welcome?.regions ? [] : ["local"];
}

// The HUD's "control" cell: a missing device is said, not hidden behind "ok".
export function controlStatus(kind, { pads = [], hid = false } = {}, state = null) {
  if (kind === "gamepad" && !pads.length) return { text: "no gamepad detected: connect one and press a button", alert: true };
  if (kind === "spacemouse" && !hid && !pads.some((p) => /3dconnexion|space/i.test(p.id || ""))) {
    return { text: "no 3D mouse connected: press “Connect 3D mouse”", alert: true };
  }
  if (!state) return { text: "–", alert: false };
  if (state.cutoff) return { text: "CUT OFF: release and re-engage", alert: true };
  return { text: state.clamped ? "at workspace limit" : "ok", alert: false };
}

// The status line after an episode ended: kept or not, both verdicts side by side.
export function episodeSummary(m) {
  const q = m.metrics || {};
  const f = (x, d = 2) => (typeof x === "number" && isFinite(x) ? x.toFixed(d) : "–");
  const verdict = m.operator_success == null ? "" : `, you said ${m.operator_success ? "success" : "failure"}`;
  const sim = `simulator: ${m.success ? "success" : "no success"}`;
  // a curriculum attempt's score, also for one stored later: it is the score the stored demo carries
  const score = typeof q.score === "number" && isFinite(q.score) ? `score ${q.score.toFixed(0)}, ` : "";
  if (m.error?.startsWith("recording_pending")) {
    return `episode ${m.episode} recorded, saved later (${m.error}): ${score}the platform stores it when it can`;
  }
  if (m.error) return `episode ${m.episode} NOT RECORDED (${m.error}): the platform could not save it`;
  if (!m.kept) return `episode ${m.episode} not saved (${m.reason}${m.reason === "discard" ? "" : ": no motion"})`;
  return `episode ${m.episode} saved as ${m.demo} (${m.reason}; ${sim}${verdict}): ${score}path ${f(q.path_length_m)} m, ` +
    `time ${f(q.duration_s, 1)} s, jitter ${f(q.jitter_trans_mps2, 1)} m/s², latency ${f(1000 * q.latency_mean_s, 0)} ms`;
}

// The HUD's "hand" cell: where the worker says the end effector is and how open the gripper is, so
// an operator (and a test) sees the device's effect in the robot's state, not in what was sent.
export function handText(state) {
  if (!state?.ee?.p) return "–";
  const [x, y, z] = state.ee.p.map((c) => c.toFixed(3));
  const g = typeof state.gripper === "number" ? ` · gripper ${Math.round(100 * state.gripper)}% open` : "";
  return `x ${x} y ${y} z ${z} m${g}`;
}

// Haptics on the phone: a double buzz when the safety cut-off trips, a long one on success; once per
// change (prev: the previous state or null). Returns a navigator.vibrate pattern or null.
export function hapticFor(prev, state) {
  if (!state) return null;
  const sameEpisode = prev && prev.episode === state.episode;
  if (state.cutoff && !(sameEpisode && prev.cutoff)) return [80, 60, 80];
  if (state.success && !(sameEpisode && prev.success)) return [250];
  return null;
}
