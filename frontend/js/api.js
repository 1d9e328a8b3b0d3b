// REST + WebSocket helpers shared by every part of the UI.
//
// Monitor mode (?monitor in the URL, or the server reporting role "monitor") adds the
// header `X-CSM-Role: monitor` to every fetch and `?role=monitor` to every WebSocket
// URL: a self-declared downgrade to read-only.
//
// Control lease: an operator page that holds the lease (js/lease.js) sends its token in
// `X-CSM-Lease` with every request. A 409 marked `X-CSM-Control: lost` means the lease
// is gone (taken over, expired): the listeners of onControlLost() are told.

const params = new URLSearchParams(location.search);
let monitor = params.has("monitor") || params.get("role") === "monitor";

export function isMonitor() {
  return monitor;
}

export function setMonitor(on) {
  monitor = monitor || on; // a downgrade is never undone by the page itself
}

/** How often the control lease is renewed (the page's timer, its worker, the telemetry socket). */
export const HEARTBEAT_MS = 1000;

let lease = null; // the control lease token while this page holds it
const lostListeners = [];

/** The control lease token to send (null: none). */
export function setLease(token) {
  lease = token || null;
}

export function getLease() {
  return lease;
}

/** This page may move the robot: an operator holding the control lease. */
export function hasControl() {
  return !monitor && lease !== null;
}

/** Call fn(detail) when a request made with the lease is refused because it is lost. */
export function onControlLost(fn) {
  lostListeners.push(fn);
}

/** An API error that carries what the server said. */
export class ApiError extends Error {
  constructor(status, detail, path, control = null) {
    super(typeof detail === "string" ? detail : JSON.stringify(detail));
    this.status = status;
    this.detail = detail;
    this.path = path;
    this.control = control; // "lost": refused for want of the control lease
  }
}

/**
 * fetch JSON from the API; throws ApiError on a non-2xx answer or a network failure
 * (status 0).
 */
export async function api(method, path, body) {
  const headers = { Accept: "application/json" };
  if (monitor) headers["X-CSM-Role"] = "monitor";
  const sent = monitor ? null : lease;
  if (sent) headers["X-CSM-Lease"] = sent;
  const init = { method, headers, cache: "no-store" };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (err) {
    throw new ApiError(0, `cannot reach the server (${err.message})`, path);
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) {
    const detail = data && typeof data === "object" && "detail" in data ? data.detail : data || res.statusText;
    const control = res.headers.get("X-CSM-Control");
    if (control === "lost" && sent && sent === lease) for (const fn of lostListeners) fn(detail);
    throw new ApiError(res.status, detail, path, control);
  }
  return data;
}

/** ws:// or wss:// URL for a server path, with ?role=monitor in monitor mode. */
export function wsUrl(path) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const url = new URL(`${proto}//${location.host}${path}`);
  if (monitor) url.searchParams.set("role", "monitor");
  return url.toString();
}

/**
 * A WebSocket that reconnects with exponential backoff (0.5 s … 5 s). The URL is
 * rebuilt on every attempt so a later switch to monitor mode is honoured.
 */
export class ReconnectingSocket {
  constructor(path, { binary = false, onMessage, onStatus } = {}) {
    this.path = path;
    this.binary = binary;
    this.onMessage = onMessage;
    this.onStatus = onStatus || (() => {});
    this.delay = 500;
    this.connected = false;
    this.ws = null;
    this.timer = null;
    this.connect();
  }

  connect() {
    this.timer = null;
    let ws;
    try {
      ws = new WebSocket(wsUrl(this.path));
    } catch {
      this.schedule();
      return;
    }
    if (this.binary) ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.delay = 500;
      this.connected = true;
      this.onStatus(true);
    };
    ws.onmessage = (ev) => this.onMessage(ev.data);
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.connected = false;
      this.ws = null;
      this.onStatus(false);
      this.schedule();
    };
    ws.onerror = () => {
      /* onclose follows */
    };
  }

  schedule() {
    if (this.timer) return;
    const jitter = 0.8 + Math.random() * 0.4;
    this.timer = setTimeout(() => this.connect(), this.delay * jitter);
    this.delay = Math.min(this.delay * 2, 5000);
  }

  /** Send a text message if connected (dropped otherwise). */
  send(text) {
    if (this.ws && this.connected) this.ws.send(text);
  }

  /** Drop the connection and reconnect now (e.g. after switching to monitor mode). */
  restart() {
    const ws = this.ws;
    this.ws = null;
    this.connected = false;
    if (ws) ws.close();
    if (this.timer) clearTimeout(this.timer);
    this.timer = null;
    this.delay = 500;
    this.connect();
  }
}

/** Render an API error's detail readably (pydantic 422 lists included). */
export function describeError(err) {
  if (!(err instanceof ApiError)) {
    return { title: "Something went wrong", text: String(err && err.message ? err.message : err), hint: "" };
  }
  const d = err.detail;
  let text;
  if (Array.isArray(d)) {
    text = pickUnionBranch(d)
      .map((item) => {
        if (item && typeof item === "object") {
          const loc = Array.isArray(item.loc) ? item.loc.filter((p) => p !== "body").join(" → ") : "";
          const msg = item.msg || JSON.stringify(item);
          let s = loc ? `${loc}: ${msg}` : msg;
          if (item.input !== undefined && typeof item.input !== "object") s += ` (got ${JSON.stringify(item.input)})`;
          return s;
        }
        return String(item);
      })
      .join("\n");
  } else if (d && typeof d === "object") {
    text = d.message || d.msg || JSON.stringify(d);
  } else {
    text = String(d ?? "");
  }
  const titles = {
    0: "Server unreachable",
    400: "Bad request",
    403: "Not allowed — view-only",
    404: "Not found",
    409: "Not possible right now",
    422: "Invalid input",
    429: "Too many requests",
  };
  const hints = {
    0: "Check that `csm-console serve` is running and the network is up; the page retries on its own.",
    403: "This console is in monitor (view-only) mode. Use an operator console to move the robot or change settings.",
    422: "Correct the values named above and try again.",
    429: "Wait a moment and try again.",
  };
  if (err.control === "lost") {
    return {
      title: "You do not have control",
      text,
      hint: "Take control with the button in the control banner (STOP works without it).",
    };
  }
  const title = titles[err.status] || `Error ${err.status}`;
  return { title, text, hint: hints[err.status] || "" };
}

/**
 * A body that matches none of a union's models (e.g. the three target kinds) gets an
 * error per model, each loc starting with the model's name. Keep the model the request
 * most resembles (the fewest missing/extra fields) and drop its name from the loc.
 */
function pickUnionBranch(items) {
  const strip = (it) => (Array.isArray(it?.loc) ? it.loc.filter((p) => p !== "body") : []);
  const groups = new Map();
  for (const it of items) {
    const head = strip(it)[0];
    if (typeof head !== "string" || !/^[A-Z]/.test(head)) return items;
    if (!groups.has(head)) groups.set(head, []);
    groups.get(head).push(it);
  }
  if (groups.size < 2) return items;
  const cost = (g) => g.filter((it) => it.type === "extra_forbidden" || it.type === "missing").length * 100 + g.length;
  const best = [...groups.values()].sort((a, b) => cost(a) - cost(b))[0];
  return best.map((it) => ({ ...it, loc: strip(it).slice(1) }));
}

// ---------------------------------------------------------------- the API's shapes
//
// What the page reads of the API's answers, after the server's pydantic models (the
// full schema: GET /openapi.json, docs/api.md). The decoders below are the one place
// where an answer's shape is checked; the rest of the page uses the decoded value.

/**
 * @typedef {object} EpipolarLine
 * @property {number} camera
 * @property {[number, number, number]} line  a·u + b·v + c = 0
 *
 * @typedef {object} PendingClick  the first of the two clicks of a pixel target
 * @property {number} camera
 * @property {number} u
 * @property {number} v
 * @property {EpipolarLine[] | null} epipolar  its line in every other camera (null: not yet known)
 *
 * @typedef {object} TargetInfo  status.target, and the answer of POST/DELETE /api/target
 * @property {"none" | "marker" | "pixels"} mode
 * @property {[number, number][] | null} s_star  per camera, px
 * @property {[number, number, number] | null} point_mm
 * @property {PendingClick | null} pending
 * @property {[number, number, number] | null} [proposed_mm]  the 3D view's proposal (status only)
 *
 * @typedef {object} ControlConfig  status.config, GET/PUT /api/config
 * @property {string} controller
 * @property {number} gain
 * @property {boolean} kalman
 * (and one field per key of every controller's options and switches, ControllerInfo:
 * booleans, or numbers for the numeric options)
 *
 * @typedef {object} ControllerOption  one of a controller's options (ControllerInfo.options)
 * @property {string} key  its field in GET/PUT /api/config
 * @property {boolean | number} default  a boolean: a checkbox; a number: a number field
 * @property {string} description  "<controller>: what it does"
 * @property {number | null} minimum
 * @property {number | null} maximum
 * @property {string[]} replaces  the settings it makes unused while on (auto_gain: gain, the lead)
 *
 * @typedef {object} ControllerSwitch  one of a controller's switches (ControllerInfo.switches)
 * @property {string} key  its field in GET/PUT /api/config
 * @property {boolean} default  the value that keeps the controller's own choice
 * @property {string} label  its name in the bench's ablation study (reverted)
 * @property {string} description  "<controller>: what it does"
 *
 * @typedef {object} ControllerInfo  one registered controller (GET /api/controllers)
 * @property {string} name
 * @property {string} summary
 * @property {boolean} configurable  has a gain and a Kalman switch to set
 * @property {boolean} derives_gains  can derive its own gains (its auto_gain option)
 * @property {ControllerOption[]} options
 * @property {ControllerSwitch[]} switches
 *
 * @typedef {object} TrialInfo  the running trial (status.trial, telemetry.trial)
 * @property {number} id
 * @property {string} protocol
 * @property {number} elapsed_s
 * @property {number} duration_s
 * @property {"homing" | "running"} phase
 *
 * @typedef {object} Status  GET /api/status (the fields the page reads)
 * @property {"operator" | "monitor"} role
 * @property {{holder: string | null, you: boolean, ended: object | null}} control
 * @property {string} state
 * @property {string} message
 * @property {boolean} stopped
 * @property {object | null} stop_reason  {kind, at, holder, timeout_s}
 * @property {string | null} fault
 * @property {{kind: string, id: string, cameras: {id: string, width: number, height: number}[]}} rig
 * @property {{url: string} | null} viser
 * @property {object} preplan  {loaded, running, fitting, progress, index, total, loop, noise, …}
 * @property {TargetInfo} target
 * @property {{active?: boolean}} tracking
 * @property {object | null} target_filter
 * @property {ControlConfig} config
 * @property {TrialInfo | null} trial
 * @property {object | null} last_trial
 * @property {string[]} allowed  the actions allowed now
 * @property {Object<string, string>} refused  why each other action is refused
 * @property {object | null} recording
 * @property {object | null} storage
 * @property {JogStatus | null} [jog]  the jog, the drives and the soft limits
 * @property {object} [replay]  replay mode only: the recording's cursor
 *
 * @typedef {object} JogStatus  GET /api/status's jog (schemas.JogStatus)
 * @property {boolean} active  a jog is held
 * @property {string | null} axis
 * @property {string} note  why the last jog ended
 * @property {boolean} drives_enabled
 * @property {boolean} can_home
 * @property {boolean} homing
 * @property {[number, number]} soft_limits_rad  the range a jog moves a joint in, rad
 * @property {[number, number]} joint_limits_rad  the drives' range, rad
 * @property {number} max_joint_speed_rad_s
 * @property {number} max_speed_mm_s
 * @property {number} refresh_s  a jog not refreshed for this long ends, s
 *
 * @typedef {object} Telemetry  one /ws/telemetry message (the fields the page reads)
 * @property {string} state
 * @property {string} message
 * @property {boolean} stopped
 * @property {object | null} stop_reason
 * @property {string | null} fault
 * @property {object[]} cameras  per camera: {s, s_star, e, e_norm, disc, ring, fresh, plan_uv}
 * @property {{running: boolean, progress: number, index: number, total: number, fitting: boolean}} preplan
 * @property {TrialInfo | null} trial
 * @property {object | null} plan  the intercept plan: {eta_s, meeting_mm, landing, weight}
 * @property {object} [replay]  replay mode only
 */

const isObject = (x) => Boolean(x) && typeof x === "object" && !Array.isArray(x);

/** The target in an /api/target answer: the TargetInfo itself (or one wrapped in
 * {target}); null for anything else. */
export function decodeTarget(res) {
  if (!isObject(res)) return null;
  if (isObject(res.target)) return res.target;
  return "pending" in res || "mode" in res ? res : null;
}

/** The settings in a PUT /api/config answer (a ControlConfig); null for anything else. */
export function decodeConfig(res) {
  return isObject(res) && "controller" in res ? res : null;
}

/** The controllers of GET /api/controllers, in the registry's order: each entry with a
 * name, its options and switches lists (missing ones empty, entries without a key
 * dropped); null for anything but a list. */
export function decodeControllers(res) {
  if (!Array.isArray(res)) return null;
  const keyed = (xs) => (Array.isArray(xs) ? xs.filter((x) => isObject(x) && typeof x.key === "string" && x.key) : []);
  return res
    .filter((c) => isObject(c) && typeof c.name === "string" && c.name)
    .map((c) => ({
      name: c.name,
      summary: typeof c.summary === "string" ? c.summary : "",
      configurable: c.configurable !== false,
      derives_gains: c.derives_gains === true,
      options: keyed(c.options),
      switches: keyed(c.switches).map((sw) => ({ ...sw, default: Boolean(sw.default) })),
    }));
}

/** The trials of GET /api/trials: its list (or one wrapped in {trials}). */
export function decodeTrialList(res) {
  if (Array.isArray(res)) return res;
  return (res && res.trials) || [];
}

/** The new trial's id in a POST /api/trials answer ({id}); null without one. */
export function decodeTrialCreated(res) {
  return res && res.id !== undefined ? res.id : null;
}

/** The status's jog part (JogStatus) with its limits as numbers; null without one. */
export function decodeJog(st) {
  const j = isObject(st) && isObject(st.jog) ? st.jog : null;
  if (!j || !Array.isArray(j.soft_limits_rad) || !Array.isArray(j.joint_limits_rad)) return null;
  return { ...j, note: typeof j.note === "string" ? j.note : "" };
}
