// The study view's plan and survey messages: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { planRows, surveyKey, surveyMessage } from "../../gateway/web/js/study.js";

const PLAN = {
  study: "pilot", participant: "p1", condition: "curriculum", devices: ["keyboard"], consent: "ok",
  steps: [
    { block: "b1", phase: "pre", device: "keyboard", task: "eval_pose", repetitions: 3 },
    { block: "b1", phase: "training", device: "keyboard", task: "calib_pose", repetitions: 1 },
    { block: "b1", phase: "survey", device: "keyboard", questionnaire: "nasa_tlx" },
    { block: "b1", phase: "survey", device: "keyboard", questionnaire: "likert" },
  ],
  tlx_subscales: ["mental", "physical", "temporal", "performance", "effort", "frustration"],
  tlx_pairs: [], likert_scale: 5, likert_items: { easy: "It was easy.", fast: "I was fast." },
};

test("the plan reads as steps and marks saved questionnaires", () => {
  const rows = planRows(PLAN, new Set([surveyKey("nasa_tlx", "b1", "keyboard")]));
  assert.equal(rows[0].text, "b1 · keyboard: pre-test eval_pose × 3");
  assert.equal(rows[1].text, "b1 · keyboard: training calib_pose × 1");
  assert.equal(rows[2].text, "b1 · keyboard: NASA-TLX ✓ saved");
  assert.ok(rows[2].done && !rows[3].done && rows[3].survey.questionnaire === "likert");
});

test("the survey messages carry every subscale or item as numbers", () => {
  const tlx = surveyMessage(PLAN, PLAN.steps[2], { ratings: { mental: "55", physical: "10", temporal: "20",
    performance: "30", effort: "40", frustration: "5" } });
  assert.deepEqual(tlx, { type: "survey", kind: "nasa_tlx", study: "pilot", block: "b1", device: "keyboard",
    ratings: { mental: 55, physical: 10, temporal: 20, performance: 30, effort: 40, frustration: 5 } });
  const withPairs = surveyMessage({ ...PLAN, tlx_pairs: [["mental", "physical"]] }, PLAN.steps[2],
    { ratings: {}, pairs: ["physical"] });
  assert.deepEqual(withPairs.pairs, ["physical"]);
  const lk = surveyMessage(PLAN, PLAN.steps[3], { answers: { easy: "4", fast: "2" } });
  assert.deepEqual(lk.answers, { easy: 4, fast: 2 });
  // unanswered items are left out (the gateway then names them), never sent as null
  assert.deepEqual(surveyMessage(PLAN, PLAN.steps[3], { answers: { easy: undefined, fast: "3" } }).answers, { fast: 3 });
  const blankPair = surveyMessage({ ...PLAN, tlx_pairs: [["mental", "physical"]] }, PLAN.steps[2], { ratings: {}, pairs: [] });
  assert.deepEqual(blankPair.pairs, [""]);
});
