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

test("the walk takes repetitions in plan order: pre-test, training, post-test, then questionnaires", async () => {
  const { walkPlan, recordEpisode, afterEpisode, stepText } = await import("../../gateway/web/js/study.js");
  const plan = { ...PLAN, steps: [
    { block: "b1", phase: "pre", device: "keyboard", task: "eval_pose", repetitions: 2 },
    { block: "b1", phase: "training", device: "keyboard", task: "calib_pose", repetitions: 1 },
    { block: "b1", phase: "post", device: "keyboard", task: "eval_pose", repetitions: 2 },
    { block: "b1", phase: "task", device: "keyboard", task: "lift", repetitions: 1 },
    { block: "b1", phase: "survey", device: "keyboard", questionnaire: "nasa_tlx" },
    { block: "b2", phase: "pre", device: "gamepad", task: "eval_pose", repetitions: 2 },
  ] };
  const scored = { kept: true, success: false, metrics: { score: 12 } };
  let counts = {};
  assert.equal(walkPlan(plan, counts).index, 0);
  counts = recordEpisode(counts, "eval_pose", "keyboard", scored);
  assert.deepEqual(afterEpisode(plan, counts, new Set(), "eval_pose", "keyboard"), { leave: false, next: plan.steps[0] });
  assert.equal(stepText(walkPlan(plan, counts).steps[0]), "b1 · keyboard: pre-test eval_pose 1/2");
  counts = recordEpisode(counts, "eval_pose", "keyboard", scored);
  // the pre-test is done: the next step is another task, so the page leaves
  assert.deepEqual(afterEpisode(plan, counts, new Set(), "eval_pose", "keyboard"), { leave: true, next: plan.steps[1] });
  // an eval attempt during training is the post-test's, never the training's
  counts = recordEpisode(counts, "eval_pose", "keyboard", scored);
  let w = walkPlan(plan, counts);
  assert.equal(w.index, 1);
  assert.equal(w.steps[2].count, 1);
  counts = recordEpisode(counts, "calib_pose", "keyboard", { kept: true, success: true, metrics: { score: 80 } });
  counts = recordEpisode(counts, "eval_pose", "keyboard", scored);
  assert.equal(walkPlan(plan, counts).index, 3);
  // a study task counts kept successful demos only: a failure, a dropped one, the operator's "failed"
  for (const ep of [{ kept: true, success: false }, { kept: false, success: true }, { kept: true, success: true, operator_success: false }]) {
    assert.equal(recordEpisode(counts, "lift", "keyboard", ep), counts);
  }
  // a demo the store takes later counts: a sweep stores it (a scored attempt by its score, above)
  const pending = { kept: false, success: true, error: "recording_pending: StorageError: could not store the demo after 3 attempts" };
  assert.deepEqual(recordEpisode(counts, "lift", "keyboard", pending), { ...counts, "lift|keyboard": 1 });
  const pendingAttempt = { ...pending, success: false, metrics: { score: 30 } };
  assert.equal(recordEpisode(counts, "eval_pose", "keyboard", pendingAttempt)["eval_pose|keyboard"], counts["eval_pose|keyboard"] + 1);
  counts = recordEpisode(counts, "lift", "keyboard", { kept: true, success: false, operator_success: true });
  w = walkPlan(plan, counts);
  assert.equal(w.current.questionnaire, "nasa_tlx");
  assert.deepEqual(afterEpisode(plan, counts, new Set(), "lift", "keyboard").next, plan.steps[4]);
  // another device's attempts count for its own block only
  counts = recordEpisode(counts, "eval_pose", "gamepad", scored);
  w = walkPlan(plan, counts, new Set([surveyKey("nasa_tlx", "b1", "keyboard")]));
  assert.equal(w.index, 5);
  assert.ok(w.steps[5].current && !w.steps[4].current && w.steps[5].count === 1);
  counts = recordEpisode(counts, "eval_pose", "gamepad", scored);
  w = walkPlan(plan, counts, new Set([surveyKey("nasa_tlx", "b1", "keyboard")]));
  assert.ok(w.finished && w.current === null);
  assert.deepEqual(afterEpisode(plan, counts, new Set([surveyKey("nasa_tlx", "b1", "keyboard")]), "eval_pose", "gamepad"), { leave: true, next: null });
});
