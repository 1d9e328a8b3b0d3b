// The page's state: the server's view as the page last heard it (the status poll, the
// telemetry socket), the connections' health, and the camera views built for the rig.
//
// Only this module assigns it. The other modules read it through `state` (read-only
// getters: assigning one throws) and call the setters below; a setter tells the
// subscribers of its topic. Subscribers run in the order they subscribed (app.js
// initialises the modules in the order the page renders a change in).
//
// Topics:
//   "status"     a new GET /api/status (setStatus)
//   "telemetry"  a new telemetry message (setTelemetry); fn(tel, prev)
//   "target"     the target changed without a new status: an answer of /api/target (setTarget)
//   "connection" the status poll, the telemetry socket or a camera socket went up or
//                down; fn(link, on) with link "server" | "telemetry" | "camera"
//   "cams"       the camera views were built (setCams)
//   "role"       the server made this page a monitor (announceRole)
//   "controllers" the registered controllers arrived (GET /api/controllers, once at
//                start: setControllers); fn(controllers)
//
// The typedefs of what is stored (Status, Telemetry, TargetInfo, ControllerInfo) are in api.js.

/** @typedef {import("./api.js").Status} Status */
/** @typedef {import("./api.js").Telemetry} Telemetry */
/** @typedef {import("./api.js").TargetInfo} TargetInfo */
/** @typedef {import("./api.js").ControllerInfo} ControllerInfo */

/** A telemetry message older than this hands the state badge back to the status poll. */
const TELEMETRY_FRESH_MS = 2000;

const s = {
  /** @type {Status | null} the last GET /api/status (its target updated by setTarget) */
  status: null,
  /** @type {string | null} the control lease that status was asked with */
  statusLease: null,
  /** the last status came while telemetry was down or stale: it carries the robot's state */
  statusCarriesState: false,
  /** @type {boolean | null} the last poll reached the server (null: none yet) */
  statusOk: null,
  /** @type {Telemetry | null} the last telemetry message */
  tel: null,
  /** performance.now() of the last telemetry message */
  telAt: 0,
  telConnected: false,
  /** @type {readonly boolean[]} per camera: its frame socket is open */
  camConnected: Object.freeze([]),
  /** @type {readonly object[]} one CameraView per camera of status.rig.cameras */
  cams: Object.freeze([]),
  /** @type {readonly ControllerInfo[]} the registered controllers (empty: not yet known) */
  controllers: Object.freeze([]),
};

/** The page's state, read-only. */
export const state = Object.freeze({
  get status() {
    return s.status;
  },
  get statusLease() {
    return s.statusLease;
  },
  get statusCarriesState() {
    return s.statusCarriesState;
  },
  get statusOk() {
    return s.statusOk;
  },
  get tel() {
    return s.tel;
  },
  get telAt() {
    return s.telAt;
  },
  get telConnected() {
    return s.telConnected;
  },
  get camConnected() {
    return s.camConnected;
  },
  get cams() {
    return s.cams;
  },
  get controllers() {
    return s.controllers;
  },
});

const topics = new Map();

/** Call ``fn`` on every change of ``topic`` (see the list above). */
export function subscribe(topic, fn) {
  if (!topics.has(topic)) topics.set(topic, []);
  topics.get(topic).push(fn);
}

function publish(topic, ...args) {
  for (const fn of topics.get(topic) || []) fn(...args);
}

// ---------------------------------------------------------------- setters

/** A new status, asked with the lease ``sentLease``. */
export function setStatus(st, sentLease) {
  s.status = st;
  s.statusLease = sentLease;
  // when telemetry is down the status poll carries the state
  s.statusCarriesState = !s.telConnected || performance.now() - s.telAt > TELEMETRY_FRESH_MS;
  publish("status", st);
}

/** The poll reached the server (true), or the server is down (false). */
export function setStatusOk(ok) {
  s.statusOk = ok;
  publish("connection", "server", ok);
}

/** A new telemetry message; the subscribers get it and the one before it. */
export function setTelemetry(tel) {
  const prev = s.tel;
  s.tel = tel;
  s.telAt = performance.now();
  publish("telemetry", tel, prev);
}

export function setTelConnected(on) {
  s.telConnected = on;
  publish("connection", "telemetry", on);
}

export function setCamConnected(index, on) {
  const next = [...s.camConnected];
  next[index] = on;
  s.camConnected = Object.freeze(next);
  publish("connection", "camera", on);
}

/** The camera views, once built: their sockets start disconnected. */
export function setCams(cams) {
  s.cams = Object.freeze([...cams]);
  s.camConnected = Object.freeze(cams.map(() => false));
  publish("cams");
}

/** The target an /api/target answer reported, until the next status. Returns whether
 * there was a status to update. */
export function setTarget(target) {
  if (!s.status) return false;
  s.status = { ...s.status, target };
  publish("target", target);
  return true;
}

/** The registered controllers (GET /api/controllers, decoded), in the registry's order. */
export function setControllers(controllers) {
  s.controllers = Object.freeze(controllers.map((c) => Object.freeze({ ...c })));
  publish("controllers", s.controllers);
}

/** The server reported this page as a monitor (it was an operator page until now). */
export function announceRole() {
  publish("role");
}

// ---------------------------------------------------------------- derived

/** The registered controller named ``name`` (null: unknown, or the list not yet known). */
export function controllerInfo(name) {
  return s.controllers.find((c) => c.name === name) || null;
}

/** The telemetry's slow fields changed (trial, state, pre-plan fitting): the status's
 * slower fields (target, tracking, pre-plan) likely changed too. */
export function slowFieldsShifted(tel, prev) {
  const prevTrial = Boolean(prev && prev.trial);
  const prevState = prev ? prev.state : tel.state;
  const prevFitting = Boolean(prev && prev.preplan && prev.preplan.fitting);
  const fitting = Boolean(tel.preplan && tel.preplan.fitting);
  return prevTrial !== Boolean(tel.trial) || tel.state !== prevState || fitting !== prevFitting;
}
