import assert from "node:assert/strict";
import { test } from "node:test";

import { LatencyMeter, RateMeter, median } from "../../gateway/web/js/latency.js";

test("command -> state rtt: the first state carrying each seq", () => {
  const m = new LatencyMeter();
  m.onState({ tick: 10, seq: 1, t_sent: 1000 }, 1030);
  m.onState({ tick: 11, seq: 1, t_sent: 1000 }, 1080); // same seq again: not a new sample
  m.onState({ tick: 12, seq: 3, t_sent: 1100 }, 1120);
  assert.deepEqual(m.rtt, [30, 20]);
  assert.deepEqual(m.takeReport(), { rtt_ms: 25, frame_ms: null });
  assert.deepEqual(m.takeReport(), { rtt_ms: null, frame_ms: null });
});

test("command -> frame: rtp timestamps map to ticks through the frame clock, across the 32-bit wrap", () => {
  const m = new LatencyMeter();
  const origin = 2 ** 32 - 9000; // the sender's random origin puts tick 100 just below the wrap
  m.onFrame(origin, 5); // before the clock is known: kept
  m.setClock({ rtp: origin, tick: 100, rtp_per_tick: 4500 });
  m.onState({ tick: 100, seq: 7, t_sent: 900 }, 950);
  assert.deepEqual(m.frame, [5 - 900]);
  m.onFrame((origin + 2 * 4500) >>> 0, 1040); // tick 102, after the wrap; its state comes later
  assert.equal(m.frame.length, 1);
  m.onState({ tick: 102, seq: 9, t_sent: 1000 }, 1020);
  assert.deepEqual(m.frame.slice(1), [40]);
  m.onFrame((origin + 3 * 4500) >>> 0, 1090);
  m.onState({ tick: 103, seq: 9, t_sent: 1000 }, 1070); // still seq 9: not a new frame sample
  assert.equal(m.frame.length, 2);
  assert.equal(m.tickOf((origin - 4500) >>> 0), 99);
});

test("median and tick rate", () => {
  assert.equal(median([3, 1, 2]), 2);
  assert.equal(median([]), null);
  const r = new RateMeter(2000);
  for (let i = 0; i <= 40; i++) r.add(i, i * 50);
  assert.ok(Math.abs(r.rate() - 20) < 1e-9);
});
