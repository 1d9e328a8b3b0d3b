// The role and the control lease.
//
// An operator page acquires the control lease on load, heartbeats it every second and
// sends it with every request (js/api.js). Without it (someone else has control, or the
// lease was taken over or expired) the page offers no controls but STOP, and a banner
// with a button to take control. Monitors never ask for the lease. How a lease ended is
// read from the server's structured record (status → control.ended), never from prose.
// What it owns: the lease's state on this page (`control`). It follows the page's state
// (js/state.js): each status (the holder, whether the lease is still ours), the server
// making this page a monitor, and the camera views once built (the role's look).

import { api, describeError, getLease, HEARTBEAT_MS, hasControl, isMonitor, onControlLost, setLease, setMonitor } from "./api.js";
import { $, clock, showInfo } from "./page.js";
import { state, subscribe } from "./state.js";
import { poll, pollSoon } from "./status.js";

const LEASE_KEY = "csm-lease";

export const control = {
  name: null,
  state: "none", // none | acquiring | held | busy (another operator has it) | lost
  why: "",
  holder: null, // from the status poll
  timer: null,
};

const listeners = [];

/** Call ``fn()`` whenever the role or the lease changes (the page re-renders its controls). */
export function onLeaseChange(fn) {
  listeners.push(fn);
}

function leaseName() {
  let name = sessionStorage.getItem(`${LEASE_KEY}-name`);
  if (!name) {
    const id = Array.from(crypto.getRandomValues(new Uint8Array(2)), (b) => b.toString(16).padStart(2, "0")).join("");
    name = `browser ${id}`;
    sessionStorage.setItem(`${LEASE_KEY}-name`, name);
  }
  return name;
}

// the heartbeats themselves run in a worker (js/lease-worker.js); the page's own timer
// is a second source and notices a lost lease
let leaseWorker = null;

function holdLease(token, holder) {
  setLease(token);
  sessionStorage.setItem(LEASE_KEY, token);
  control.state = "held";
  control.why = "";
  control.holder = holder;
  clearInterval(control.timer);
  control.timer = setInterval(heartbeat, HEARTBEAT_MS);
  if (leaseWorker) leaseWorker.postMessage({ token });
  refreshControl();
}

export function dropLease(state, why) {
  const had = getLease() !== null;
  setLease(null);
  sessionStorage.removeItem(LEASE_KEY);
  clearInterval(control.timer);
  control.timer = null;
  if (leaseWorker) leaseWorker.postMessage({ token: null });
  control.state = state;
  control.why = why || "";
  refreshControl();
  return had;
}

async function acquire(takeover = false) {
  if (isMonitor()) return;
  control.state = "acquiring";
  refreshControl();
  try {
    const res = await api("POST", "/api/session/lease", { name: control.name, takeover });
    holdLease(res.lease, res.holder);
    if (takeover) showInfo("You have control.");
  } catch (err) {
    if (err.status === 403) {
      setMonitor(true);
      dropLease("none");
      applyRole();
    } else if (err.status === 409) {
      dropLease("busy", typeof err.detail === "string" ? err.detail : "");
    } else {
      // server unreachable or busy: try again shortly
      dropLease("none", describeError(err).text);
      setTimeout(() => {
        if (!isMonitor() && control.state === "none") acquire(false);
      }, 2000);
    }
  }
  pollSoon();
}

async function heartbeat() {
  const token = getLease();
  if (!token) return;
  try {
    await api("POST", "/api/session/heartbeat");
  } catch (err) {
    // 409: lost (onControlLost has run); a network error: the next beat retries, and the
    // server halts the robot if the beats stay away longer than the lease timeout
    if (err.status === 409 && getLease() === token) confirmLost();
  }
}

/** How a lease ended, from the server's structured record (status → control.ended). */
function describeEnd(ended) {
  if (!ended) return "";
  if (ended.kind === "expired")
    return `your lease expired at ${clock(ended.at)} (no heartbeat for ${ended.timeout_s} s), so the robot was halted`;
  if (ended.kind === "takeover") return `${ended.by} took over control at ${clock(ended.at)}`;
  if (ended.kind === "released") return `your lease was released at ${clock(ended.at)}`;
  return "";
}

/** The lease was revoked (a takeover) or expired: say why, offer to take control. */
function lost(why) {
  if (control.state !== "held") return;
  dropLease("lost", why);
}

/** A request with our lease was refused as lost: ask the status, with that lease, how
 * it ended (leaseFromStatus renders the server's structured reason). */
function confirmLost() {
  if (control.state === "held") poll();
}

/** Resume this tab's lease after a reload, else acquire one (never as a monitor). */
export async function startControl() {
  if (isMonitor()) return;
  // a replay (csm-console replay, the Replay button) moves nothing and has no lease to
  // give: its page is a monitor from the start, and never asks for one (a 403)
  try {
    const st = await api("GET", "/api/status");
    if (st && st.replay) {
      setMonitor(true);
      applyRole();
      return;
    }
  } catch {
    /* the server is not up yet: the poll says so; the lease is asked for as usual */
  }
  control.name = leaseName();
  const saved = sessionStorage.getItem(LEASE_KEY);
  if (saved) {
    setLease(saved);
    try {
      const res = await api("POST", "/api/session/heartbeat");
      holdLease(saved, res.holder);
      return;
    } catch {
      setLease(null);
      sessionStorage.removeItem(LEASE_KEY);
    }
  }
  await acquire(false);
}

function releaseOnExit() {
  const token = getLease();
  if (!token) return;
  // keepalive: the request outlives the page
  fetch("/api/session/lease", { method: "DELETE", headers: { "X-CSM-Lease": token }, keepalive: true }).catch(() => {});
  dropLease("none");
}

/** The status poll's view of the lease: ``sentLease`` is the lease the poll was sent with. */
function leaseFromStatus(st, sentLease) {
  if (!st.control) return;
  const changed = st.control.holder !== control.holder;
  control.holder = st.control.holder;
  // the status was asked with our current lease and says it is not ours: lost
  if (sentLease && sentLease === getLease() && !st.control.you) {
    // the server's record of how this lease ended; null only between its deadline and
    // the sweep that follows within a tenth of a second
    lost(describeEnd(st.control.ended) || "your lease is no longer valid");
  } else if (changed) {
    // someone else took or gave up control since: the banner tells the news
    if (["busy", "lost", "none"].includes(control.state)) control.state = control.holder ? "busy" : "none";
    refreshControl();
  }
}

// ---------------------------------------------------------------- role

export function applyRole() {
  const mon = isMonitor();
  document.body.classList.toggle("monitor", mon);
  document.body.classList.toggle("operator", !mon);
  const role = $("role");
  role.textContent = mon ? "Monitor — view only" : "Operator";
  role.dataset.role = mon ? "monitor" : "operator";
  role.title = mon
    ? "View-only: controls that move the robot or change its settings are hidden."
    : "Operator: you can move the robot. STOP: Space or Esc.";
  for (const el of document.querySelectorAll(".op-only button, button.op-only, .op-only input, .op-only select")) {
    if (mon) el.disabled = true;
  }
  for (const el of $("config-form").elements) if (mon) el.disabled = true;
  // the listeners re-render what depends on the role (the cameras' clicks among them)
  for (const fn of listeners) fn();
}

/** The holder badge, the control banner, and every control's enabled state. */
export function refreshControl() {
  const mine = hasControl();
  document.body.classList.toggle("no-control", !mine && !isMonitor());
  const badge = $("control-holder");
  const holder = control.holder;
  if (mine) {
    badge.textContent = `control: you (${control.name})`;
    badge.dataset.control = "you";
  } else if (holder) {
    badge.textContent = `control: ${holder}`;
    badge.dataset.control = "other";
  } else {
    badge.textContent = "control: nobody";
    badge.dataset.control = "nobody";
  }
  badge.title = mine
    ? "You hold the control lease: this page may move the robot."
    : holder
      ? `${holder} holds the control lease.`
      : "Nobody holds the control lease.";

  const banner = $("control-banner");
  const text = $("control-text");
  const take = $("control-take");
  banner.classList.toggle("lost", control.state === "lost");
  banner.setAttribute("role", control.state === "lost" ? "alert" : "status");
  if (isMonitor() || mine) {
    banner.hidden = true;
  } else if (control.state === "acquiring") {
    banner.hidden = false;
    text.textContent = "Requesting control…";
    take.hidden = true;
  } else {
    banner.hidden = false;
    take.hidden = false;
    const other = holder && holder !== control.name ? holder : null;
    take.textContent = other ? "Take over" : "Take control";
    if (control.state === "lost") {
      text.textContent = `You lost control: ${control.why || "your lease ended"}. The controls are off until you take control again (STOP still works).`;
    } else if (other) {
      text.textContent = `${other} has control — this page can watch and STOP, but not operate.`;
    } else {
      text.textContent = "Nobody has control — take it to operate the robot.";
    }
  }
  for (const fn of listeners) fn();
}

export function initLease() {
  leaseWorker = typeof Worker === "function" ? new Worker("js/lease-worker.js") : null;
  if (leaseWorker) {
    leaseWorker.onmessage = (ev) => {
      if (ev.data.status === 409) confirmLost();
    };
  }
  onControlLost(confirmLost);
  window.addEventListener("pagehide", releaseOnExit);
  window.addEventListener("pageshow", (ev) => {
    if (ev.persisted && !isMonitor() && !getLease()) acquire(false);
  });
  $("control-take").addEventListener("click", () => acquire(true));
  subscribe("status", (st) => leaseFromStatus(st, state.statusLease));
  // the server made this page a monitor: no lease, and the page looks it
  subscribe("role", () => {
    dropLease("none");
    applyRole();
  });
  // the new camera panels take the role's look
  subscribe("cams", applyRole);
}
