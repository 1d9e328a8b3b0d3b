// The operator's controls: the action runner, which buttons are enabled, the controller
// settings form (built from the registered controllers), the pre-plan / motion buttons,
// and STOP (button, Space, Esc).
// What it owns: whether the settings form has edits not applied (configDirty). It renders
// from the page's state (js/state.js): each status, telemetry whose slow fields shifted,
// a target an /api/target answer reported, and the registered controllers.

import { api, decodeConfig, hasControl, isMonitor } from "./api.js";
import { $, showError, showInfo } from "./page.js";
import { controllerInfo, slowFieldsShifted, state, subscribe } from "./state.js";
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

  // controller settings: refused while tracking or a trial runs, and offered once the
  // registered controllers are known
  const reason = !state.controllers.length
    ? "Loading the controllers…"
    : may("config_set")
      ? ""
      : refused.config_set || "Settings are locked now.";
  $("config-reason").textContent = reason;
  const form = $("config-form");
  for (const el of form.elements) {
    if (el.id === "config-revert") el.disabled = !configDirty;
    else if (el.id === "config-apply") el.disabled = Boolean(reason);
    else el.disabled = Boolean(reason);
  }
  $("config-apply").title = reason || "apply these settings to the controller";
  $("config-revert").title = configDirty ? "discard the edits: back to the settings that run" : "no edits to revert";
  refreshControllerOpts();
}

// ---------------------------------------------------------------- controller settings
//
// The form offers what the registry of controllers declares (GET /api/controllers, in
// the state once it arrived): one select option per controller, and one input per key of
// their options and switches, named as the key (its field in PUT /api/config). Only the
// selected controller's keys show; the others stay in the form, hidden, and are sent as
// filled from the status, so PUT /api/config gets every key as before.

/** The fields every configurable controller has (ControlConfigBase), in the page. */
const BASE_KEYS = ["controller", "gain", "kalman"];
/** The settings any controller's auto_gain option makes unused while on (its
 * `replaces`: the loop model's k and lead), each once: all of them are re-enabled when
 * another controller is chosen. */
function ownGainKeys(controllers) {
  const keys = new Set();
  for (const c of controllers)
    for (const o of c.options) if (o.key === "auto_gain" && Array.isArray(o.replaces)) o.replaces.forEach((k) => keys.add(k));
  return [...keys];
}

/** The unit a key's suffix names (feedforward_lead_s: s), shown beside its number field. */
const UNITS = { _s: "s", _ms: "ms", _mm: "mm", _mm_s: "mm/s", _px: "px", _rad: "rad", _rad_s: "rad/s", _hz: "Hz" };

/** Every key of the controllers' options and switches, once each: key → {entry, kind,
 * owners (the controllers that have it)}, in the registry's order. */
function controllerKeys(controllers) {
  const keys = new Map();
  for (const c of controllers) {
    for (const [kind, list] of [["option", c.options], ["switch", c.switches]]) {
      for (const entry of list) {
        if (BASE_KEYS.includes(entry.key)) continue;
        if (!keys.has(entry.key)) keys.set(entry.key, { entry, kind, owners: [] });
        keys.get(entry.key).owners.push(c.name);
      }
    }
  }
  return keys;
}

/** What a key's label says: its description without the "<controller>: " prefix. */
function labelText(entry, owners) {
  const text = String(entry.description || entry.key);
  for (const name of owners) if (text.startsWith(`${name}: `)) return text.slice(name.length + 2);
  return text;
}

/** A number field's step: the coarsest power of ten its default and minimum are
 * multiples of, and at most a fiftieth of its range (0…0.5, 0.07: 0.01). */
function numberStep(entry) {
  const decimals = (x) => (Number.isFinite(x) ? (String(x).split(".")[1] || "").length : 0);
  let d = Math.max(decimals(entry.default), decimals(entry.minimum));
  if (Number.isFinite(entry.minimum) && Number.isFinite(entry.maximum) && entry.maximum > entry.minimum)
    d = Math.max(d, -Math.floor(Math.log10((entry.maximum - entry.minimum) / 50) + 1e-9));
  return d > 0 ? (10 ** -d).toFixed(d) : "1";
}

/** One labelled input for a key: a checkbox for a switch or a boolean option, a number
 * field for a numeric option (the look index.html gave them). */
function keyInput(key, { entry, owners }) {
  const label = document.createElement("label");
  label.dataset.controllers = owners.join(" ");
  const input = document.createElement("input");
  input.name = key;
  const text = document.createElement("span");
  text.textContent = labelText(entry, owners);
  if (typeof entry.default === "boolean") {
    label.className = "check";
    input.type = "checkbox";
    input.checked = entry.default;
    label.append(input, " ", text);
  } else {
    label.className = "field";
    input.type = "number";
    input.required = true;
    if (Number.isFinite(entry.minimum)) input.min = String(entry.minimum);
    if (Number.isFinite(entry.maximum)) input.max = String(entry.maximum);
    input.step = numberStep(entry);
    if (Number.isFinite(entry.default)) input.value = String(entry.default);
    const suffix = Object.keys(UNITS)
      .filter((sfx) => key.endsWith(sfx))
      .sort((a, b) => b.length - a.length)[0];
    if (suffix) {
      const unit = document.createElement("span");
      unit.className = "unit";
      unit.textContent = UNITS[suffix];
      text.append(" ", unit);
    }
    label.append(text, input);
  }
  return label;
}

/** The registered controllers arrived: the select's options and every key's input (the
 * checkboxes first, then the number fields), filled from the last status. */
function renderControllers(controllers) {
  const select = $("config-form").elements.controller;
  const was = select.value;
  select.replaceChildren(
    ...controllers.map((c) => {
      const opt = document.createElement("option");
      opt.value = c.name;
      opt.textContent = c.name;
      opt.title = c.summary;
      return opt;
    }),
  );
  const keys = [...controllerKeys(controllers)];
  const checks = keys.filter(([, k]) => typeof k.entry.default === "boolean");
  const numbers = keys.filter(([, k]) => typeof k.entry.default !== "boolean");
  const box = $("controller-opts");
  box.replaceChildren(box.querySelector("legend"), ...[...checks, ...numbers].map(([key, k]) => keyInput(key, k)));
  const cfg = state.status && state.status.config;
  if (cfg && !configDirty) fillConfig(cfg);
  else if (was && controllerInfo(was)) select.value = was;
  refreshControls();
  applyRoleDisabled();
}

/** The keys the form sends: the base fields and every controller's keys it shows. */
function configKeys() {
  return [...BASE_KEYS, ...[...$("controller-opts").querySelectorAll("input[name]")].map((e) => e.name)];
}

export function fillConfig(cfg) {
  if (!cfg) return;
  const el = $("config-form").elements;
  for (const k of configKeys()) {
    if (!(k in cfg) || !el[k]) continue;
    if (el[k].type === "checkbox") el[k].checked = Boolean(cfg[k]);
    else el[k].value = String(cfg[k]);
  }
  refreshControllerOpts();
}

function readConfig() {
  const el = $("config-form").elements;
  const base = (state.status && state.status.config) || {};
  const cfg = { ...base };
  for (const k of configKeys()) {
    if (!el[k]) continue;
    if (el[k].type === "checkbox") cfg[k] = el[k].checked;
    else if (el[k].type === "number") cfg[k] = Number(el[k].value);
    else cfg[k] = el[k].value;
  }
  return cfg;
}

/** Show the selected controller's keys (and its legend), hide the others'; grey what it
 * does not use: the gain and Kalman of one that has none, k and the lead while its own
 * gains (auto_gain) replace them. */
function refreshControllerOpts() {
  const el = $("config-form").elements;
  const name = el.controller.value;
  const info = controllerInfo(name);
  const box = $("controller-opts");
  let shown = 0;
  for (const label of box.querySelectorAll("label[data-controllers]")) {
    const on = label.dataset.controllers.split(" ").includes(name);
    label.hidden = !on;
    if (on) shown += 1;
  }
  box.hidden = shown === 0;
  box.querySelector("legend").textContent = `${name} options`;
  el.controller.title = info ? info.summary : "";
  const unused = Boolean(info) && !info.configurable;
  for (const k of ["gain", "kalman"]) {
    el[k].classList.toggle("inactive", unused);
    el[k].closest("label").title = unused ? `${name} has no gain or Kalman feed-forward: these settings do not affect it` : "";
  }
  // a controller with its own gains: k and the lead come from its loop model (the
  // identified loop, or the nominal one with identification off)
  const own = Boolean(info && info.derives_gains && el.auto_gain && el.auto_gain.checked);
  const st = state.status;
  const loop = st && st.preplan ? st.preplan.loop : null;
  const k = loop && Number.isFinite(loop.gain_k) ? ` (k = ${loop.gain_k.toFixed(2)} now)` : "";
  const autoLabel = own ? el.auto_gain.closest("label").querySelector("span").textContent.split(" (")[0] : "";
  const title = own ? `set by ${name}'s loop model${k}, from the pre-plan (pre-plan panel): untick "${autoLabel}" to set it here` : "";
  // the loop model sets them: disabled (readConfig still reads their values), and
  // enabled again with the switch off, unless the whole form is locked
  const locked = isMonitor() || !hasControl() || Boolean($("config-reason").textContent);
  for (const key of ownGainKeys(state.controllers)) {
    const input = el[key];
    if (!input) continue;
    input.title = title;
    input.classList.toggle("inactive", own || (unused && BASE_KEYS.includes(key)));
    input.disabled = own || locked;
  }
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
  subscribe("controllers", renderControllers);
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
    refreshControllerOpts();
  });
  $("config-form").addEventListener("change", () => {
    setDirty(true);
    refreshControllerOpts();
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
