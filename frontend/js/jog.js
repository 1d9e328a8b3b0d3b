// The jog panel: hold a button to jog a joint or the end-effector along x / y / z, the
// drives' switch, homing, and the joints' angles against their soft limits.
// What it owns: the jog being held on this page (its button and its refresh timer).
//
// A held button sends POST /api/jog every JOG_REFRESH_MS; the server ends a jog that is
// not refreshed within its refresh_s (0.25 s), so a page that dies stops the robot. The
// page ends the jog itself (POST /api/jog/stop) on pointerup, pointerleave and
// pointercancel, when the window loses focus (blur) or the page is hidden
// (visibilitychange), and when control is lost. Every jog goes through the server's
// supervisor; the buttons are rendered from the status's allowed/refused actions.

import { api, decodeJog, hasControl, isMonitor } from "./api.js";
import { $, num, showError } from "./page.js";
import { state, subscribe } from "./state.js";
import { pollSoon } from "./status.js";

export const JOG_REFRESH_MS = 100;

/** @type {{axis: string, direction: number, btn: HTMLElement, timer: number} | null} */
let held = null;

const jogButtons = () => document.querySelectorAll(".jog-btn");

/** The speed the slider asks for, in the axis's unit (rad/s or mm/s). */
function speedFor(axis) {
  const jog = decodeJog(state.status);
  const frac = Number($("jog-speed").value) / 100;
  if (!jog) return undefined;
  return axis.startsWith("joint") ? frac * jog.max_joint_speed_rad_s : frac * jog.max_speed_mm_s;
}

async function send(h) {
  const speed = speedFor(h.axis);
  try {
    await api("POST", "/api/jog", { axis: h.axis, direction: h.direction, ...(speed ? { speed: Math.round(speed * 1000) / 1000 } : {}) });
    if (held !== h) release(h, true); // released while this refresh was on its way
  } catch (err) {
    if (held === h) {
      release(h, false, "refused"); // the server refused or ended it: nothing to stop
      showError(err, "Jog");
      pollSoon();
    }
  }
}

function press(btn, ev) {
  if (!hasControl() || btn.disabled || ev.button > 0) return;
  ev.preventDefault();
  if (held) release(held, true);
  const h = { axis: btn.dataset.axis, direction: Number(btn.dataset.dir), btn, timer: 0 };
  held = h;
  btn.classList.add("held");
  h.timer = setInterval(() => send(h), JOG_REFRESH_MS);
  send(h);
  pollSoon();
}

/** End the held jog (``h``: that one; tell: ask the server to stop it now; why: what
 * ended it, kept on #jog-info's data-released). */
function release(h = held, tell = true, why = "") {
  if (!h) return;
  if (why) $("jog-info").dataset.released = why;
  clearInterval(h.timer);
  h.btn.classList.remove("held");
  if (held === h) held = null;
  if (tell) {
    api("POST", "/api/jog/stop")
      .catch(() => {}) // the jog ends anyway without its refreshes
      .finally(pollSoon);
  }
}

/** Stop any held jog (blur, hidden page, control lost: ``why``). */
export function stopJog(why = "stopped") {
  release(held, true, typeof why === "string" ? why : why.type);
}

function fmt(v, digits) {
  const n = num(v);
  return n === null ? "–" : n.toFixed(digits);
}

/** Render the panel from the last status (buttons, drives, limits). */
export function refreshJog() {
  const st = state.status;
  const jog = decodeJog(st);
  const allowed = new Set((st && st.allowed) || []);
  const refused = (st && st.refused) || {};
  const control = hasControl() && !isMonitor();
  if (!control) stopJog("control lost");
  const tag = $("jog-drives");
  const on = Boolean(jog && jog.drives_enabled);
  tag.textContent = jog && jog.homing ? "homing" : on ? "drives on" : "drives off";
  tag.classList.toggle("ok", on);
  tag.dataset.enabled = on ? "1" : "0";
  if (jog) {
    const [lo, hi] = jog.soft_limits_rad;
    $("jog-limits").textContent = `(${lo.toFixed(2)} … ${hi.toFixed(2)} rad)`;
    for (let i = 0; i < 3; i++) {
      const m = $(`jog-joint${i}-meter`);
      m.min = jog.joint_limits_rad[0];
      m.max = jog.joint_limits_rad[1];
      m.low = lo;
      m.high = hi;
    }
  }
  const noJog = control ? refused.jog || (jog ? "" : "not now") : "you do not have control: take it in the banner above";
  for (const b of jogButtons()) {
    const off = !control || (!allowed.has("jog") && !(jog && jog.active));
    b.disabled = off;
    b.title = off ? noJog : `hold to jog ${b.getAttribute("aria-label").replace(/^jog /, "")}`;
    if (off && held && held.btn === b) release(held, false, "refused");
  }
  const set = (id, disabled, why, title) => {
    $(id).disabled = disabled;
    $(id).title = disabled ? why : title;
  };
  const noControl = "you do not have control: take it in the banner above";
  set("drives-on", !control || on || !allowed.has("drives_enable"), control ? (on ? "the drives are on" : refused.drives_enable || "not now") : noControl, "enable the drives (jogging needs them on)");
  set("drives-off", !control, noControl, "disable the drives (while the robot moves: a STOP first)");
  set("home-btn", !control || !allowed.has("home"), control ? refused.home || "not now" : noControl, "home the joints to their endstops");
  const info = $("jog-info");
  if (jog && jog.active) info.textContent = `Jogging ${jog.axis} ${jog.direction > 0 ? "+" : "−"} at ${fmt(jog.speed, 2)} ${jog.unit}.`;
  else info.textContent = jog && jog.note ? `Last jog: ${jog.note}` : "";
  info.dataset.active = jog && jog.active ? "1" : "0";
  const text = $("jog-speed-text");
  if (jog) {
    const frac = Number($("jog-speed").value) / 100;
    text.textContent = `${(frac * jog.max_joint_speed_rad_s).toFixed(2)} rad/s · ${(frac * jog.max_speed_mm_s).toFixed(0)} mm/s`;
  }
}

/** The joints' angles and the end-effector from the telemetry. */
function renderTelemetry(tel) {
  const jog = decodeJog(state.status);
  const theta = Array.isArray(tel.theta) ? tel.theta : [];
  for (let i = 0; i < 3; i++) {
    const v = num(theta[i]);
    $(`jog-joint${i}-angle`).textContent = v === null ? "–" : `${v.toFixed(3)} rad`;
    $(`jog-joint${i}-angle`).dataset.value = v === null ? "" : String(v);
    if (v !== null) $(`jog-joint${i}-meter`).value = v;
    if (jog && v !== null) {
      const [lo, hi] = jog.soft_limits_rad;
      const row = document.querySelectorAll(`.jog-btn[data-axis="joint${i}"]`);
      for (const b of row) b.classList.toggle("at-limit", Number(b.dataset.dir) > 0 ? v >= hi - 0.01 : v <= lo + 0.01);
    }
  }
  const p = Array.isArray(tel.p_mm) ? tel.p_mm : [];
  ["x", "y", "z"].forEach((ax, k) => {
    $(`jog-${ax}-pos`).textContent = num(p[k]) === null ? "–" : `${p[k].toFixed(1)} mm`;
  });
}

/** An answer, in the panel's own line (the message area above the page would shift the
 * page, and a held button under the pointer with it: a pointerleave). */
function say(text) {
  $("jog-answer").textContent = text;
}

async function drives(enabled, btn) {
  if (!hasControl()) return;
  btn.disabled = true;
  try {
    const res = await api("POST", "/api/drives", { enabled });
    say(res.detail || (enabled ? "drives enabled" : "drives disabled"));
  } catch (err) {
    showError(err, enabled ? "Enable drives" : "Disable drives");
  } finally {
    pollSoon();
  }
}

async function home(btn) {
  if (!hasControl()) return;
  btn.disabled = true;
  try {
    const res = await api("POST", "/api/home");
    say(res.detail || "homing");
  } catch (err) {
    showError(err, "Home");
  } finally {
    pollSoon();
  }
}

export function initJog() {
  for (const b of jogButtons()) {
    b.addEventListener("pointerdown", (ev) => press(b, ev));
    for (const kind of ["pointerup", "pointerleave", "pointercancel"]) {
      b.addEventListener(kind, () => {
        if (held && held.btn === b) release(held, true, kind);
      });
    }
    b.addEventListener("contextmenu", (ev) => ev.preventDefault()); // a long touch
  }
  // a release outside the button (or on it once disabled), a lost focus, a hidden page
  window.addEventListener("pointerup", stopJog);
  window.addEventListener("blur", stopJog);
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState !== "visible") stopJog("visibilitychange");
  });
  window.addEventListener("pagehide", stopJog);
  $("drives-on").addEventListener("click", (ev) => drives(true, ev.currentTarget));
  $("drives-off").addEventListener("click", (ev) => drives(false, ev.currentTarget));
  $("home-btn").addEventListener("click", (ev) => home(ev.currentTarget));
  $("jog-speed").addEventListener("input", refreshJog);
  subscribe("status", refreshJog);
  subscribe("telemetry", renderTelemetry);
  subscribe("role", () => stopJog("monitor"));
}
