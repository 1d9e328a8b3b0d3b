// The operator's controls: the action runner, which buttons are enabled, the controller
// settings form, the pre-plan / motion buttons, and STOP (button, Space, Esc).
// What it owns: whether the settings form has edits not applied (configDirty). It renders
// from the page's state (js/state.js): each status, telemetry whose slow fields shifted,
// and a target an /api/target answer reported.

import { api, decodeConfig, hasControl, isMonitor } from "./api.js";
import { $, showError, showInfo } from "./page.js";
import { slowFieldsShifted, state, subscribe } from "./state.js";
import { pollSoon } from "./status.js";

let configDirty = false; // the settings form has edits not applied
let onControlBack = () => {}; // initControls: what else re-enables with control

/** Run an operator action; errors go to the message area. Returns the response or undefined. */
export async function act(context, method, path, body, btn) {
  if (!hasControl()) return undefined;
  if (btn) btn.disabled = true;
  try {
    const res = await api(method, path, body);
    pollSoon();
    return res;
  } catch (err) {
    showError(err, context);
    return undefined;
  } finally {
    if (btn) {
      btn.disabled = false;
      refreshControls();
    }
  }
}

export function trialRunning() {
  const t = (state.tel && state.telConnected ? state.tel.trial : null) ?? (state.status ? state.status.trial : null);
  return Boolean(t);
}

export function refreshControls() {
  const st = state.status;
  // fresh telemetry knows first that a stop or fault ended the tracking
  const telState = state.tel && state.telConnected ? state.tel.state : null;
  const halted = ["stopping", "stopped", "fault"].includes(telState);
  const tracking = Boolean(st && st.tracking && st.tracking.active) && !halted;
  const trial = trialRunning();
  const target = st && st.target ? st.target : null;
  const hasTarget = Boolean(target && target.mode && target.mode !== "none");

  const ti = $("tracking-info");
  ti.textContent = tracking ? "Tracking the target — servoing." : trial ? "A trial is running." : hasTarget ? "Target set — ready to track." : "No target set.";
  ti.classList.toggle("ok", tracking);
  if (isMonitor()) return;
  if (!hasControl()) {
    // no lease: STOP only (it stays enabled: any operator may stop)
    const why = "you do not have control: take it in the banner above";
    for (const el of document.querySelectorAll(".op-only button:not(#stop-btn), button.op-only:not(#stop-btn)")) {
      if (el.id === "control-take") continue;
      el.disabled = true;
      el.title = why;
      el.dataset.noLease = "1"; // its tooltip comes back when control does
    }
    for (const el of $("config-form").elements) el.disabled = true;
    for (const el of $("trial-form").elements) el.disabled = true;
    $("config-reason").textContent = "Take control to change the settings.";
    document.body.dataset.controlsOff = "1";
    return;
  }
  if (document.body.dataset.controlsOff === "1") {
    // control (re)gained: what the no-lease branch above turned off comes back
    delete document.body.dataset.controlsOff;
    for (const el of document.querySelectorAll("[data-no-lease]")) {
      el.title = el.dataset.title || "";
      delete el.dataset.noLease;
    }
    for (const el of $("trial-form").elements) el.disabled = false;
    onControlBack();
    $("trial-run").disabled = trialRunning();
    for (const id of ["target-ring", "target-clear", "target-proposed", "trial-cancel"]) {
      $(id).disabled = false;
      $(id).title = "";
    }
  }

  const set = (id, disabled, why) => {
    const b = $(id);
    b.disabled = disabled;
    b.title = disabled && why ? why : b.dataset.title || "";
  };
  // the server sends the actions allowed now and why the others are refused; fresh
  // telemetry of a stop or fault refuses the others before the next status arrives
  const allowed = new Set((st && st.allowed) || []);
  const refused = (st && st.refused) || {};
  const may = (action) => allowed.has(action) && !(halted && action !== "reset");
  for (const [id, action] of [["preplan-start", "preplan_start"], ["preplan-cancel", "preplan_cancel"],
    ["preplan-load", "preplan_load"], ["track-start", "track_start"], ["track-stop", "track_stop"], ["reset-btn", "reset"],
    ["target-ring", "target_set"], ["target-proposed", "target_set"], ["target-clear", "target_clear"]]) {
    set(id, !may(action), refused[action] || "not now");
  }
  // the trial form reads this too (Trials.setRunning): a refusal outlasts a trial's end
  $("trial-run").dataset.refused = may("trial_start") ? "" : refused.trial_start || "not now";
  $("trial-run").disabled = !may("trial_start");
  $("trial-run").title = $("trial-run").dataset.refused;
  set("record-btn", false); // recording never moves the robot: allowed in every state

  // controller settings: refused while tracking or a trial runs
  const reason = may("config_set") ? "" : refused.config_set || "Settings are locked now.";
  $("config-reason").textContent = reason;
  const form = $("config-form");
  for (const el of form.elements) {
    if (el.id === "config-revert") el.disabled = !configDirty;
    else if (el.id === "config-apply") el.disabled = Boolean(reason);
    else el.disabled = Boolean(reason);
  }
  $("config-apply").title = reason || "apply these settings to the controller";
  $("config-revert").title = configDirty ? "discard the edits: back to the settings that run" : "no edits to revert";
  refreshImprovedOpts();
}

// ---------------------------------------------------------------- controller settings

// the settings' checkboxes, named as the ControlSettings fields (all but kalman: improved's)
const SWITCHES = ["kalman", "auto_gain", "exact_jacobian", "stop_rule", "ca_filter", "identify", "predict", "integral", "planner"];
const CONFIG_KEYS = ["controller", "gain", "feedforward_lead_s", ...SWITCHES];

export function fillConfig(cfg) {
  if (!cfg) return;
  const el = $("config-form").elements;
  for (const k of CONFIG_KEYS) {
    if (!(k in cfg) || !el[k]) continue;
    if (el[k].type === "checkbox") el[k].checked = Boolean(cfg[k]);
    else el[k].value = String(cfg[k]);
  }
  refreshImprovedOpts();
}

function readConfig() {
  const el = $("config-form").elements;
  const base = (state.status && state.status.config) || {};
  const cfg = { ...base };
  cfg.controller = el.controller.value;
  cfg.gain = Number(el.gain.value);
  for (const k of SWITCHES) cfg[k] = el[k].checked;
  cfg.feedforward_lead_s = Number(el.feedforward_lead_s.value);
  return cfg;
}

function refreshImprovedOpts() {
  const el = $("config-form").elements;
  const improved = el.controller.value === "improved";
  $("improved-opts").classList.toggle("inactive", !improved);
  $("improved-opts").title = improved ? "" : "These switches only affect the improved controller.";
  // improved with its own gains: k and the lead come from its loop model (the identified
  // loop, or the nominal one with identification off)
  const own = improved && el.auto_gain.checked;
  const st = state.status;
  const loop = st && st.preplan ? st.preplan.loop : null;
  const k = loop && Number.isFinite(loop.gain_k) ? ` (k = ${loop.gain_k.toFixed(2)} now)` : "";
  el.gain.title = own
    ? `set by improved's loop model${k}, from the pre-plan (pre-plan panel): untick "gains and lead from the loop model" to set it here`
    : "";
  el.feedforward_lead_s.title = el.gain.title;
  el.gain.classList.toggle("inactive", own);
  el.feedforward_lead_s.classList.toggle("inactive", own);
  // the loop model sets them: disabled (readConfig still reads their values), and
  // enabled again with the switch off, unless the whole form is locked
  const locked = isMonitor() || !hasControl() || Boolean($("config-reason").textContent);
  el.gain.disabled = own || locked;
  el.feedforward_lead_s.disabled = own || locked;
}

function setDirty(on) {
  configDirty = on;
  $("config-dirty").hidden = !on;
  $("config-revert").disabled = !on;
}

/** A monitor's settings form stays disabled whatever the status says. */
export function applyRoleDisabled() {
  if (!isMonitor()) return;
  for (const el of $("config-form").elements) el.disabled = true;
}

// ---------------------------------------------------------------- STOP

// always enabled for operators, never debounced by a disabled state
async function stop() {
  if (isMonitor()) return;
  const btn = $("stop-btn");
  btn.classList.add("pressed");
  setTimeout(() => btn.classList.remove("pressed"), 400);
  try {
    await api("POST", "/api/stop");
    pollSoon();
  } catch (err) {
    showError(err, "STOP REQUEST FAILED — use the hardware emergency stop");
  }
}

function isTyping(target) {
  if (!target) return false;
  if (target.isContentEditable || target.tagName === "TEXTAREA") return true;
  return target.tagName === "INPUT" && ["text", "search", "email", "password", "url", "tel"].includes(target.type);
}

/** The Record button and its line: the MCAP recorder's state from GET /api/status, and
 * the data directory's free space and growth (status.storage). */
export function setRecording(rec, storage = null) {
  const btn = $("record-btn");
  const info = $("record-info");
  if (!rec || !rec.enabled) {
    btn.hidden = true;
    info.textContent = rec ? "recording off (record_trials)" : "";
    return;
  }
  btn.hidden = false;
  btn.setAttribute("aria-pressed", String(Boolean(rec.free)));
  btn.textContent = rec.free ? "■ Stop recording" : "● Record";
  const parts = [];
  if (rec.recording) parts.push(`recording ${rec.recording}`);
  // the rate of what is being written: only while a recording runs
  if (rec.recording && Number.isFinite(rec.mb_per_min)) parts.push(`${rec.mb_per_min.toFixed(1)} MB/min`);
  if (rec.dropped) parts.push(`${rec.dropped} cycles dropped`);
  if (storage && Number.isFinite(storage.free_mb)) {
    let disk = `${storage.free_mb.toFixed(0)} MB free`;
    if (Number.isFinite(storage.growth_mb_per_min) && storage.growth_mb_per_min > 0)
      disk += `, data +${storage.growth_mb_per_min.toFixed(1)} MB/min`;
    if (Number.isFinite(storage.minutes_to_recordings_cap))
      disk += `, the recordings' cap in ${Math.round(storage.minutes_to_recordings_cap)} min`;
    parts.push(disk);
  }
  info.textContent = parts.join(" · ") || "trials are recorded (MCAP)";
}

/** A new status: the settings (unless edited), the recorder, and every control. */
function onStatus(st) {
  if (!configDirty && st.config) fillConfig(st.config);
  setRecording(st.recording, st.storage);
  refreshControls();
  applyRoleDisabled();
}

/** ``onControlBack()``: called when control comes back, after the trial form's fields
 * are enabled again (the trials runner disables those of the other protocols). */
export function initControls({ onControlBack: back } = {}) {
  if (back) onControlBack = back;
  subscribe("status", onStatus);
  subscribe("target", refreshControls);
  // fresh telemetry of a stop, a fault or a trial's end changes what is allowed now
  subscribe("telemetry", (tel, prev) => {
    if (slowFieldsShifted(tel, prev)) refreshControls();
  });
  $("record-btn").addEventListener("click", async () => {
    const on = $("record-btn").getAttribute("aria-pressed") !== "true";
    const res = await act("Could not change the recording", "POST", "/api/recording", { on }, $("record-btn"));
    if (res) setRecording(res);
  });
  $("config-form").addEventListener("input", () => {
    setDirty(true);
    refreshImprovedOpts();
  });
  $("config-form").addEventListener("change", () => {
    setDirty(true);
    refreshImprovedOpts();
  });
  $("config-revert").addEventListener("click", () => {
    setDirty(false);
    if (state.status) fillConfig(state.status.config);
  });
  $("config-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const form = $("config-form");
    if (!form.reportValidity()) return;
    const res = await act("Could not apply the controller settings", "PUT", "/api/config", readConfig(), $("config-apply"));
    if (res !== undefined) {
      setDirty(false);
      const cfg = decodeConfig(res);
      if (cfg) fillConfig(cfg);
      showInfo("Controller settings applied.");
    }
  });

  $("preplan-start").addEventListener("click", () => act("Could not start the pre-plan", "POST", "/api/preplan", {}, $("preplan-start")));
  $("preplan-cancel").addEventListener("click", () => act("Could not cancel the pre-plan", "POST", "/api/preplan/cancel", undefined, $("preplan-cancel")));
  $("preplan-load").addEventListener("click", async () => {
    const res = await act("Could not load a saved pre-plan", "POST", "/api/preplan/load", {}, $("preplan-load"));
    if (res !== undefined) showInfo("Saved pre-plan loaded.");
  });
  $("track-start").addEventListener("click", () => act("Could not start tracking", "POST", "/api/tracking/start", undefined, $("track-start")));
  $("track-stop").addEventListener("click", () => act("Could not stop tracking", "POST", "/api/tracking/stop", undefined, $("track-stop")));
  $("reset-btn").addEventListener("click", () => act("Could not reset", "POST", "/api/reset", undefined, $("reset-btn")));

  $("stop-btn").addEventListener("click", stop);
  window.addEventListener(
    "keydown",
    (ev) => {
      if (isMonitor()) return;
      if (ev.key === "Escape" || ev.key === "Esc" || ((ev.code === "Space" || ev.key === " ") && !isTyping(ev.target))) {
        ev.preventDefault(); // a focused button must not also be activated by Space
        if (!ev.repeat) stop();
      }
    },
    true,
  );
  window.addEventListener(
    "keyup",
    (ev) => {
      if (!isMonitor() && (ev.code === "Space" || ev.key === " ") && !isTyping(ev.target)) ev.preventDefault();
    },
    true,
  );
}
