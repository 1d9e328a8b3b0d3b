// Trials: the run form, the running trial's progress, the results table (ours beside the
// paper's published number) and one trial's error series.

import { api, decodeTrialCreated, decodeTrialList, hasControl, isMonitor } from "./api.js";
import { TrialPlot } from "./plots.js";

const esc = (s) =>
  String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);

const num = (v) => (typeof v === "number" && Number.isFinite(v) ? v : null);
const f2 = (v) => (num(v) === null ? "—" : v.toFixed(2));
const PATH_LABEL = {
  circle: "circle",
  square: "square",
  figure_eight: "figure eight",
  lemniscate: "lemniscate",
  zig_zag: "zig-zag",
  decreasing_spiral: "decreasing spiral",
};

/** look a number up in an object whose keys are numbers written as strings ("2.3", "70") */
function byNumericKey(obj, x) {
  if (!obj || typeof obj !== "object" || num(x) === null) return undefined;
  for (const [k, v] of Object.entries(obj)) {
    const kn = parseFloat(k);
    if (Number.isFinite(kn) && Math.abs(kn - x) < 1e-6) return v;
  }
  return undefined;
}

function param(trial, key) {
  const p = trial.params || {};
  return p[key] ?? trial[key];
}

/** Our key metric for a trial: {text, title}. */
export function ourMetric(trial) {
  const m = trial.metrics || {};
  switch (trial.protocol) {
    case "static":
      return { text: f2(m.final_mm), title: "final error, mm" };
    case "conveyor":
      return { text: f2(m.rms_mm), title: "RMS error, mm" };
    case "freehand":
      return { text: `${f2(m.rms_mm)} / ${f2(m.final_mm)}`, title: "RMS during motion / final error, mm" };
    default: {
      const v = num(m.final_mm) ?? num(m.rms_mm);
      return { text: f2(v), title: num(m.final_mm) !== null ? "final error, mm" : "RMS error, mm" };
    }
  }
}

/**
 * The paper's published cell that matches a trial: {text, title}; text "—" when there is
 * none. Table 1 (static mean), Table 2 (conveyor RMS by speed and gain; the paper ran it
 * with the Kalman feed-forward), Table 3 (freehand RMS / final per path). ``controllers``:
 * the registered controllers (GET /api/controllers; empty: not yet known).
 */
export function paperCell(trial, paper, controllers = []) {
  const none = (why) => ({ text: "—", title: why });
  if (!paper) return none("published results not loaded");
  if (trial.status && trial.status !== "complete")
    return none(`a ${trial.status} trial is not scored beside the paper's full-trial figure`);
  const cfg = trial.config || {};
  switch (trial.protocol) {
    case "static": {
      const s = paper.static;
      if (!s || num(s.mean_mm) === null) return none("no published static result");
      return { text: s.mean_mm.toFixed(2), title: `Table 1: mean static error over ${s.trials ?? "?"} trials, k = ${s.gain ?? "?"}` };
    }
    case "conveyor": {
      const speed = num(Number(param(trial, "speed_mm_s")));
      // improved on its own gains stands beside the paper's method at the bench's k
      const own = ownGains(cfg, controllers);
      const gain = own ? OWN_REFERENCE_K : num(Number(cfg.gain_run ?? cfg.gain));
      const row = byNumericKey(paper.conveyor_rms_mm, speed);
      if (row === undefined) return none(`the paper has no conveyor run at ${speed ?? "?"} mm/s (70, 95, 120)`);
      let cell = byNumericKey(row, gain);
      if (cell === undefined)
        return none(`the paper has no conveyor run at k = ${gain ?? "?"} (gains ${Object.keys(row).join(", ")})`);
      if (cell && typeof cell === "object") {
        // a richer shape: {kf|kalman: x, no_kf|no_kalman: y}
        cell = cfg.kalman === false ? (cell.no_kf ?? cell.no_kalman ?? cell.without_kalman) : (cell.kf ?? cell.kalman ?? cell.with_kalman);
      } else if (cfg.kalman === false) {
        return none("the paper tabulates conveyor runs with the Kalman feed-forward only");
      }
      if (num(cell) === null) return none("no published number for this cell");
      const beside = own ? ` (this trial ran its own gains: the bench compares them with the paper's method at k = ${OWN_REFERENCE_K})` : "";
      return { text: cell.toFixed(2), title: `Table 2: conveyor RMS at ${speed} mm/s, k = ${gain}${cfg.kalman === false ? ", no Kalman" : ", Kalman"}${beside}` };
    }
    case "freehand": {
      const path = param(trial, "path");
      const fh = paper.freehand || {};
      const cell = fh[path];
      if (!cell) return none(fh.note ? `not tabulated (${fh.note})` : `no published result for ${path}`);
      return {
        text: `${f2(num(cell.rms_mm))} / ${f2(num(cell.final_mm))}`,
        title: `Table 3: freehand ${PATH_LABEL[path] || path}, RMS / final, k = ${fh.gain ?? "?"}, ${fh.speed_mm_s ?? "?"} mm/s`,
      };
    }
    default:
      return none("no published counterpart for this protocol");
  }
}

/** A small figure that spans decades (rad/s steps), to 2 significant digits. */
const sig2 = (v) => (num(v) === null ? "—" : v === 0 ? "0" : v >= 100 ? v.toFixed(0) : v.toPrecision(2));

/** The sent command's smoothness cells of a trial: mean and p99 |Δq̇| and the cycles the
 * safety filter clipped, each {text, title} ("—" for trials recorded before these). */
export function smoothCells(trial) {
  const m = trial.metrics || {};
  const none = "not recorded for this trial (recorded before the console scored the command's smoothness)";
  const clipped = num(m.filter_clipped_cycles);
  const share = num(m.filter_clipped_share);
  return {
    mean: {
      text: sig2(m.dq_mean_rad_s),
      title: num(m.dq_mean_rad_s) === null ? none : "mean |Δq̇| of the command sent, per cycle, over joints and the scored cycles, rad/s",
    },
    p99: {
      text: sig2(m.dq_p99_rad_s),
      title: num(m.dq_p99_rad_s) === null ? none : `99th percentile of |Δq̇|, rad/s (largest ${sig2(m.dq_max_rad_s)})`,
    },
    clipped: {
      text: clipped === null ? "—" : String(Math.round(clipped)),
      title:
        clipped === null
          ? none
          : `scored cycles whose command the safety filter's acceleration limit clipped${share === null ? "" : ` (${(100 * share).toFixed(1)} %)`}`,
    },
  };
}

function paramsText(trial) {
  const p = trial.params || {};
  switch (trial.protocol) {
    case "conveyor":
      return `conveyor ${p.speed_mm_s ?? "?"} mm/s`;
    case "freehand":
      return `freehand ${PATH_LABEL[p.path] || p.path || "?"}`;
    case "static": {
      const t = p.target_mm;
      return Array.isArray(t) ? `static (${t.map((x) => Math.round(x)).join(", ")})` : "static";
    }
    default:
      return `${trial.protocol}${num(p.duration_s) !== null ? ` ${p.duration_s} s` : ""}`;
  }
}

/** The paper's gain the bench sets improved's own gains beside on the conveyor (README). */
const OWN_REFERENCE_K = 3.1;

/** The trial's controller took its gains from its loop model (trials stored before
 * gain_source: a controller that derives its gains, with its auto_gain switch on). */
function ownGains(cfg, controllers) {
  if (cfg.gain_source) return cfg.gain_source === "loop model";
  const info = controllers.find((c) => c.name === cfg.controller);
  return Boolean(info && info.derives_gains) && cfg.auto_gain !== false;
}

/** The controller and the gain that ran: the loop model's k (or "own" where the trial
 * did not record it), never a configured k that was unused (none for a controller
 * without a gain). ``controllers``: the registered controllers (empty: not yet known). */
export function controllerText(cfg, controllers = []) {
  if (!cfg) return "—";
  const parts = [cfg.controller ?? "?"];
  const info = controllers.find((c) => c.name === cfg.controller);
  if (info && !info.configurable) return parts.join(" ");
  if (ownGains(cfg, controllers)) parts.push(num(cfg.gain_run) !== null ? `k=${cfg.gain_run.toFixed(2)} (loop model)` : "own gains");
  else if (num(cfg.gain_run ?? cfg.gain) !== null) parts.push(`k=${cfg.gain_run ?? cfg.gain}`);
  if (cfg.kalman === true) parts.push("KF");
  else if (cfg.kalman === false) parts.push("no KF");
  return parts.join(" ");
}

function createdText(c) {
  if (c === null || c === undefined || c === "") return "—";
  const d = typeof c === "number" ? new Date(c < 1e12 ? c * 1000 : c) : new Date(c);
  if (Number.isNaN(d.getTime())) return esc(c);
  // UTC, as every time the console writes (page.js clock, the server's messages)
  const iso = d.toISOString();
  const sameDay = iso.slice(0, 10) === new Date().toISOString().slice(0, 10);
  const time = `${iso.slice(11, 19)} UTC`;
  return sameDay ? time : `${iso.slice(0, 10)} ${time}`;
}

/** The detail line's smoothness part: the command's steps, its implied acceleration, and
 * the cycles clipped (by the safety filter; over the limit in what was sent). */
function smoothText(m) {
  if (num(m.dq_mean_rad_s) === null) return "";
  const share = num(m.filter_clipped_share);
  const stop = num(m.stop_step_rad_s) === null ? "" : `, the hand's stop ${sig2(m.stop_step_rad_s)}`;
  return (
    `<br>command step |Δq̇| mean <b>${sig2(m.dq_mean_rad_s)}</b> / p99 <b>${sig2(m.dq_p99_rad_s)}</b> / max ${sig2(m.dq_max_rad_s)} rad/s${stop}` +
    ` · RMS q̈ ${sig2(m.qddot_rms_rad_s2)} rad/s²` +
    ` · clipped by the safety filter <b>${num(m.filter_clipped_cycles) ?? "—"}</b> cycles${share === null ? "" : ` (${(100 * share).toFixed(1)} %)`}` +
    ` · sent over the limit ${num(m.sent_over_limit_cycles) ?? "—"} <span class="muted">(scored cycles)</span>`
  );
}

export class Trials {
  constructor({ onError, onInfo }) {
    this.onError = onError;
    this.onInfo = onInfo || (() => {});
    this.form = document.getElementById("trial-form");
    this.tbody = document.querySelector("#trial-table tbody");
    this.detailTitle = document.getElementById("trial-detail-title");
    this.detailMeta = document.getElementById("trial-detail-meta");
    this.plot = new TrialPlot(document.getElementById("plot-trial"));
    this.plot.clear("Click a trial in the table to see its error series.");
    this.runningEl = document.getElementById("trial-running");
    this.runningText = document.getElementById("trial-running-text");
    this.progressEl = document.getElementById("trial-progress");
    this.progressText = document.getElementById("trial-progress-text");
    this.trials = [];
    this.rigId = null; // this console's rig (setRig): other rigs' trials are marked
    this.controllers = []; // the registered controllers (setControllers): what a trial's config means
    this.paper = null;
    this.selected = null;
    this.running = null;
    this.refreshing = null;

    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submit();
    });
    this.form.elements.protocol.addEventListener("change", () => this.updateFormFields());
    this.updateFormFields();
    document.getElementById("trial-cancel").addEventListener("click", () => this.cancel());
    this.tbody.addEventListener("click", (ev) => this.onTableClick(ev));

    api("GET", "/api/paper-results")
      .then((p) => {
        this.paper = p;
        this.render();
      })
      .catch((err) => console.warn("paper results unavailable", err));
    this.refresh();
  }

  updateFormFields() {
    const proto = this.form.elements.protocol.value;
    for (const el of this.form.querySelectorAll("[data-for]")) {
      const on = el.dataset.for === proto;
      el.hidden = !on;
      for (const input of el.querySelectorAll("input,select")) input.disabled = !on;
    }
    const dur = this.form.elements.duration_s;
    dur.placeholder = proto === "current" ? "10 (default)" : "default";
  }

  /** Build the TrialRequest from the form. */
  request() {
    const el = this.form.elements;
    const body = { protocol: el.protocol.value };
    if (body.protocol === "conveyor") body.speed_mm_s = Number(el.speed_mm_s.value);
    if (body.protocol === "freehand") body.path = el.path.value;
    const d = el.duration_s.value.trim();
    if (d !== "") body.duration_s = Number(d);
    return body;
  }

  async submit() {
    if (!hasControl()) return;
    const btn = document.getElementById("trial-run");
    btn.disabled = true;
    try {
      const id = decodeTrialCreated(await api("POST", "/api/trials", this.request()));
      this.onInfo(`Trial ${id !== null ? `#${id} ` : ""}started.`);
      await this.refresh();
      if (id !== null) this.select(id, { quiet: true });
    } catch (err) {
      this.onError(err, "Could not start the trial");
    } finally {
      btn.disabled = this.running !== null || !hasControl() || Boolean(btn.dataset.refused);
    }
  }

  async cancel() {
    if (!hasControl()) return;
    try {
      await api("POST", "/api/trials/cancel");
    } catch (err) {
      this.onError(err, "Could not cancel the trial");
    }
  }

  /** This console's rig id (status.rig.id). */
  setRig(id) {
    if (id === this.rigId) return;
    this.rigId = id || null;
    this.render();
  }

  /** The registered controllers (GET /api/controllers): the table and the selected
   * trial's line say what each trial's config ran. */
  setControllers(controllers) {
    this.controllers = controllers || [];
    this.render();
    if (this.selected !== null) this.select(this.selected, { quiet: true });
  }

  /** telemetry/status trial field: {id, protocol, elapsed_s, duration_s} or null */
  setRunning(trial) {
    const prev = this.running;
    this.running = trial && typeof trial === "object" ? trial : null;
    const r = this.running;
    this.runningEl.hidden = !r;
    // a refusal the status gave (no pre-plan, storage: controls.js) outlasts the trial
    const run = document.getElementById("trial-run");
    run.disabled = r !== null || !hasControl() || Boolean(run.dataset.refused);
    document.getElementById("trial-form-note").textContent = r
      ? "A trial is running — cancel it or wait for it to finish."
      : "Needs a loaded pre-plan and an idle robot.";
    if (r) {
      const el = num(r.elapsed_s) ?? 0;
      const dur = num(r.duration_s);
      const p = dur ? Math.min(1, el / dur) : 0;
      this.runningText.textContent =
        r.phase === "homing" ? `Trial #${r.id} — ${r.protocol}: moving to the start pose` : `Trial #${r.id} — ${r.protocol} running`;
      this.progressEl.style.width = `${(p * 100).toFixed(1)}%`;
      this.progressEl.dataset.progress = p.toFixed(3);
      this.progressText.textContent = dur ? `${el.toFixed(1)} / ${dur.toFixed(1)} s` : `${el.toFixed(1)} s`;
    }
    const prevId = prev ? prev.id : null;
    const curId = r ? r.id : null;
    if (prevId !== curId) {
      // a trial started or finished: the list changed
      this.refresh().then(() => {
        if (prevId !== null && this.selected === prevId) this.select(prevId, { quiet: true });
      });
    }
  }

  async refresh() {
    if (this.refreshing) {
      this.again = true; // one more pass once the one in flight is done
      return this.refreshing;
    }
    this.refreshing = (async () => {
      do {
        this.again = false;
        try {
          this.trials = decodeTrialList(await api("GET", "/api/trials"));
          this.render();
        } catch (err) {
          if (err.status !== 0) console.warn("trial list", err);
        }
      } while (this.again);
    })();
    try {
      await this.refreshing;
    } finally {
      this.refreshing = null;
    }
    // the record may be finalised just after the live trial ends: look again shortly
    if (!this.running && this.trials.some((t) => t.status === "running")) {
      clearTimeout(this.settleTimer);
      this.settleTimer = setTimeout(() => this.refresh(), 1000);
    }
    return undefined;
  }

  render() {
    if (!this.trials.length) {
      this.tbody.innerHTML = `<tr class="empty"><td colspan="12">No trials yet${isMonitor() ? "." : " — run one with the form above."}</td></tr>`;
      return;
    }
    const rows = this.trials.map((t) => {
      const ours = ourMetric(t);
      const pub = paperCell(t, this.paper, this.controllers);
      const sm = smoothCells(t);
      const running = t.status === "running";
      const del =
        hasControl() && !running
          ? `<button class="btn-icon btn-del" type="button" data-action="delete" data-id="${esc(t.id)}" title="delete trial #${esc(t.id)}">Delete</button>`
          : "";
      const cut = t.recording_state === "recovered" || t.recording_state === "truncated";
      const cutNote = cut ? " — cut short when the console stopped: it ends about a second before the trial did" : "";
      const mcap = t.recording
        ? `<a href="/api/trials/${encodeURIComponent(t.id)}.mcap" download="trial-${esc(t.id)}.mcap" data-action="mcap" data-testid="trial-mcap" class="${cut ? "cut" : ""}" title="download the recording (camera frames, detections, joints, errors) as MCAP, for Foxglove${cutNote}">MCAP${cut ? "*" : ""}</a>` +
          (isMonitor() ? "" : `<button class="btn-icon btn-replay" type="button" data-action="replay" data-id="${esc(t.id)}" data-testid="trial-replay" title="replay trial #${esc(t.id)} read-only in a new tab">Replay</button>`)
        : "";
      return `<tr data-id="${esc(t.id)}" class="${this.selected === t.id ? "selected" : ""}" tabindex="0">
        <td class="num">${esc(t.id)}</td>
        <td class="nowrap">${createdText(t.created)}</td>
        <td class="nowrap${this.rigId && t.rig_id !== this.rigId ? " other-rig" : ""}" data-col="rig" title="${esc(this.rigId && t.rig_id !== this.rigId ? `another rig's trial (this console runs ${this.rigId})` : "this console's rig")}">${esc(t.rig_id)}</td>
        <td>${esc(paramsText(t))}</td>
        <td class="nowrap">${esc(controllerText(t.config, this.controllers))}</td>
        <td><span class="pill pill-${esc(t.status)}" title="${esc(t.message || "")}">${esc(t.status)}</span></td>
        <td class="num" title="${esc(ours.title)}">${esc(ours.text)}</td>
        <td class="num paper" title="${esc(pub.title)}">${esc(pub.text)}</td>
        <td class="num" data-col="dq-mean" title="${esc(sm.mean.title)}">${esc(sm.mean.text)}</td>
        <td class="num" data-col="dq-p99" title="${esc(sm.p99.title)}">${esc(sm.p99.text)}</td>
        <td class="num${num(t.metrics && t.metrics.filter_clipped_cycles) ? " clipped" : ""}" data-col="clipped" title="${esc(sm.clipped.title)}">${esc(sm.clipped.text)}</td>
        <td class="actions"><a href="/api/trials/${encodeURIComponent(t.id)}.csv" download="trial-${esc(t.id)}.csv" data-action="csv" title="download every recorded cycle as CSV">CSV</a><a href="/api/trials/${encodeURIComponent(t.id)}.json" download="trial-${esc(t.id)}.json" data-action="meta" title="download the CSV's metadata: controller, configuration, protocol, seed, rig, column units">JSON</a>${mcap}${del}</td>
      </tr>`;
    });
    this.tbody.innerHTML = rows.join("");
  }

  onTableClick(ev) {
    const action = ev.target.closest("[data-action]");
    if (action) {
      if (action.dataset.action === "delete") {
        ev.preventDefault();
        this.remove(action.dataset.id);
      } else if (action.dataset.action === "replay") {
        ev.preventDefault();
        this.replay(action.dataset.id);
      }
      return; // CSV / JSON link: let the browser download
    }
    const tr = ev.target.closest("tr[data-id]");
    if (tr) this.select(this.trials.find((t) => String(t.id) === tr.dataset.id)?.id ?? tr.dataset.id);
  }

  /** Open a read-only replay of the trial's recording (a new tab; popups allowed by the click). */
  async replay(id) {
    const tab = window.open("about:blank", "_blank");
    try {
      const res = await api("POST", `/api/trials/${encodeURIComponent(id)}/replay`);
      if (tab) tab.location.href = res.url;
      else window.location.href = res.url;
    } catch (err) {
      if (tab) tab.close();
      this.onError(err, `Could not replay trial #${id}`);
    }
  }

  async remove(id) {
    if (!hasControl()) return;
    if (!window.confirm(`Delete trial #${id} and its recording? This cannot be undone.`)) return;
    try {
      await api("DELETE", `/api/trials/${encodeURIComponent(id)}`);
      if (String(this.selected) === String(id)) {
        this.selected = null;
        this.detailTitle.innerHTML = 'Trial error series <span class="muted">— click a row</span>';
        this.detailMeta.textContent = "";
        this.plot.clear("Click a trial in the table to see its error series.");
      }
      await this.refresh();
    } catch (err) {
      this.onError(err, `Could not delete trial #${id}`);
    }
  }

  async select(id, { quiet = false } = {}) {
    this.selected = id;
    this.render();
    try {
      const t = await api("GET", `/api/trials/${encodeURIComponent(id)}`);
      if (this.selected !== id) return;
      const ours = ourMetric(t);
      const pub = paperCell(t, this.paper, this.controllers);
      this.detailTitle.innerHTML = `Trial #${esc(t.id)} <span class="muted">— ${esc(paramsText(t))}, ${esc(controllerText(t.config, this.controllers))}</span>`;
      this.detailMeta.innerHTML =
        `${esc(t.status)} · ${num(t.n_samples) ?? "?"} cycles · ${num(t.duration_s) !== null ? t.duration_s.toFixed(1) : "?"} s` +
        ` · ours <b>${esc(ours.text)}</b> mm <span class="muted">(${esc(ours.title)})</span>` +
        ` · paper <b>${esc(pub.text)}</b>${pub.text !== "—" ? " mm" : ""} <span class="muted">(${esc(pub.title)})</span>` +
        smoothText(t.metrics || {});
      if (t.series && Array.isArray(t.series.t) && t.series.t.length) this.plot.show(t.series);
      else this.plot.clear(t.status === "running" ? "Recording… the series appears when the trial finishes." : "This trial has no recorded series.");
    } catch (err) {
      if (!quiet) this.onError(err, `Could not load trial #${id}`);
    }
  }
}
