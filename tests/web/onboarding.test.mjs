// The onboarding view's texts: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { progressView } from "../../gateway/web/js/onboarding.js";

const P = {
  device: "keyboard",
  curriculum: [
    { task: "calib_pose", stage: "calibration", kind: "pose", best: 81.4, attempts: 2, time_limit_s: null },
    { task: "eval_pose", stage: "evaluation", kind: "pose", best: 42, attempts: 1, time_limit_s: 40 },
    { task: "eval_trace", stage: "evaluation", kind: "trace", best: null, attempts: 0, time_limit_s: 30 },
  ],
  tasks: [
    { task: "lift", unlocked: false, needs: [{ task: "eval_pose", min_score: 60, best: 42, met: false, any_device: false }] },
    { task: "stack", unlocked: false, needs: [{ task: "eval_trace", min_score: 30, best: null, met: false, any_device: true }] },
    { task: "pour", unlocked: true, needs: [] },
  ],
  next: "eval_pose",
  next_reason: "lift needs eval_pose >= 60 (best 42)",
};

test("calibration, evaluation and tasks each list their rows with the operator's scores", () => {
  const v = progressView(P);
  assert.deepEqual(v.sections.map((s) => s.id), ["calibration", "evaluation", "tasks"]);
  assert.deepEqual(v.sections[0].rows, [{ task: "calib_pose", state: "done", text: "best 81 · 2 attempts" }]);
  assert.equal(v.sections[1].rows[0].text, "best 42 · 1 attempt, 40 s limit");
  assert.equal(v.sections[1].rows[1].state, "todo");
  assert.match(v.sections[1].rows[1].text, /not tried yet, 30 s limit/);
});

test("a locked task says what it needs; an unlocked one says so", () => {
  const [lift, stack, pour] = progressView(P).sections[2].rows;
  assert.equal(lift.state, "locked");
  assert.equal(lift.text, "locked — needs eval_pose ≥ 60: best 42");
  assert.match(stack.text, /eval_trace ≥ 30 \(any device\): no score yet/);
  assert.deepEqual(pour, { task: "pour", state: "unlocked", text: "open" });
  const passed = progressView({ ...P, tasks: [{ task: "lift", unlocked: true,
    needs: [{ task: "eval_pose", min_score: 60, best: 70, met: true, any_device: false }] }] });
  assert.equal(passed.sections[2].rows[0].text, "unlocked (eval_pose 70 ≥ 60)");
});

test("the summary counts progress and the next step comes from the gateway", () => {
  const v = progressView(P);
  assert.equal(v.summary, "2 of 3 curriculum steps tried · 1 of 3 tasks unlocked with keyboard");
  assert.deepEqual(v.next, { task: "eval_pose", text: "Next: eval_pose — lift needs eval_pose >= 60 (best 42)" });
  const done = progressView({ ...P, next: "", next_reason: "every task is unlocked with keyboard" });
  assert.deepEqual(done.next, { task: null, text: "every task is unlocked with keyboard" });
});
