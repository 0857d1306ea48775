// The camera picker: node --test tests/web/
import assert from "node:assert/strict";
import { test } from "node:test";

import { viewAspect, viewChoices, viewMessage } from "../../gateway/web/js/cameras.js";

test("each camera alone, then all side by side; one camera: no picker", () => {
  const c = viewChoices(["front", "wrist"]);
  assert.deepEqual(c.map((x) => x.id), ["front", "wrist", "tile"]);
  assert.equal(c[2].label, "front + wrist");
  assert.deepEqual(viewMessage(c[1]), { type: "view", cameras: ["wrist"] });
  assert.deepEqual([viewAspect(c[0]), viewAspect(c[2]), viewAspect(null)], [1, 2, 1]);
  assert.deepEqual(viewChoices(["front"]), []);
  assert.deepEqual(viewChoices(undefined), []);
  assert.deepEqual(viewChoices(["a", "b", "c", "d"]).at(-1).cameras, ["a", "b", "c"]); // the protocol's limit
  assert.deepEqual(viewChoices(["a", "a", "b"]).map((x) => x.id), ["a", "b", "tile"]);
});
