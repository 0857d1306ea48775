// Latency as the operator feels it, measured in the browser from the protocol alone (pure: no DOM).
//
// command -> state: the first state carrying a command's seq, minus that command's send time
//   (the state echoes it as t_sent).
// command -> frame: the first *displayed* video frame that shows a command's seq, minus its send
//   time. The video itself carries no seq, so frames are identified by their RTP timestamp: the
//   worker stamps pts = tick * rtp_per_tick, aiortc adds a random origin, and the gateway sends one
//   `frame_clock {rtp, tick, rtp_per_tick}` anchor per peer connection. requestVideoFrameCallback
//   gives each displayed frame's rtpTimestamp and expected display time; the tick maps to the seq
//   through the state of the same tick (worker state and frame are made in the same tick).

export function median(xs) {
  if (!xs.length) return null;
  const s = [...xs].sort((a, b) => a - b);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
}

const KEEP_TICKS = 256;
const KEEP_SAMPLES = 40;

export class LatencyMeter {
  constructor() {
    this.ticks = new Map(); // tick -> {seq, t_sent}
    this.newestTick = -1;
    this.lastStateSeq = -1;
    this.lastFrameSeq = -1;
    this.clock = null;
    this.pendingFrames = []; // {rtp, t} or {tick, t}
    this.rtt = [];
    this.frame = [];
    this.report = { rtt: [], frame: [] };
  }

  reset() {
    // a new slot or a new peer connection: ticks and clocks of the old one mean nothing
    Object.assign(this, new LatencyMeter());
  }

  _sample(kind, v) {
    this[kind].push(v);
    if (this[kind].length > KEEP_SAMPLES) this[kind].shift();
    this.report[kind].push(v);
  }

  onState(st, now) {
    if (typeof st.tick !== "number") return;
    if (st.seq >= 0 && st.t_sent > 0) {
      this.ticks.set(st.tick, { seq: st.seq, t_sent: st.t_sent });
      if (this.ticks.size > KEEP_TICKS) this.ticks.delete(this.ticks.keys().next().value);
      if (st.seq > this.lastStateSeq) {
        this.lastStateSeq = st.seq;
        this._sample("rtt", now - st.t_sent);
      }
    }
    this.newestTick = Math.max(this.newestTick, st.tick);
    this._resolve();
  }

  setClock(clock) {
    this.clock = { rtp: clock.rtp >>> 0, tick: clock.tick, per: clock.rtp_per_tick || 4500 };
    this._resolve();
  }

  tickOf(rtpTimestamp) {
    if (!this.clock) return null;
    const d = ((rtpTimestamp >>> 0) - this.clock.rtp) | 0; // signed 32-bit: RTP wraps
    return this.clock.tick + Math.round(d / this.clock.per);
  }

  onFrame(rtpTimestamp, displayTime) {
    if (typeof rtpTimestamp !== "number") return;
    this.pendingFrames.push({ rtp: rtpTimestamp, t: displayTime });
    if (this.pendingFrames.length > 128) this.pendingFrames.shift();
    this._resolve();
  }

  _resolve() {
    if (!this.clock) return;
    const keep = [];
    for (const f of this.pendingFrames) {
      const tick = this.tickOf(f.rtp);
      const info = this.ticks.get(tick);
      if (info) {
        if (info.seq > this.lastFrameSeq) {
          this.lastFrameSeq = info.seq;
          this._sample("frame", f.t - info.t_sent);
        }
      } else if (tick > this.newestTick - 64) {
        keep.push(f); // its state has not arrived yet
      }
    }
    this.pendingFrames = keep;
  }

  summary() {
    return { rtt_ms: median(this.rtt), frame_ms: median(this.frame) };
  }

  // The periodic `latency` report: medians since the last one (null when nothing was measured).
  takeReport() {
    const out = { rtt_ms: median(this.report.rtt), frame_ms: median(this.report.frame) };
    this.report = { rtt: [], frame: [] };
    return out;
  }
}

// Ticks per second over a sliding window of states.
export class RateMeter {
  constructor(windowMs = 2000) {
    this.windowMs = windowMs;
    this.points = [];
  }
  add(tick, now) {
    this.points.push([tick, now]);
    while (this.points.length > 2 && now - this.points[0][1] > this.windowMs) this.points.shift();
  }
  rate() {
    if (this.points.length < 2) return null;
    const [t0, a] = this.points[0];
    const [t1, b] = this.points[this.points.length - 1];
    return b > a ? ((t1 - t0) * 1000) / (b - a) : null;
  }
}
