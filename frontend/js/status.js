// The server's state arriving: the status poll (GET /api/status, the slow fields), the
// telemetry socket (every cycle) and, once at start, the registered controllers (GET
// /api/controllers: what the settings form offers). They only write the page's state (js/state.js); the
// panels, the controls, the lease and the target subscribe to it. This module imports
// no module that renders, so any of them may ask for a poll (poll, pollSoon).

import { api, decodeControllers, getLease, HEARTBEAT_MS, isMonitor, ReconnectingSocket, setMonitor } from "./api.js";
import {
  announceRole,
  setControllers,
  setStatus,
  setStatusOk,
  setTelConnected,
  setTelemetry,
  slowFieldsShifted,
  subscribe,
} from "./state.js";

// ---------------------------------------------------------------- status poll

let pollTimer = null;

export async function poll() {
  clearTimeout(pollTimer);
  pollTimer = null;
  try {
    const sent = getLease();
    const st = await api("GET", "/api/status");
    try {
      onStatus(st, sent);
    } finally {
      // the server answered, whatever rendering its answer did (the connection banner
      // refreshes after the status: its camera list may be new)
      setStatusOk(true);
    }
  } catch (err) {
    if (err.status === 0 || err.status >= 500) setStatusOk(false);
    else console.warn("status", err);
  }
  if (!pollTimer) pollTimer = setTimeout(poll, 1000);
}

export function pollSoon() {
  clearTimeout(pollTimer);
  pollTimer = setTimeout(poll, 80);
}

function onStatus(st, sentLease) {
  // the server may make this page a monitor: the lease goes and the sockets reconnect
  // as a monitor's (js/lease.js, js/panels.js and the telemetry socket below)
  const wasMonitor = isMonitor();
  if (st.role === "monitor") setMonitor(true);
  if (isMonitor() !== wasMonitor) announceRole();
  setStatus(st, sentLease);
}

// ---------------------------------------------------------------- the controllers

/** Fetch the registered controllers once (they change only with the server's code);
 * until an answer decodes, try again (the server may not be up yet). */
export async function loadControllers(retryMs = 1000) {
  let controllers = null;
  try {
    controllers = decodeControllers(await api("GET", "/api/controllers"));
  } catch (err) {
    console.warn("controllers", err);
  }
  if (controllers && controllers.length) setControllers(controllers);
  else setTimeout(() => loadControllers(Math.min(2 * retryMs, 10_000)), retryMs);
}

// ---------------------------------------------------------------- telemetry

function onTelemetry(data) {
  let tel;
  try {
    tel = JSON.parse(data);
  } catch {
    return;
  }
  setTelemetry(tel);
}

// The lease is also renewed over the telemetry socket, driven by its messages: a page in
// a background tab has its timers throttled (to once a minute in Chrome) but keeps
// receiving telemetry, so switching tabs during a long trial does not stop the robot.
let lastSocketBeat = 0;
function leaseOverSocket(socket) {
  const token = getLease();
  const now = performance.now();
  if (!token || now - lastSocketBeat < HEARTBEAT_MS) return;
  lastSocketBeat = now;
  socket.send(JSON.stringify({ lease: token }));
}

/** Open the telemetry socket. */
export function initStatus() {
  const telemetry = new ReconnectingSocket("/ws/telemetry", {
    onMessage: (text) => {
      onTelemetry(text);
      leaseOverSocket(telemetry);
    },
    onStatus: setTelConnected,
  });
  subscribe("role", () => telemetry.restart());
  // a state change usually changes the slower fields too (target, tracking, pre-plan)
  subscribe("telemetry", (tel, prev) => {
    if (slowFieldsShifted(tel, prev)) pollSoon();
  });
}
