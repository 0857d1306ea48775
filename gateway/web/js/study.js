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
