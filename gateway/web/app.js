// Cobalt web client: join a task, watch the video, drive with any device (no build step).
// The pure parts (device mappings, latency) are ES modules under js/ with node unit tests; this
// file only wires them to the DOM, the WebSocket and the browser's device APIs.
import { createDevice } from "./js/devices/index.js";
import { edges, limitsFrom } from "./js/devices/common.js";
import { snapshot } from "./js/devices/gamepad.js";
import { HID_FILTERS, MODE_NAMES } from "./js/devices/spacemouse.js";
import { envOf, guidance, phoneFeatures } from "./js/guidance.js";
import { viewAspect, viewChoices, viewMessage } from "./js/cameras.js";
import { LatencyMeter, RateMeter } from "./js/latency.js";
import { controlStatus, episodeSummary, fatalBanner, handText, hapticFor, regionsFor } from "./js/session.js";
import { Video } from "./js/rtc.js";
import { NO_ANCHOR, anchored, recenter } from "./js/xr/anchor.js";
import { VideoPanel } from "./js/xr/panel.js";
import { progressView } from "./js/onboarding.js";
import { TLX_LABELS, afterEpisode, recordEpisode, repetitionKey, stepText, surveyKey, surveyMessage, walkPlan } from "./js/study.js";
import { armForHand, armsOf, armText, armToPair, mine, pairJoinFrom, pairLink, withArm } from "./js/pairing.js";
import qrcode from "./vendor/qrcode-generator.js";
import { ShownFrame, robotControl } from "./js/robot.js";

const $ = (id) => document.getElementById(id);
const shownFrame = new ShownFrame($("video")); // a robot station holds the arm when this freezes
const params = new URLSearchParams(location.search);
// A join link carries its token in the fragment (`/#token=...`), which the browser never sends to a server.
const fragment = new URLSearchParams(location.hash.slice(1));
const HELP = {
  keyboard: "W/S forward/back · A/D left/right · Q/E up/down · arrows pitch/yaw · Z/X roll · Space gripper · hold Shift: clutch (freeze)",
  gamepad: "left stick move · right stick yaw/pitch · RT/LT up/down · RB/LB roll · A gripper · Y reset · hold B: clutch",
  spacemouse: "push/tilt the cap · left button gripper · hold right button: clutch · the mode button: both, translation only, rotation only",
  phone: "Start XR (Android) or allow motion (iOS) · hold “hold to move” and move the phone · drag the pads to translate",
  vr: "Start XR · hold squeeze to move · trigger closes the gripper · A resets · B (or Re-centre) re-centres: where you face becomes forward · thumbstick click: next camera",
};

const JOIN_REFUSALS = new Set([
  "unknown_task", "unknown_region", "forbidden_task", "too_many_sessions", "pair_invalid", "pair_forbidden",
]);

const app = {
  ws: null, session: null, assigned: null, device: null, seq: 0, gripperClosed: false,
  lastState: null, episodeStart: null, queue: null, errors: [], fatal: null, connects: 0, welcome: null, rehello: false,
  meter: new LatencyMeter(), rate: new RateMeter(), video: null, timers: [],
  progress: null, study: null, surveysSaved: new Set(), surveyStep: null,
  studyCounts: {}, studyRun: null, // the plan's repetitions done (task|device), the step being driven
  pairedArm: null, arms: null, armDevices: {}, // pairing: this device's bound arm, the `arms` news, VR per arm
};
window.cobalt = app; // for tests and the curious

function send(msg) {
  if (app.ws && app.ws.readyState === WebSocket.OPEN) app.ws.send(JSON.stringify(msg));
}

function setStatus(text) {
  $("status").textContent = text;
}

function showBanner(text) {
  $("banner").textContent = text || "";
  $("banner").hidden = !text;
}

function fillRegions() {
  const regions = regionsFor(app.welcome, $("task").value);
  $("region").replaceChildren(...regions.map((r) => new Option(r, r)));
  if (params.get("region") && regions.includes(params.get("region"))) $("region").value = params.get("region");
  $("join-btn").disabled = !regions.length;
  if (app.welcome && $("task").value && !regions.length) $("join-msg").textContent = `no worker serves ${$("task").value} yet`;
}

function supportedDevices(all) {
  const ok = { keyboard: true, gamepad: "getGamepads" in navigator, spacemouse: true,
    phone: "xr" in navigator || "DeviceOrientationEvent" in window, vr: "xr" in navigator };
  return all.filter((d) => d in ok);
}

// ------------------------------------------------------------------ connection
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws`);
  app.ws = ws;
  app.connects += 1;
  ws.onopen = () => {
    const token = app.token || fragment.get("token") || params.get("token") || localStorage.getItem("cobalt-token") ||
      undefined;
    send(token ? { type: "hello", token, client: "web" } : { type: "hello", client: "web" });
  };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  ws.onclose = () => {
    if (app.rehello) { // watchUntilJoinable: say hello again at once, quietly
      app.rehello = false;
      connect();
      return;
    }
    stopDriving();
    $("drive").hidden = true;
    if (app.fatal) { // the same token would be refused again: stop, say why, ask for another
      setStatus(`disconnected: ${app.fatal.code}`);
      return;
    }
    setStatus("disconnected — reconnecting…");
    setTimeout(connect, 1500);
  };
}

// A page opened before its first worker registered (the first seconds of `make up`) is told there is
// nothing to join yet. Until there is, it says hello again every few seconds: a fresh welcome lists the
// tasks and regions the gateway knows by then, so the page fills in without a reload.
const REHELLO_MS = 3000;
function watchUntilJoinable() {
  clearTimeout(app.joinableWatch);
  const joinable = () => Boolean($("task").value) && !$("join-btn").disabled;
  if (joinable() || app.pairTried) return;
  app.joinableWatch = setTimeout(() => {
    if (joinable() || app.assigned || app.queue || app.ws?.readyState !== WebSocket.OPEN) return;
    app.rehello = true;
    app.ws.close();
  }, REHELLO_MS);
}

function connectWithToken() {
  const token = $("token").value.trim();
  if (!token) return;
  app.token = token;
  localStorage.setItem("cobalt-token", token);
  app.fatal = null;
  showBanner("");
  $("auth").hidden = true;
  setStatus("connecting…");
  connect();
}

function onMessage(m) {
  switch (m.type) {
    case "welcome": {
      app.session = m.session;
      app.user = m.user;
      app.welcome = m;
      showBanner("");
      $("auth").hidden = true;
      setStatus(`connected as ${m.user}`);
      const picked = $("task").value; // a fresh welcome (watchUntilJoinable) keeps the visitor's pick
      $("task").replaceChildren(...m.tasks.map((t) => new Option(t, t)));
      if (m.tasks.includes(picked)) $("task").value = picked;
      loadCatalog();
      fillRegions();
      $("device").replaceChildren(...supportedDevices(m.devices).map((d) => new Option(d, d)));
      if (params.get("device")) $("device").value = params.get("device");
      showGuidance();
      $("join").hidden = false;
      $("join-msg").textContent = m.tasks.length ? "" : "no tasks yet: is a worker running?";
      const pairJoin = !app.rejoin && !app.pairTried && pairJoinFrom(params, params.get("device") || "phone");
      if (pairJoin) { // opened from a pairing link (the first device's QR code): join its session as its arm
        app.pairTried = true; // once: a refused or used code is not sent again on a reconnect
        if ($("device").querySelector(`option[value="${pairJoin.device}"]`)) $("device").value = pairJoin.device;
        send(pairJoin);
        setStatus(`pairing with code ${pairJoin.code}…`);
      } else if (params.get("task") || app.rejoin) join(params.get("task") || app.rejoin);
      app.rejoin = null;
      requestProgress();
      watchUntilJoinable();
      break;
    }
    case "progress":
      app.progress = m;
      renderProgress();
      studyFromProgress(m);
      break;
    case "study":
      app.study = m;
      app.surveysSaved = new Set(JSON.parse(localStorage.getItem(`cobalt-surveys-${m.study}`) || "[]"));
      app.studyCounts = JSON.parse(localStorage.getItem(countsStore(m)) || "{}");
      renderStudy();
      break;
    case "consent_saved":
      if (app.study) app.study = { ...app.study, consented: true };
      setStatus("consent saved: the study can start");
      renderStudy();
      renderProgress();
      break;
    case "survey_saved":
      app.surveysSaved.add(surveyKey(m.kind, m.block, m.device));
      localStorage.setItem(`cobalt-surveys-${m.study}`, JSON.stringify([...app.surveysSaved]));
      $("survey-form").hidden = true;
      app.surveyStep = null;
      $("survey-msg").textContent = "";
      renderStudy();
      setStatus(`answers saved (${m.kind}, ${m.block}, ${m.device})`);
      break;
    case "shutdown": // the gateway is restarting: reconnect (onclose) and join the same task again
      app.rejoin = app.assigned?.task || null;
      setStatus("gateway restarting — reconnecting…");
      break;
    case "queued":
      $("join").hidden = true;
      $("onboarding").hidden = $("study").hidden = true;
      $("drive").hidden = false;
      $("queue").hidden = false;
      $("queue-pos").textContent = `${m.position} of ${m.length}`;
      app.queue = m.position;
      setStatus(`queued for ${m.task}`);
      break;
    case "assigned":
      app.assigned = m;
      app.queue = null;
      $("queue").hidden = true;
      startDriving(m);
      break;
    case "paired": // a second device of the session: it drives one arm
      app.assigned = m;
      app.pairedArm = m.arm;
      app.queue = null;
      $("queue").hidden = true;
      startDriving(m);
      break;
    case "arms": // a device paired or left: which arms this one drives now
      app.arms = m;
      app.meter.reset(); // the state's seq may have been another device's (docs/protocol.md, "Pairing")
      showArms();
      break;
    case "pair_code":
      showPairCode(m);
      break;
    case "state":
      onState(m);
      break;
    case "episode_end": // the previous episode's verdict goes to the status line; the HUD is the new episode's
      app.lastEpisode = m;
      setStatus(episodeSummary(m));
      if (m.metrics && "score" in m.metrics) requestProgress(); // a scored attempt: the view follows
      studyEpisode(m);
      break;
    case "rtc_answer":
      app.video?.onAnswer(m.sdp);
      break;
    case "frame_clock":
      app.meter.setClock(m);
      break;
    case "released":
      setStatus(m.rehoming ? "worker lost — moving you to another one…" : `released: ${m.reason}`);
      stopDriving(true);
      break;
    case "left":
      app.studyRun = null;
      stopDriving();
      $("drive").hidden = true;
      $("join").hidden = false;
      setStatus(`connected as ${app.user}`);
      requestProgress();
      renderStudy();
      break;
    case "error": {
      app.errors.push(m);
      const banner = fatalBanner(m);
      if (banner) {
        app.fatal = m;
        showBanner(banner.text);
        $("auth").hidden = !banner.askToken;
        $("join").hidden = true;
        break;
      }
      if (!app.assigned && JOIN_REFUSALS.has(m.code)) { // back to the form, with the reason
        $("drive").hidden = true;
        $("join").hidden = false;
        setStatus(`connected as ${app.user}`);
      }
      if (m.code === "not_qualified") requestProgress(); // the view shows what to do next
      if (m.code === "invalid_survey") { // the form stays open with the reason next to it
        $("survey-msg").textContent = `${m.code}: ${m.reason}`;
        break;
      }
      $(app.assigned ? "help" : "join-msg").textContent = `${m.code}: ${m.reason}`;
      break;
    }
    default:
      break;
  }
}

// ------------------------------------------------------------------ onboarding and study
function requestProgress() {
  send({ type: "progress", device: $("device").value || "keyboard" });
}

function pickTask(task) {
  if ([...$("task").options].some((o) => o.value === task)) {
    $("task").value = task;
    $("task").dispatchEvent(new Event("change"));
  }
}

function renderProgress() {
  const p = app.progress;
  const onDrive = !$("drive").hidden;
  const gate = app.study && !app.study.consented; // a participant sees the consent first
  $("onboarding").hidden = !p || !p.curriculum.length || onDrive || gate; // no curriculum: no view
  if (!p) return;
  const v = progressView(p);
  $("ob-device").textContent = `with ${v.device}`;
  $("ob-summary").textContent = v.summary;
  $("ob-sections").replaceChildren(...v.sections.filter((s) => s.rows.length).map((s) => {
    const div = document.createElement("div");
    div.className = "ob-section";
    div.id = `ob-${s.id}`;
    const h = document.createElement("h3");
    h.textContent = s.title;
    const ul = document.createElement("ul");
    ul.append(...s.rows.map((r) => {
      const li = document.createElement("li");
      li.className = `ob-row ${r.state}${r.task === v.next.task ? " next" : ""}`;
      li.dataset.task = r.task;
      const b = document.createElement("b");
      b.textContent = r.task;
      const span = document.createElement("span");
      span.textContent = r.text;
      li.append(b, span);
      li.onclick = () => pickTask(r.task);
      return li;
    }));
    div.append(h, ul);
    return div;
  }));
  $("ob-next").textContent = v.next.text;
  $("ob-join-next").hidden = !v.next.task;
  $("ob-join-next").dataset.task = v.next.task || "";
}

// The participant's walk through the plan (js/study.js `walkPlan`): the consent gate first, then
// the current step highlighted with "start" (its task, with the plan's device) or its questionnaire.
function countsStore(plan) {
  return `cobalt-study-${plan.study}-${plan.participant}`;
}

function saveCounts() {
  if (app.study) localStorage.setItem(countsStore(app.study), JSON.stringify(app.studyCounts));
}

function studyFromProgress(p) { // the profile's attempts (Redis) also count: attempts made elsewhere, a reload
  if (!app.study) return;
  let changed = false;
  for (const c of p.curriculum || []) {
    const key = repetitionKey(c.task, p.device);
    if ((c.attempts || 0) > (app.studyCounts[key] || 0)) {
      app.studyCounts = { ...app.studyCounts, [key]: c.attempts };
      changed = true;
    }
  }
  if (changed) {
    saveCounts();
    renderStudy();
  }
}

function studyEpisode(ep) {
  const plan = app.study;
  const task = app.assigned?.task;
  if (!plan || !task) return;
  // never counted twice: a scored attempt's `progress` (the profile's attempts) is taken as a maximum
  app.studyCounts = recordEpisode(app.studyCounts, task, app.deviceKind, ep);
  saveCounts();
  if (!app.studyRun) return; // driving something off the plan: the participant leaves when they want
  const { leave, next } = afterEpisode(plan, app.studyCounts, app.surveysSaved, task, app.deviceKind);
  if (!leave) return;
  app.studyRun = null;
  stopDriving(true);
  send({ type: "leave" });
  setStatus(next ? `step done — next: ${next.phase === "survey" ? "questionnaire" : next.task}` : "study complete — thank you");
}

function startStep(step) {
  const dev = $("device");
  if (![...dev.options].some((o) => o.value === step.device)) dev.append(new Option(step.device, step.device));
  dev.value = step.device;
  pickTask(step.task);
  app.studyRun = step;
  join(step.task);
}

function renderStudy() {
  const plan = app.study;
  $("study").hidden = !plan || !$("drive").hidden;
  if (!plan) return;
  const gate = !plan.consented;
  $("study-name").textContent = `${plan.study} · ${plan.participant} · devices: ${plan.devices.join(", ")}`;
  $("study-consent").textContent = plan.consent;
  $("study-agree").hidden = !gate;
  if (gate) { // before anything: no join form, no onboarding, only the consent and the plan to read
    $("join").hidden = true;
    $("onboarding").hidden = true;
  } else if ($("drive").hidden && !app.fatal) {
    $("join").hidden = false;
  }
  const walk = walkPlan(plan, app.studyCounts, app.surveysSaved);
  $("study-next").textContent = gate ? "Read the text above and press “I agree” to begin."
    : walk.finished ? "Study complete — thank you." : `Now: ${stepText(walk.steps[walk.index])}`;
  $("study-plan").replaceChildren(...walk.steps.map((r) => {
    const li = document.createElement("li");
    li.textContent = stepText(r);
    li.classList.toggle("done", r.done);
    li.classList.toggle("current", r.current);
    if (r.current && !gate) {
      const b = document.createElement("button");
      b.type = "button";
      if (r.step.phase === "survey") {
        b.textContent = "answer";
        b.className = "survey-open";
        b.onclick = () => openSurvey(r.step);
      } else {
        b.textContent = "start";
        b.className = "study-start";
        b.onclick = () => startStep(r.step);
      }
      li.append(b);
    }
    return li;
  }));
  const cur = walk.current;
  if (!gate && cur?.phase === "survey" && app.surveyStep !== cur && $("drive").hidden) openSurvey(cur); // at its step
}

function field(label, input, out) {
  const l = document.createElement("label");
  const span = document.createElement("span");
  span.textContent = label;
  l.append(span, input);
  if (out) l.append(out);
  return l;
}

function openSurvey(step) {
  const plan = app.study;
  app.surveyStep = step;
  $("survey-msg").textContent = "";
  const fields = [];
  if (step.questionnaire === "nasa_tlx") {
    $("survey-title").textContent = `NASA-TLX after ${step.block} (${step.device}): 0 = very low … 100 = very high`;
    for (const s of plan.tlx_subscales) {
      const input = Object.assign(document.createElement("input"), { type: "range", min: 0, max: 100, step: 5, value: 50, name: s });
      const out = document.createElement("output");
      out.textContent = "50";
      input.oninput = () => (out.textContent = input.value);
      fields.push(field(TLX_LABELS[s] || s, input, out));
    }
    plan.tlx_pairs.forEach(([a, b], i) => {
      const fs = document.createElement("fieldset");
      fs.append(Object.assign(document.createElement("legend"), { textContent: `Which contributed more to your workload? (${i + 1}/15)` }));
      for (const c of [a, b]) fs.append(field(c, Object.assign(document.createElement("input"), { type: "radio", name: `pair-${i}`, value: c })));
      fields.push(fs);
    });
  } else {
    $("survey-title").textContent = `After ${step.block} (${step.device}): 1 = strongly disagree … ${plan.likert_scale} = strongly agree`;
    for (const [id, text] of Object.entries(plan.likert_items)) {
      const fs = document.createElement("fieldset");
      fs.append(Object.assign(document.createElement("legend"), { textContent: text }));
      for (let v = 1; v <= plan.likert_scale; v++) {
        fs.append(field(String(v), Object.assign(document.createElement("input"), { type: "radio", name: `likert-${id}`, value: v })));
      }
      fields.push(fs);
    }
  }
  $("survey-fields").replaceChildren(...fields);
  $("survey-form").hidden = false;
}

function submitSurvey(ev) {
  ev.preventDefault();
  const plan = app.study;
  const step = app.surveyStep;
  if (!plan || !step) return;
  const form = $("survey-form");
  const checked = (name) => form.querySelector(`input[name="${name}"]:checked`)?.value;
  const values = {
    ratings: Object.fromEntries(plan.tlx_subscales.map((s) => [s, form.querySelector(`input[name="${s}"]`)?.value])),
    pairs: plan.tlx_pairs.map((_, i) => checked(`pair-${i}`)),
    answers: Object.fromEntries(Object.keys(plan.likert_items).map((k) => [k, checked(`likert-${k}`)])),
  };
  send(surveyMessage(plan, step, values)); // kept open until `survey_saved`; an error shows beside it
}

function join(task) {
  const device = $("device").value || "keyboard";
  send({ type: "join", task: task || $("task").value, region: $("region").value || "local", device });
  $("join-msg").textContent = "";
}

// ------------------------------------------------------------------ driving
function startDriving(assigned) {
  stopDriving(true);
  const kind = $("device").value || "keyboard";
  app.device = createDevice(kind, limitsFrom(assigned.task_info));
  app.deviceKind = kind;
  // VR on a two-arm task: both controllers in one XR session, one device mapping per arm.
  app.armDevices = {};
  if (kind === "vr" && armsOf(assigned.task_info).length > 1) {
    for (const arm of armsOf(assigned.task_info)) app.armDevices[arm] = createDevice(kind, limitsFrom(assigned.task_info));
  }
  showArms();
  app.meter.reset();
  app.rate = new RateMeter();
  $("join").hidden = true;
  $("onboarding").hidden = $("study").hidden = true;
  $("drive").hidden = false;
  $("help").textContent = HELP[kind] || "";
  $("xr-btn").hidden = !(kind === "phone" || kind === "vr") || !("xr" in navigator);
  $("hid-btn").hidden = !(kind === "spacemouse" && "hid" in navigator);
  $("sm-mode-btn").hidden = kind !== "spacemouse";
  showMode();
  $("hud-phone-row").hidden = kind !== "phone";
  showCameras(assigned.task_info?.cameras);
  $("touch").hidden = kind !== "phone";
  $("estop-btn").hidden = !assigned.task_info?.robot; // a real arm: a stop button, always in reach
  document.body.classList.toggle("phone", kind === "phone");
  $("scale-row").hidden = !app.device.scaler;
  $("align-btn").hidden = kind !== "phone";
  $("recenter-btn").hidden = kind !== "vr";
  $("scale").value = localStorage.getItem("cobalt-motion-scale") || "1";
  if (app.device.scaler) app.device.scaler.scale = Number($("scale").value);
  if (kind === "phone") keepAwake();
  setStatus(`driving ${assigned.task} (worker ${assigned.worker}, slot ${assigned.slot})`);
  shownFrame.reset();
  app.video = new Video($("video"), send, app.meter, app.iceServers || []);
  app.video.start().catch((e) => ($("help").textContent = `video: ${e}`));
  const period = 1000 / (assigned.task_info?.rate_hz || 20);
  app.timers.push(setInterval(tick, period));
  app.timers.push(setInterval(hud, 250));
  app.timers.push(setInterval(report, 2000));
  document.activeElement?.blur?.();
}

// The phone is held still while driving: without a wake lock its screen dims mid-episode. The lock
// is dropped when the page is hidden, so it is taken again when the page comes back.
async function keepAwake() {
  try {
    app.wakeLock = (await navigator.wakeLock?.request("screen")) || null;
    app.wakeLockState = app.wakeLock ? "held" : "absent";
  } catch {
    app.wakeLock = null; // refused (battery saver, no user gesture yet): the phone just dims as usual
    app.wakeLockState = "refused";
  }
  $("hud-phone").textContent = phoneFeatures({ wakeLock: app.wakeLockState, vibrate: typeof navigator.vibrate === "function" });
}
document.addEventListener("visibilitychange", () => {
  if (document.visibilityState === "visible" && app.deviceKind === "phone" && app.timers.length) keepAwake();
});

function stopDriving(keepView = false) {
  if (!keepView) {
    app.pairedArm = null;
    app.arms = null;
    $("pair-panel").hidden = true;
  }
  app.wakeLock?.release?.().catch?.(() => {});
  app.wakeLock = null;
  app.timers.forEach(clearInterval);
  app.timers = [];
  app.video?.stop();
  app.video = null;
  if (!keepView) app.assigned = null;
}

// `arm`: the arm these actions are for (VR on a two-arm task); a gripper message then names it.
function act(actions, arm = null) {
  for (const a of actions) {
    if (a.type === "gripper") {
      app.gripperClosed = a.closed;
      $("hud-gripper").textContent = a.closed ? "closed" : "open";
      $("grip-btn").classList.toggle("closed", a.closed);
      send(withArm(a, arm, app.assigned?.task_info));
      continue;
    }
    send(a);
  }
}

// ------------------------------------------------------------------ arms and pairing
function armView() {
  return { taskInfo: app.assigned?.task_info, pairedArm: app.pairedArm, arms: app.arms };
}

// The HUD says which arm this device drives (two-arm tasks, or once a device paired); the pair
// button offers the next arm to hand to a second device.
function showArms() {
  const view = armView();
  const multi = armsOf(view.taskInfo).length > 1;
  $("hud-arm-row").hidden = !(multi || app.pairedArm || app.arms);
  $("hud-arm").textContent = armText(view);
  const arm = armToPair(view);
  $("pair-btn").hidden = !arm;
  $("pair-btn").dataset.arm = arm || "";
  $("pair-btn").textContent = multi ? `Pair a second device (${arm} arm)` : "Pair a second device";
}

function showPairCode(m) {
  const link = pairLink(location.origin, m);
  $("pair-code").textContent = m.code;
  $("pair-arm").textContent = m.arm;
  $("pair-ttl").textContent = `${Math.round(m.expires_s)} s`;
  $("pair-link").href = link;
  $("pair-link").textContent = link;
  try { // the QR code of the link: the second phone's camera opens it
    const qr = qrcode(0, "M");
    qr.addData(link);
    qr.make();
    $("pair-qr").src = qr.createDataURL(4, 2);
    $("pair-qr").hidden = false;
  } catch {
    $("pair-qr").hidden = true; // the link and the code still work
  }
  $("pair-panel").hidden = false;
}

// 20 Hz: poll polled devices, then send the device's command with the next seq.
function tick() {
  const d = app.device;
  if (!d) return;
  if (app.deviceKind === "gamepad" || (app.deviceKind === "spacemouse" && !app.hidDevice)) {
    const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
    const pad = app.deviceKind === "spacemouse" ? pads.find((p) => /3dconnexion|space/i.test(p.id)) : pads[0];
    if (pad) act(app.deviceKind === "gamepad" ? d.handle(snapshot(pad)) : d.handleGamepad(snapshot(pad)));
  }
  const perArm = Object.entries(app.armDevices);
  if (perArm.length) { // VR on a two-arm task: one command per arm this device drives
    const own = mine(armView());
    for (const [arm, dev] of perArm) {
      const c = own.includes(arm) ? dev.command() : null;
      if (!c) continue;
      app.seq += 1;
      send({ type: "cmd", seq: app.seq, t: Date.now(), ...c, arm });
    }
    return;
  }
  const cmd = d.command();
  if (!cmd) return;
  app.seq += 1;
  const frame = app.assigned?.task_info?.robot ? shownFrame.tick(app.meter) : undefined; // docs/robot.md
  send({ type: "cmd", seq: app.seq, t: Date.now(), ...cmd, frame });
}

// The task picker shows the selected task's description and sub-goals (GET /tasks.json: the catalog).
async function loadCatalog() {
  try {
    app.catalog = await (await fetch("tasks.json")).json();
  } catch {
    app.catalog = {};
  }
  showTask();
}

function showTask() {
  const info = (app.catalog || {})[$("task").value] || {};
  $("task-desc").textContent = info.description || "";
  // A picture of the task (gateway/web/thumbs/, rendered from its MuJoCo scene); a task without one has none.
  $("task-thumb").hidden = !$("task").value;
  if ($("task").value) $("task-thumb").src = `thumbs/${encodeURIComponent($("task").value)}.png`;
  $("task-goals").replaceChildren(...(info.subgoals || []).map((g) => Object.assign(document.createElement("li"), { textContent: g })));
}

$("task").onchange = showTask;

// Under the device picker: whether and how this browser drives the chosen device (js/guidance.js).
function showGuidance() {
  const g = guidance($("device").value, envOf(navigator, window));
  $("device-help").textContent = g.text;
  $("device-help").className = g.ok ? "msg ok" : "msg";
}
$("device").addEventListener("change", showGuidance);

// Cameras: each of the task's cameras, or all side by side; the worker renders the layout (`view`).
function showCameras(cameras) {
  const choices = viewChoices(cameras);
  app.view = null;
  $("view").style.aspectRatio = "";
  $("cameras").hidden = !choices.length;
  $("cameras").replaceChildren(...choices.map((c) => {
    const b = Object.assign(document.createElement("button"), { type: "button", textContent: c.label, title: `show ${c.label}` });
    b.dataset.view = c.id;
    b.classList.toggle("on", c.cameras[0] === cameras[0] && c.cameras.length === 1); // the task's render camera
    b.onclick = () => {
      send(viewMessage(c));
      app.view = c;
      $("view").style.aspectRatio = String(viewAspect(c));
      for (const other of $("cameras").children) other.classList.toggle("on", other === b);
      document.activeElement?.blur?.();
    };
    return b;
  }));
}

// In the headset the page's buttons are out of sight: the controller steps through the same choices.
function nextCamera() {
  const buttons = [...$("cameras").children];
  if (!buttons.length) return;
  const on = buttons.findIndex((b) => b.classList.contains("on"));
  buttons[(on + 1) % buttons.length].click();
}

// The 3D mouse's mode (6-DoF / translation only / rotation only), as on the device's driver.
function showMode() {
  if (app.device?.kind === "spacemouse") $("sm-mode-btn").textContent = `3D mouse: ${MODE_NAMES[app.device.mode]}`;
}

// HUD: the task's sub-goals, ticked off as the worker's `stage` reaches them (latched, in order).
function showGoals(st) {
  const goals = app.assigned?.task_info?.subgoals || [];
  $("hud-goals-row").hidden = goals.length === 0;
  $("hud-goals").textContent = goals.map((g, i) => `${i < (st.stage || 0) ? "✓" : "·"} ${g}`).join("  ");
}

function onState(st) {
  const now = Date.now();
  const buzz = app.deviceKind === "phone" ? hapticFor(app.lastState, st) : null;
  if (buzz) navigator.vibrate?.(buzz);
  app.lastState = st;
  app.meter.onState(st, now);
  app.rate.add(st.tick, now);
  if (app.episode !== st.episode) { // a new episode: nothing of the previous one's verdict stays
    app.episode = st.episode;
    app.episodeStart = now;
    $("hud-success").textContent = "–";
  }
  if (st.success) $("hud-success").textContent = "yes ✓";
  showGoals(st);
  showControl(st);
  $("hud-hand").textContent = handText(st);
}

// Safety: a jump beyond the speed limit (a dropped phone) disables control until re-engaged; a
// device that is not there is said too.
function showControl(st) {
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
  const c = robotControl(st, controlStatus(app.deviceKind, { pads, hid: !!app.hidDevice }, st));
  $("hud-control").textContent = c.text;
  $("hud-control").className = c.alert ? "alert" : "";
}

const ms = (x) => (x == null ? "–" : `${Math.round(x)} ms`);

async function hud() {
  const lat = app.meter.summary();
  $("hud-rtt").textContent = ms(lat.rtt_ms);
  $("hud-frame").textContent = ms(lat.frame_ms);
  const r = app.rate.rate();
  $("hud-tick").textContent = r == null ? "–" : `${r.toFixed(1)} Hz`;
  const st = app.lastState;
  showControl(st);
  if (st) {
    $("hud-episode").textContent = `${st.episode} · step ${st.step}`;
    const hz = app.assigned?.task_info?.rate_hz || 20;
    $("hud-timer").textContent = `${(st.step / hz).toFixed(1)} s`;
  }
  if (app.video) {
    const s = await app.video.poll();
    const fps = s.fps == null ? "" : ` · ${Math.round(s.fps)} fps`;
    $("hud-video").textContent = s.framesDecoded ? `${(s.codec || "").replace("video/", "")}${fps}` : "waiting";
  }
}

function report() {
  const r = app.meter.takeReport();
  if (r.rtt_ms != null || r.frame_ms != null) send({ type: "latency", ...r });
}

// ------------------------------------------------------------------ device inputs
function isTyping(ev) {
  return ["INPUT", "SELECT", "TEXTAREA"].includes(ev.target?.tagName);
}

for (const type of ["keydown", "keyup"]) {
  window.addEventListener(type, (ev) => {
    if (!app.device || app.deviceKind !== "keyboard" || isTyping(ev)) return;
    if (app.device.handles(ev.code)) ev.preventDefault();
    act(app.device.handle({ type, code: ev.code, repeat: ev.repeat }));
  });
}
window.addEventListener("blur", () => app.device?.handle?.({ type: "blur" }));

// One WebHID input report into the 3D mouse's mapping (the device test page and tests replay recorded ones).
app.onHidReport = (reportId, data) => app.device?.kind === "spacemouse" && act(app.device.handle({ reportId, data }));

async function connectHid() {
  const [dev] = await navigator.hid.requestDevice({ filters: HID_FILTERS });
  if (!dev) return;
  await dev.open();
  app.hidDevice = dev;
  dev.addEventListener("inputreport", (ev) => app.onHidReport(ev.reportId, ev.data));
}

async function startXR() {
  const mode = app.deviceKind === "vr" ? "immersive-vr" : "immersive-ar";
  // AR on a phone: without a DOM overlay the page (clutch, gripper) is not shown over the camera.
  const ar = mode === "immersive-ar";
  const xrSession = await navigator.xr.requestSession(mode, {
    optionalFeatures: ar ? ["local-floor", "dom-overlay"] : ["local-floor"],
    ...(ar ? { domOverlay: { root: document.body } } : {}),
  });
  app.xrSession = xrSession;
  xrSession.addEventListener("end", () => (app.xrSession = null));
  const { gl, layer } = await xrLayer(xrSession);
  const space = await xrSession.requestReferenceSpace("local").catch(() => xrSession.requestReferenceSpace("viewer"));
  // VR: the live video on a panel in front of the operator, and snap re-centre (js/xr/anchor.js)
  const panel = app.deviceKind === "vr" ? new VideoPanel(gl, $("video")) : null;
  app.xrPanel = panel;
  app.xrAnchor = NO_ANCHOR;
  const bEdge = edges();
  const onFrame = (_t, frame) => {
    xrSession.requestAnimationFrame(onFrame);
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
    gl.clearColor(0.07, 0.08, 0.1, app.deviceKind === "phone" ? 0 : 1); // AR: the camera shows through
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (app.deviceKind === "phone") {
      const pose = frame.getViewerPose(space);
      if (pose) app.device.handle({ type: "xrpose", ...pick(pose.transform) });
      return;
    }
    const perArm = Object.keys(app.armDevices).length > 0;
    const viewer = frame.getViewerPose(space);
    if (viewer && (!panel.placement || app.recenterWanted)) recenterXR(viewer.transform);
    for (const src of xrSession.inputSources) {
      // One arm: the right controller drives it. Two arms: right -> "right", left -> "left".
      const arm = armForHand(src.handedness, app.assigned?.task_info, mine(armView()));
      if (!src.gripSpace || !arm) continue;
      const pose = frame.getPose(src.gripSpace, space);
      if (!pose) continue;
      const buttons = src.gamepad ? Array.from(src.gamepad.buttons, (b) => ({ pressed: b.pressed, value: b.value })) : [];
      if (src.handedness !== "left") { // the right controller's buttons steer the view
        if (bEdge("B", buttons[5]?.pressed)) app.recenterWanted = true; // B (xr-standard 5): re-centre
        if (bEdge("stick", buttons[3]?.pressed)) nextCamera(); // thumbstick click: the next camera layout
      }
      const input = { type: "xrinput", ...anchored(app.xrAnchor, pick(pose.transform)), buttons };
      if (perArm) act(app.armDevices[arm].handle(input), arm);
      else act(app.device.handle(input));
    }
    panel.draw(viewer, layer);
  };
  xrSession.requestAnimationFrame(onFrame);
}

// Snap re-centre: the heading the operator faces now becomes the robot's forward, and the video panel
// comes in front of them; refused while the grip (clutch) is held, where it would jump the arm.
function recenterXR(viewerTransform) {
  const first = !app.xrPanel.placement;
  app.recenterWanted = false;
  if (first) return app.xrPanel.place(viewerTransform); // the session's own forward: nothing to turn
  const before = app.xrAnchor;
  app.xrAnchor = recenter(before, viewerTransform.orientation, !!app.device?.command()?.engaged);
  if (app.xrAnchor === before) $("help").textContent = "release the grip to re-centre";
  else app.xrPanel.place(viewerTransform);
}

// A session without a base layer gets no animation frames (WebXR spec), so no poses and no input:
// the headset and the AR phone would sit still. Every XR session gets a WebGL layer first.
async function xrLayer(xrSession) {
  const canvas = document.createElement("canvas");
  const gl = canvas.getContext("webgl2", { xrCompatible: true }) || canvas.getContext("webgl", { xrCompatible: true });
  if (!gl) throw new Error("this browser has no WebGL, which XR needs");
  await gl.makeXRCompatible?.();
  const layer = new XRWebGLLayer(xrSession, gl);
  await xrSession.updateRenderState({ baseLayer: layer });
  return { gl, layer };
}

function pick(t) {
  const { x, y, z } = t.position;
  const o = t.orientation;
  return { position: { x, y, z }, orientation: { x: o.x, y: o.y, z: o.z, w: o.w } };
}

async function enableOrientation() {
  if (typeof DeviceOrientationEvent?.requestPermission === "function") {
    await DeviceOrientationEvent.requestPermission(); // iOS: must come from a tap
  }
  window.addEventListener("deviceorientation", (ev) =>
    app.device?.handle({ type: "orientation", alpha: ev.alpha, beta: ev.beta, gamma: ev.gamma }));
}

function dragPad(el, plane) {
  let last = null;
  el.addEventListener("pointerdown", (ev) => { last = [ev.clientX, ev.clientY]; el.setPointerCapture(ev.pointerId); });
  el.addEventListener("pointermove", (ev) => {
    if (!last || !app.device) return;
    app.device.handle({ type: "drag", dx: ev.clientX - last[0], dy: ev.clientY - last[1], plane });
    last = [ev.clientX, ev.clientY];
  });
  el.addEventListener("pointerup", () => (last = null));
}

// ------------------------------------------------------------------ buttons
$("join-btn").onclick = () => join();
$("ob-refresh").onclick = requestProgress;
$("ob-join-next").onclick = () => {
  const task = $("ob-join-next").dataset.task;
  pickTask(task);
  join(task);
};
$("device").addEventListener("change", requestProgress); // scores are per device
window.addEventListener("focus", () => app.welcome && !app.assigned && requestProgress());
$("survey-form").addEventListener("submit", submitSurvey);
$("study-agree").onclick = () => app.study && send({ type: "consent", study: app.study.study });
$("scale").onchange = () => { // the operator's motion scaling (phone, VR): latched at the next engage
  localStorage.setItem("cobalt-motion-scale", $("scale").value);
  if (app.device?.scaler) app.device.scaler.scale = Number($("scale").value);
  document.activeElement?.blur?.();
};
$("reset-btn").onclick = () => send({ type: "reset" });
$("estop-btn").onclick = () => send({ type: "estop" });
$("discard-btn").onclick = () => send({ type: "discard" }); // abandoned and not saved
$("token-btn").onclick = connectWithToken;
$("token").addEventListener("keydown", (ev) => ev.key === "Enter" && connectWithToken());
$("task").addEventListener("change", fillRegions);
$("success-btn").onclick = () => send({ type: "end", success: true });
$("fail-btn").onclick = () => send({ type: "end", success: false });
$("leave-btn").onclick = () => { // stop sending first: a command after the leave is answered not_joined
  stopDriving(true);
  send({ type: "leave" });
};
$("pair-btn").onclick = () => $("pair-btn").dataset.arm && send({ type: "pair_request", arm: $("pair-btn").dataset.arm });
$("pair-close").onclick = () => ($("pair-panel").hidden = true);
$("hid-btn").onclick = () => connectHid().catch((e) => ($("help").textContent = `3D mouse: ${e}`));
$("xr-btn").onclick = () => startXR().catch((e) => ($("help").textContent = `XR: ${e}`));
$("sm-mode-btn").onclick = () => {
  app.device?.handle({ type: "mode" });
  showMode();
  document.activeElement?.blur?.();
};
$("recenter-btn").onclick = () => (app.recenterWanted = true); // done in the next XR frame (needs the viewer pose)
$("grip-btn").onclick = () => act(app.device?.handle({ type: "gripper" }) || []);
// One tap: the way the phone points now becomes the robot's forward (the orientation path; the tap
// also asks iOS for motion permission if the clutch has not yet).
$("align-btn").onclick = () => {
  startOrientation();
  app.device?.handle({ type: "align" });
};
// Orientation drives the phone unless an XR session gives its pose (Chrome has navigator.xr on every
// platform, so its presence says nothing about whether AR runs: only a started session does).
function startOrientation() {
  if (app.deviceKind !== "phone" || app.orientationOn || app.xrSession) return;
  app.orientationOn = true;
  enableOrientation().catch((e) => ($("help").textContent = `motion: ${e}`));
}
const clutch = (down) => () => {
  app.device?.handle({ type: "clutch", down });
  $("clutch-btn").classList.toggle("held", down);
  if (down) startOrientation();
};
$("clutch-btn").addEventListener("pointerdown", clutch(true));
$("clutch-btn").addEventListener("pointerup", clutch(false));
$("clutch-btn").addEventListener("pointerleave", clutch(false));
dragPad($("pad-xy"), "xy");
dragPad($("pad-z"), "z");

fetch("ice.json").then((r) => (r.ok ? r.json() : [])).then((s) => (app.iceServers = s)).catch(() => {})
  .finally(connect);
