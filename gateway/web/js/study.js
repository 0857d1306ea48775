// The study view: the participant's plan and the questionnaires (pure; node tests in tests/web/).
// The gateway sends the plan (`study` message) and checks the answers; these functions only word
// the plan and build the `survey` message from what the form holds.

export const TLX_LABELS = {
  mental: "Mental demand: how mentally demanding was the task?",
  physical: "Physical demand: how physically demanding was the task?",
  temporal: "Temporal demand: how hurried or rushed was the pace?",
  performance: "Performance: how successful were you? (0 perfect … 100 failure)",
  effort: "Effort: how hard did you have to work?",
  frustration: "Frustration: how insecure, discouraged, irritated, stressed were you?",
};

const PHASES = { pre: "pre-test", training: "training", post: "post-test", task: "task", survey: "questionnaire" };

// The plan as rows: one per step, surveys carry a key the page marks saved with `survey_saved`.
export function planRows(plan, saved = new Set()) {
  return plan.steps.map((s) => {
    if (s.phase === "survey") {
      const key = surveyKey(s.questionnaire, s.block, s.device);
      const name = s.questionnaire === "nasa_tlx" ? "NASA-TLX" : "Likert questionnaire";
      return { key, survey: s, done: saved.has(key), text: `${s.block} · ${s.device}: ${name}${saved.has(key) ? " ✓ saved" : ""}` };
    }
    return { key: null, survey: null, done: false, text: `${s.block} · ${s.device}: ${PHASES[s.phase]} ${s.task} × ${s.repetitions}` };
  });
}

export function surveyKey(kind, block, device) {
  return `${kind}:${block}:${device}`;
}

// The `survey` message for a step, from the form's values: ratings {subscale: 0..100} and pairs
// [chosen subscale per pair] for NASA-TLX, answers {item: 1..scale} for Likert. Unanswered fields
// are left out, so the gateway's `invalid_survey` names what is missing.
const answered = (v) => v !== undefined && v !== null && v !== "" && isFinite(Number(v));

function numbers(keys, values) {
  return Object.fromEntries(keys.filter((k) => answered(values?.[k])).map((k) => [k, Number(values[k])]));
}

export function surveyMessage(plan, step, values) {
  const base = { type: "survey", kind: step.questionnaire, study: plan.study, block: step.block, device: step.device };
  if (step.questionnaire === "nasa_tlx") {
    const msg = { ...base, ratings: numbers(plan.tlx_subscales, values.ratings) };
    if (plan.tlx_pairs.length) msg.pairs = plan.tlx_pairs.map((_, i) => values.pairs?.[i] ?? "");
    return msg;
  }
  return { ...base, answers: numbers(Object.keys(plan.likert_items), values.answers) };
}

// ------------------------------------------------------------------ walking the plan
// Which finished episodes count toward a step's repetitions: a scored curriculum attempt (the
// `score` metric: exactly the attempts the worker appends for `cobalt study report`), or a kept,
// successful demo of a study task (the operator's verdict when given, else the simulator's). A demo
// the store takes later (recording_pending) counts as kept: a sweep stores it, scored, into the report.
export function countsAsRepetition(ep) {
  if (ep?.metrics && "score" in ep.metrics) return true;
  const stored = Boolean(ep?.kept) || Boolean(ep?.error?.startsWith("recording_pending"));
  return stored && Boolean(ep.operator_success ?? ep.success);
}

export function repetitionKey(task, device) {
  return `${task}|${device}`;
}

// counts {"task|device": repetitions done}, after one more finished episode of task with device.
export function recordEpisode(counts, task, device, ep) {
  if (!countsAsRepetition(ep)) return counts;
  const key = repetitionKey(task, device);
  return { ...counts, [key]: (counts[key] || 0) + 1 };
}

// Where the participant is: the steps take the repetitions of their task and device in plan order
// (a pre-test's first `repetitions`, the post-test the next ones, as the report reads them), a
// questionnaire is done once saved. The current step is the first one not done; null: finished.
export function walkPlan(plan, counts = {}, saved = new Set()) {
  const left = { ...counts };
  let current = -1;
  const steps = plan.steps.map((s, i) => {
    let done;
    let count = 0;
    if (s.phase === "survey") {
      done = saved.has(surveyKey(s.questionnaire, s.block, s.device));
    } else {
      const key = repetitionKey(s.task, s.device);
      count = Math.min(s.repetitions, left[key] || 0);
      left[key] = (left[key] || 0) - count;
      done = count >= s.repetitions;
    }
    if (!done && current < 0) current = i;
    return { step: s, index: i, count, done };
  });
  for (const r of steps) r.current = r.index === current;
  return { steps, current: current < 0 ? null : plan.steps[current], index: current, finished: current < 0 };
}

// What the page does after an episode ended while driving `task` with `device`: stay on the task
// while the current step is still it, otherwise leave and go on to the next step (a questionnaire
// step opens its form).
export function afterEpisode(plan, counts, saved, task, device) {
  const { current, finished } = walkPlan(plan, counts, saved);
  if (finished) return { leave: true, next: null };
  const same = current.phase !== "survey" && current.task === task && current.device === device;
  return { leave: !same, next: current };
}

// One row's words: the step with its progress ("2/3").
export function stepText(row) {
  const s = row.step;
  if (s.phase === "survey") return planRows({ steps: [s] }, row.done ? new Set([surveyKey(s.questionnaire, s.block, s.device)]) : new Set())[0].text;
  return `${s.block} · ${s.device}: ${PHASES[s.phase]} ${s.task} ${row.count}/${s.repetitions}${row.done ? " ✓" : ""}`;
}
