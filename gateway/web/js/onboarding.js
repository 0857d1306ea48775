// The onboarding view's content: pure functions of the gateway's `progress` message (node tests in
// tests/web/). Calibration -> evaluation -> tasks, each with the operator's score on this device and
// what it unlocks; the next step is the gateway's (gateway/onboarding.py), worded here.

const score = (x) => (typeof x === "number" && isFinite(x) ? x.toFixed(0) : null);

// One row per curriculum step: done (tried at least once) or todo, with the best score and attempts.
function stepRow(s) {
  const best = score(s.best);
  const limit = s.time_limit_s ? `, ${s.time_limit_s} s limit` : "";
  const text = best === null ? `not tried yet${limit}` : `best ${best} · ${s.attempts} attempt${s.attempts === 1 ? "" : "s"}${limit}`;
  return { task: s.task, state: best === null ? "todo" : "done", text };
}

// One row per task: unlocked, or locked with each unmet requirement and the score so far.
function taskRow(t) {
  if (t.unlocked) {
    const text = t.needs.length ? `unlocked (${t.needs.map((n) => `${n.task} ${score(n.best)} ≥ ${n.min_score}`).join(", ")})` : "open";
    return { task: t.task, state: "unlocked", text };
  }
  const missing = t.needs.filter((n) => !n.met).map((n) => {
    const have = score(n.best) === null ? "no score yet" : `best ${score(n.best)}`;
    return `${n.task} ≥ ${n.min_score}${n.any_device ? " (any device)" : ""}: ${have}`;
  });
  return { task: t.task, state: "locked", text: `locked — needs ${missing.join("; ")}` };
}

export function progressView(p) {
  const cal = p.curriculum.filter((s) => s.stage === "calibration");
  const ev = p.curriculum.filter((s) => s.stage === "evaluation");
  const sections = [
    { id: "calibration", title: "1 · Calibration (get to know the device)", rows: cal.map(stepRow) },
    { id: "evaluation", title: "2 · Evaluation (timed, scored)", rows: ev.map(stepRow) },
    { id: "tasks", title: "3 · Tasks", rows: p.tasks.map(taskRow) },
  ];
  const unlocked = p.tasks.filter((t) => t.unlocked).length;
  const tried = p.curriculum.filter((s) => s.attempts > 0).length;
  return {
    device: p.device,
    sections,
    summary: `${tried} of ${p.curriculum.length} curriculum steps tried · ${unlocked} of ${p.tasks.length} tasks unlocked with ${p.device}`,
    next: p.next ? { task: p.next, text: `Next: ${p.next} — ${p.next_reason}` } : { task: null, text: p.next_reason },
  };
}
