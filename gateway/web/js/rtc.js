// The video: a receive-only peer connection signalled over the session's WebSocket.
// The gateway passes the worker's H.264 through (no re-encoding); this side decodes and shows it,
// counts frames (getStats framesDecoded) and timestamps each displayed frame for the latency meter.

export class Video {
  constructor(videoEl, send, meter, iceServers = []) {
    this.el = videoEl;
    this.send = send;
    this.meter = meter;
    this.iceServers = iceServers;
    this.pc = null;
    this.stats = { framesDecoded: 0, fps: null, codec: null, jitterMs: null, firstFrameMs: null };
    this.presented = 0;
    this._t0 = 0;
  }

  async start() {
    this.stop();
    const pc = new RTCPeerConnection({ iceServers: this.iceServers });
    this.pc = pc;
    this._t0 = performance.now();
    pc.addTransceiver("video", { direction: "recvonly" });
    pc.ontrack = (ev) => {
      this.el.srcObject = new MediaStream([ev.track]);
      this.el.play().catch(() => {});
      this._watchFrames();
    };
    await pc.setLocalDescription(await pc.createOffer());
    // aiortc takes no trickled candidates: send the offer once gathering is done (or after 2 s).
    await new Promise((resolve) => {
      if (pc.iceGatheringState === "complete") return resolve();
      const timer = setTimeout(resolve, 2000);
      pc.addEventListener("icegatheringstatechange", () => {
        if (pc.iceGatheringState === "complete") {
          clearTimeout(timer);
          resolve();
        }
      });
    });
    if (this.pc !== pc) return;
    this.send({ type: "rtc_offer", sdp: pc.localDescription.sdp });
  }

  async onAnswer(sdp) {
    if (this.pc) await this.pc.setRemoteDescription({ type: "answer", sdp });
  }

  _watchFrames() {
    if (!("requestVideoFrameCallback" in HTMLVideoElement.prototype)) return;
    const el = this.el;
    const onFrame = (_now, md) => {
      if (this.stats.firstFrameMs === null) this.stats.firstFrameMs = performance.now() - this._t0;
      this.presented = md.presentedFrames;
      this.meter.onFrame(md.rtpTimestamp, performance.timeOrigin + md.expectedDisplayTime);
      if (this.pc) el.requestVideoFrameCallback(onFrame);
    };
    el.requestVideoFrameCallback(onFrame);
  }

  async poll() {
    if (!this.pc) return this.stats;
    const report = await this.pc.getStats();
    let inbound = null;
    report.forEach((s) => {
      if (s.type === "inbound-rtp" && s.kind === "video") inbound = s;
    });
    if (inbound) {
      const codec = inbound.codecId && report.get(inbound.codecId);
      Object.assign(this.stats, {
        framesDecoded: inbound.framesDecoded || 0,
        fps: inbound.framesPerSecond ?? null,
        codec: codec ? codec.mimeType : null,
        jitterMs: inbound.jitterBufferEmittedCount
          ? (1000 * inbound.jitterBufferDelay) / inbound.jitterBufferEmittedCount
          : null,
        width: inbound.frameWidth,
        state: this.pc.connectionState,
      });
    }
    return this.stats;
  }

  stop() {
    if (this.pc) {
      this.pc.close();
      this.pc = null;
    }
    this.el.srcObject = null;
  }
}
