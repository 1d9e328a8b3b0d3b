// The server's state on the page, rendered from js/state.js: the state badge and latch
// banner, the pre-plan progress and info, the target filter, the 3D view's frame, the
// storage and connection banners, the intercept plan, the camera panels built from
// status.rig.cameras (with their sockets), the live plots and the replay bar.
// What it owns: the camera panels (each with its stream), the live plots, the replay bar, the 3D
// view's URL shown. It writes the page's state only through js/state.js's setters.

import { isMonitor } from "./api.js";
import { CameraView, createCameraPanel } from "./camera.js";
import { $, clock, num, showError } from "./page.js";
import { LivePlots } from "./plots.js";
import { ReplayBar } from "./replay.js";
import { setCamConnected, setCams, state, subscribe } from "./state.js";
import { onCameraClick } from "./target.js";

const STATE_LABEL = {
  idle: "IDLE",
  preplan: "PRE-PLAN",
  approaching: "APPROACHING",
  holding: "HOLDING",
  tracking: "TRACKING",
  lost: "TARGET LOST",
  fault: "FAULT",
  stopping: "STOPPING",
  stopped: "STOPPED",
  jogging: "JOGGING",
  homing: "HOMING",
};

// ---------------------------------------------------------------- state badge

/** The latch banner's sentence for the server's structured stop reason. */
function describeStop(reason) {
  if (reason && reason.kind === "lease_expired")
    return `STOPPED — the control lease of ${reason.holder} expired at ${clock(reason.at)} (no heartbeat for ${reason.timeout_s} s), so the robot was halted. The stop is latched.`;
  if (reason && reason.kind === "lease_released")
    return `STOPPED — the control lease of ${reason.holder} was given up at ${clock(reason.at)} while the robot moved (its page closed), so the robot was halted. The stop is latched.`;
  if (reason && reason.kind === "operator")
    return `STOPPED by ${reason.holder ? `the operator (${reason.holder})` : "an operator"} at ${clock(reason.at)} — the stop is latched.`;
  return "STOPPED — the stop is latched.";
}

/** The state badge, the monitor's state line and the latch banner. */
function setState(robotState, message, stopped, fault, stopReason = null) {
  const el = $("state");
  const s = robotState || "unknown";
  el.dataset.state = s;
  el.className = `state-badge state-${s}`;
  el.textContent = STATE_LABEL[s] || s.toUpperCase();
  $("state-message").textContent = message || "";
  $("state-message").title = message || "";
  const mon = $("monitor-state");
  mon.className = `monitor-state monitor-only state-${s}`;
  mon.textContent = STATE_LABEL[s] || s.toUpperCase();

  const latch = $("latch-banner");
  if (fault) {
    latch.textContent = `FAULT: ${fault}${isMonitor() ? "" : " — fix the cause, then press Reset."}`;
    latch.hidden = false;
  } else if (stopped) {
    latch.textContent = `${describeStop(stopReason)}${isMonitor() ? "" : " Press Reset to clear it (Reset does not move the robot)."}`;
    latch.dataset.kind = stopReason ? stopReason.kind : "";
    latch.hidden = false;
  } else {
    latch.hidden = true;
  }
  $("reset-btn").classList.toggle("attention", Boolean(stopped || fault));
}

function setEMax(cameras) {
  const el = $("e-max");
  let max = null;
  if (Array.isArray(cameras)) {
    for (const c of cameras) {
      const e = c ? num(c.e_norm) : null;
      if (e !== null && (max === null || e > max)) max = e;
    }
  }
  el.dataset.value = max === null ? "" : String(max);
  el.textContent = max === null ? "—" : `${max < 10 ? max.toFixed(2) : max.toFixed(1)} px`;
  el.classList.toggle("good", max !== null && max <= 1);
}

// ---------------------------------------------------------------- pre-plan

function setPreplanProgress(pp) {
  if (!pp) return;
  const total = num(pp.total) ?? 0;
  const index = num(pp.index) ?? 0;
  let p = num(pp.progress);
  if (p === null) p = total ? index / total : 0;
  const st = state.status;
  const loaded = Boolean(st && st.preplan && st.preplan.loaded);
  if (!pp.running && !total) p = loaded ? 1 : p; // telemetry resets index/total after a run
  p = Math.max(0, Math.min(1, p));
  const bar = $("preplan-progress");
  bar.style.width = `${(p * 100).toFixed(1)}%`;
  bar.dataset.progress = p.toFixed(4);
  bar.classList.toggle("running", Boolean(pp.running));
  let text = "—";
  if (pp.running && pp.fitting) text = `${index} / ${total} — fitting`;
  else if (pp.running) text = total ? `${index} / ${total} — running` : "starting…";
  else if (total) text = `${index} / ${total}`;
  else if (loaded) text = "loaded";
  else if (p >= 1) text = "complete";
  $("preplan-progress-text").textContent = text;
}

function refreshPreplanInfo(pp) {
  const info = $("preplan-info");
  if (!pp) {
    info.textContent = "—";
    return;
  }
  if (pp.running && pp.fitting) info.textContent = "Fitting the samples: view parameters and the loop… the robot rests.";
  else if (pp.running) info.textContent = "Sampling the workspace grid… the robot moves.";
  else if (pp.loaded) {
    const bits = [`${pp.n_samples ?? "?"} samples loaded`];
    if (num(pp.skipped)) bits.push(`${pp.skipped} skipped`);
    if (pp.name) bits.push(pp.name);
    else if (pp.created) bits.push(String(pp.created));
    const loop = pp.loop;
    if (loop && loop.identified && loop.joints.length) {
      const j = loop.joints;
      const f = (xs, d = 0) => xs.map((x) => x.toFixed(d)).join("/");
      // a limit the steps did not reach is only a lower bound
      const atLeast = (key) => (j.every((x) => x[key]) ? "" : "≥ ");
      bits.push(
        `loop: delay ${f(j.map((x) => x.delay_ms))} ms, τ ${f(j.map((x) => x.tau_ms))} ms, ` +
          `${atLeast("speed_limited")}${f(j.map((x) => x.max_speed_rad_s), 2)} rad/s, ` +
          `${atLeast("accel_limited")}${f(j.map((x) => x.max_accel_rad_s2))} rad/s², ` +
          `camera latency ${loop.camera_latency_ms.toFixed(1)} ± ${loop.camera_latency_sigma_ms.toFixed(1)} ms`,
      );
    } else if (loop) bits.push(`loop not identified (${loop.note || "no identification steps"})`);
    if (loop && loop.gain_k !== null) {
      // the controller may model the nominal loop instead (the paper's, or identification off)
      const which = loop.controller_loop === "nominal" ? " (the controller assumes the nominal loop)" : "";
      bits.push(`gains k = ${loop.gain_k.toFixed(2)}, kᵢ = ${loop.gain_k_i.toFixed(2)}${which}`);
    }
    // the planner's limits: an acceleration limit the steps did not reach is the drives'
    // rated one (docs/loop-identification.md §4)
    if (loop && num(loop.planner_max_speed_rad_s) && num(loop.planner_max_accel_rad_s2))
      bits.push(
        `planner limits ${loop.planner_max_speed_rad_s.toFixed(2)} rad/s, ` +
          `${loop.planner_max_accel_rad_s2.toFixed(0)} rad/s²`,
      );
    info.textContent = bits.join(" · ");
  } else info.textContent = "No pre-plan loaded — Start one or Load a saved one (needed before tracking and trials).";
  info.classList.toggle("warn", !pp.loaded && !pp.running);
}

/** A small positive figure that spans decades, to 2 significant digits ("—" if none). */
export function small(v) {
  if (num(v) === null) return "—";
  if (v === 0) return "0";
  return v >= 100 ? v.toFixed(0) : v.toPrecision(2);
}

const SUPERSCRIPT = { "-": "⁻", 0: "⁰", 1: "¹", 2: "²", 3: "³", 4: "⁴", 5: "⁵", 6: "⁶", 7: "⁷", 8: "⁸", 9: "⁹" };

/** A figure in scientific notation where it needs one: 2.5 × 10⁴. */
export function sci(v) {
  if (num(v) === null) return "—";
  if (v === 0 || (Math.abs(v) >= 0.01 && Math.abs(v) < 1e4)) return v.toPrecision(3);
  const [m, e] = v.toExponential(1).split("e");
  return `${m} × 10${String(Number(e)).replace(/./g, (c) => SUPERSCRIPT[c] ?? c)}`;
}

const esc = (x) =>
  String(x ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);

/** The markers' noise the pre-plan identified, per camera (status.preplan.noise). */
function refreshNoise(pp) {
  const el = $("preplan-noise");
  const noise = pp && pp.loaded && !pp.running ? pp.noise : null;
  el.hidden = !noise;
  if (!noise) return;
  let html;
  if (!noise.identified) {
    html = `<div class="noise-head">marker noise not identified <span title="${esc(noise.note)}">(${esc(noise.note || "no held frames")})</span> — the target filter uses the configured noise</div>`;
  } else {
    const beta = (m) => (num(m.size_exponent) === null ? "—" : m.size_exponent.toFixed(2).replace("-", "−"));
    const row = (label, m) =>
      m
        ? `<tr><td>${label}</td><td>${small(m.sigma_px)}</td><td>${num(m.area_px) === null ? "—" : m.area_px.toFixed(0)}</td><td title="σ ∝ area^β over the held poses${num(m.size_exponent) === null ? ": too few poses or sizes to fit it" : ""}">${beta(m)}</td><td>${esc(m.poses)}</td></tr>`
        : `<tr><td>${label}</td><td class="na" colspan="4">not in view during the holds</td></tr>`;
    const rows = noise.cameras.map(
      (c) =>
        row(`<span title="${esc(c.id)}">cam ${esc(c.camera)}</span> disc`, c.disc) +
        row(`<span title="${esc(c.id)}">cam ${esc(c.camera)}</span> ring`, c.ring),
    );
    html =
      `<div class="noise-head">marker noise, identified from ${esc(noise.frames)} frames held still per pose (σ per image axis)</div>` +
      `<table><thead><tr><th>marker</th><th>σ px</th><th>area px²</th><th title="σ ∝ area^β">size β</th><th>poses</th></tr></thead>` +
      `<tbody>${rows.join("")}</tbody></table>`;
  }
  if (el.dataset.html !== html) {
    el.innerHTML = html;
    el.dataset.html = html;
  }
}

/** The CSM controller's target filter (status.target_filter): where its measurement
 * noise comes from, and its process noise (now, while tracking). */
function refreshFilter(tf) {
  const el = $("filter-info");
  el.hidden = !tf;
  if (!tf) return;
  const sig = Array.isArray(tf.measurement_noise_px) ? tf.measurement_noise_px : [];
  const perCam = [];
  for (let c = 0; 2 * c + 1 < sig.length; c++) {
    const [u, v] = [sig[2 * c], sig[2 * c + 1]];
    perCam.push(Math.abs(u - v) < 1e-12 ? small(u) : `${small(u)}/${small(v)}`);
  }
  const same = perCam.every((x) => x === perCam[0]);
  const sigma = same && perCam.length ? `σ ${perCam[0]} px` : `σ ${perCam.join(" / ")} px per camera`;
  const source =
    tf.noise_source === "identified"
      ? `identified (the ring's, ${sigma})`
      : `configured (${sigma}${tf.noise_note ? `: ${tf.noise_note}` : ""})`;
  const unit = tf.process_noise_unit || "";
  // the filter runs whenever the controller steps (tracking or not): its value now
  const ratio = num(tf.process_noise_configured) ? tf.process_noise / tf.process_noise_configured : null;
  const how = tf.adapt
    ? ` (× ${ratio === null ? "?" : sci(ratio)} of the configured ${sci(tf.process_noise_configured)}, moved by the consistency test of its innovations)`
    : " (fixed)";
  const process = `process noise now ${sci(tf.process_noise)} ${unit}${how}`;
  el.textContent = `Target filter (${tf.model}${tf.tracking ? ", tracking" : ""}): measurement noise ${source} · ${process}`;
  el.dataset.source = tf.noise_source;
}

// ---------------------------------------------------------------- viser

let viserUrl; // the URL the frame shows (undefined: none set yet)

function setViser(viser) {
  let url = viser && viser.url ? String(viser.url) : null;
  if (url) {
    // a loopback URL means "on the server": viewers on another machine use the page's host
    try {
      const u = new URL(url, location.href);
      const loop = ["127.0.0.1", "localhost", "0.0.0.0", "[::1]"];
      if (loop.includes(u.hostname) && !loop.includes(location.hostname)) u.hostname = location.hostname;
      url = u.toString();
    } catch {
      /* keep as is */
    }
  }
  if (url === viserUrl) return;
  viserUrl = url;
  const frame = $("viser-frame");
  const open = $("viser-open");
  $("viser-note").hidden = Boolean(url);
  document.querySelector(".lower").classList.toggle("no-viser", !url);
  frame.hidden = !url;
  open.hidden = !url;
  if (url) {
    frame.src = url;
    open.href = url;
  } else {
    frame.removeAttribute("src");
  }
}

// ---------------------------------------------------------------- storage banner

const fmtMB = (x) => (x < 10 ? x.toFixed(1) : x.toFixed(0));

/** The disk and the recorder in one banner: warn below the warning threshold, alert
 * below the refusal one or when a write failed (status.storage, status.recording). */
export function setStorage(storage, rec, lastTrial) {
  const el = $("storage-banner");
  const lines = [];
  let danger = false;
  if (storage) {
    const free = num(storage.free_mb);
    const growth = num(storage.growth_mb_per_min);
    const left = num(storage.minutes_to_refusal);
    const rate = growth !== null && growth > 0 ? ` The data directory grows ${growth.toFixed(1)} MB/min` : "";
    const eta = rate && left !== null ? `: the refusal threshold in about ${Math.round(left)} min.` : rate ? "." : "";
    if (storage.level === "refuse") {
      danger = true;
      lines.push(
        `DISK FULL — ${fmtMB(free ?? 0)} MB free, below the refusal threshold of ${storage.refuse_free_mb} MB: no trial starts, a running one ends (failed) and recording stops. Free space in the data directory.`,
      );
    } else if (storage.level === "warning") {
      lines.push(`Disk space low — ${fmtMB(free ?? 0)} MB free (warning below ${storage.warn_free_mb} MB; trials are refused below ${storage.refuse_free_mb} MB).${rate}${eta}`);
    }
    if (storage.store_error) {
      danger = true;
      lines.push(`Trial storage failed: ${storage.store_error}. A trial that cannot be stored ends, marked failed.`);
    }
    const storageTrouble = storage.level === "refuse" || num(storage.store_failed_writes);
    if (lastTrial && lastTrial.status === "failed" && storageTrouble && lastTrial.message) {
      danger = true;
      lines.push(`Trial #${lastTrial.id} ended, failed: ${lastTrial.message}`);
    }
  }
  if (rec && rec.enabled && rec.error) lines.push(`Recording: ${rec.error} (the trials are still stored).`);
  el.hidden = !lines.length;
  el.textContent = lines.join(" ");
  el.classList.toggle("banner-danger", danger);
  el.classList.toggle("banner-warn", !danger);
  el.setAttribute("role", danger ? "alert" : "status");
}

// ---------------------------------------------------------------- connection banner

function refreshBanner() {
  const banner = $("conn-banner");
  const down = [];
  if (state.statusOk === false) down.push("server");
  if (!state.telConnected) down.push("telemetry");
  state.camConnected.forEach((on, i) => {
    if (!on) down.push(`camera ${i}`);
  });
  const started = performance.now() > 2500; // don't flash during the first connect
  banner.hidden = !(down.length && started);
  // the state shown is only the last known one while telemetry and status are both down
  const stale = !state.telConnected && state.statusOk === false;
  $("state").classList.toggle("stale", stale);
  $("state").title = stale ? "last known state — disconnected" : "";
  banner.textContent =
    state.statusOk === false ? "Disconnected from the server — reconnecting…" : `Disconnected (${down.join(", ")}) — reconnecting…`;
}

// ---------------------------------------------------------------- the command's steps

/** The Motion panel's line on the sent command's steps over the plots' window (from
 * LivePlots: {median, max, clip, clipped, n}; null without any). */
function setSteps(sum) {
  const el = $("dq-info");
  el.hidden = !sum;
  if (!sum) return;
  const clip = num(sum.clip) === null ? "" : ` · limit ${small(sum.clip)} rad/s a cycle (a_max · T)`;
  const text =
    `Command step |Δq̇| over ${Math.round(sum.windowS)} s: median ${small(sum.median)}, max ${small(sum.max)} rad/s${clip}` +
    ` · ${sum.clipped} cycle${sum.clipped === 1 ? "" : "s"} clipped`;
  if (el.textContent !== text) el.textContent = text;
  el.classList.toggle("chatter", sum.clipped > 0);
  el.dataset.clipped = String(sum.clipped);
}

// ---------------------------------------------------------------- cameras

let plots = null; // the live plots, built with the camera panels

/** The camera panels, their sockets and the live plots, once, for the rig's cameras. */
function ensureCameras(rigCameras) {
  if (state.cams.length || !Array.isArray(rigCameras) || !rigCameras.length) return;
  const container = $("cameras");
  container.style.setProperty("--n-cams", String(rigCameras.length <= 3 ? rigCameras.length : Math.ceil(rigCameras.length / 2)));
  const cams = rigCameras.map((info, i) => {
    createCameraPanel(container, i, info);
    // each view has its own stream (js/camera.js: drawn in a worker)
    return new CameraView(i, { onClick: onCameraClick, onStatus: (on) => setCamConnected(i, on) });
  });
  plots = new LivePlots({ windowS: 20, nCameras: cams.length, onSteps: setSteps });
  // the role's look (js/lease.js) covers the new panels
  setCams(cams);
}

/** A new status: what of it the panels show. */
function onStatus(st) {
  if (st.rig) {
    $("rig-id").textContent = `${st.rig.kind ?? ""} ${st.rig.id ?? ""}`.trim() || "—";
    ensureCameras(st.rig.cameras);
  }
  if (st.replay && plots) replay.activate(st.replay);
  // when telemetry is down the status poll carries the state
  if (state.statusCarriesState) {
    setState(st.state, st.message, st.stopped, st.fault, st.stop_reason);
    if (st.preplan) setPreplanProgress(st.preplan);
  }
  refreshPreplanInfo(st.preplan);
  refreshNoise(st.preplan);
  refreshFilter(st.target_filter);
  setViser(st.viser);
  setStorage(st.storage, st.recording, st.last_trial);
}

// ---------------------------------------------------------------- replay mode

// at a seek, the plots show the recording's last window before the cursor
let refilling = 0;
async function refillPlots(index) {
  refilling += 1;
  try {
    const rows = await replay.history(index);
    if (!plots) return;
    plots.reset();
    for (const tel of rows) plots.push(tel);
  } catch (err) {
    console.warn("replay history", err);
  } finally {
    refilling -= 1;
  }
}

const replay = new ReplayBar({
  onSeek: refillPlots,
  onError: showError,
  // the plots span the whole recording when it is shorter than their live window
  onActivate: (st) => {
    if (plots) plots.windowS = Math.min(plots.windowS, Math.max(1, st.duration_s));
  },
});

// ---------------------------------------------------------------- telemetry

/** The intercept plan of the newest cycle: when and where it meets the target (the
 * cameras draw the meeting point), and whether its landing is commanding. */
function setPlan(plan) {
  const el = $("plan-info");
  const p = plan && Array.isArray(plan.meeting_mm) ? plan : null;
  el.hidden = !p;
  if (!p) return;
  const at = p.meeting_mm.map((x) => x.toFixed(0)).join(", ");
  const how = p.landing ? "landing" : "minimum-time approach";
  const share = `${Math.round(100 * p.weight)} % of the command`;
  const text = `Intercept: meets the target in ${p.eta_s.toFixed(2)} s at (${at}) mm · ${how}, ${share}`;
  if (el.textContent !== text) el.textContent = text;
}

function onTelemetry(tel) {
  setState(tel.state, tel.message, tel.stopped, tel.fault, tel.stop_reason);
  setEMax(tel.cameras);
  setPlan(tel.plan);
  const camsTel = Array.isArray(tel.cameras) ? tel.cameras : [];
  state.cams.forEach((cam, i) => cam.setTelemetry(camsTel[i]));
  if (tel.preplan) setPreplanProgress(tel.preplan);
  if (tel.replay) {
    replay.update(tel.replay);
    if (replay.dragging || refilling) return; // the seek's history refills the plots
  }
  if (plots) plots.push(tel);
}

function onConnection(link, on) {
  if (link === "telemetry" && !on) {
    setEMax(null);
    setPlan(null);
    for (const cam of state.cams) cam.setTelemetry(null);
  }
  refreshBanner();
}

/** Subscribe the panels to the page's state and start the connection banner's clock. */
export function initPanels() {
  subscribe("status", onStatus);
  subscribe("telemetry", onTelemetry);
  subscribe("connection", onConnection);
  // a monitor's sockets reconnect as a monitor's
  subscribe("role", () => {
    for (const cam of state.cams) cam.restart();
  });
  setInterval(refreshBanner, 1000);
}

/** The state badge before the first status or telemetry. */
export function showConnecting() {
  setState(null, "connecting…", false, null);
  $("state").textContent = "CONNECTING";
}
