// Live uPlot charts fed from telemetry: a bounded ring buffer, redrawn at ≤ 10 Hz.

const uPlot = window.uPlot;

const AXIS = {
  stroke: "#9aa7b8",
  grid: { stroke: "rgba(255,255,255,0.07)", width: 1 },
  ticks: { stroke: "rgba(255,255,255,0.12)", width: 1 },
  font: "11px system-ui, sans-serif",
  labelFont: "11px system-ui, sans-serif",
};

/** one colour per camera, in order (repeating past the last) */
export const CAMERA_COLORS = ["#38bdf8", "#f472b6", "#a78bfa", "#34d399", "#fbbf24", "#f87171"];
export const cameraColor = (i) => CAMERA_COLORS[i % CAMERA_COLORS.length];

export const SERIES_COLORS = {
  ref: "rgba(250,204,21,0.7)",
  true: "#4ade80",
  vms: "#fb923c",
  step: "#e2e8f0",
  clip: "#f87171",
};

/** Fixed-capacity ring buffer of rows of numbers (null allowed). */
class Ring {
  constructor(cols, capacity) {
    this.cols = cols;
    this.cap = capacity;
    this.data = Array.from({ length: cols }, () => new Array(capacity).fill(null));
    this.start = 0;
    this.len = 0;
  }

  push(row) {
    const idx = (this.start + this.len) % this.cap;
    for (let c = 0; c < this.cols; c++) this.data[c][idx] = row[c];
    if (this.len < this.cap) this.len += 1;
    else this.start = (this.start + 1) % this.cap;
  }

  clear() {
    this.start = 0;
    this.len = 0;
  }

  /** columns in order, only rows with x >= xMin */
  columns(xMin) {
    const out = Array.from({ length: this.cols }, () => []);
    for (let i = 0; i < this.len; i++) {
      const idx = (this.start + i) % this.cap;
      if (this.data[0][idx] < xMin) continue;
      for (let c = 0; c < this.cols; c++) out[c].push(this.data[c][idx]);
    }
    return out;
  }

  lastX() {
    return this.len ? this.data[0][(this.start + this.len - 1) % this.cap] : null;
  }
}

function sizeOf(el, height) {
  const w = Math.max(200, Math.floor(el.clientWidth));
  return { width: w, height };
}

/** Keep a chart sized to its container. */
export function autosize(plot, el, height) {
  const ro = new ResizeObserver(() => {
    const s = sizeOf(el, height);
    if (s.width !== plot.width || s.height !== plot.height) plot.setSize(s);
  });
  ro.observe(el);
  return ro;
}

/** log10 y scale spanning at least [lo, hi] (whole decades), so 1 px and 100 px both read */
function logScale(lo, hi) {
  return {
    distr: 3,
    log: 10,
    range: (u, min, max) => {
      const a = Number.isFinite(min) && min > 0 ? Math.min(lo, min) : lo;
      const b = Number.isFinite(max) && max > 0 ? Math.max(hi, max) : hi;
      return uPlot.rangeLog(a, b, 10, true);
    },
  };
}

/** tick labels on a log axis: decades only */
function decadeValues(u, splits) {
  return splits.map((v) => {
    if (v == null || !(v > 0)) return "";
    const l = Math.log10(v);
    if (Math.abs(l - Math.round(l)) > 1e-6) return "";
    return v >= 1 ? String(Math.round(v)) : String(Number(v.toPrecision(1)));
  });
}

/** ticks and grid lines of a log axis: decades only */
function decadeFilter(u, splits) {
  return splits.map((v) => (v > 0 && Math.abs(Math.log10(v) - Math.round(Math.log10(v))) < 1e-6 ? v : null));
}

const LOG_AXIS = {
  values: decadeValues,
  filter: decadeFilter,
  grid: { ...AXIS.grid, filter: decadeFilter },
  ticks: { ...AXIS.ticks, filter: decadeFilter },
};

/** a log axis cannot show 0: clamp to a floor */
const FLOOR = 1e-3;
const pos = (v) => (v === null ? null : Math.max(FLOOR, v));

/** a small positive figure that spans decades, to 2 significant digits */
function fmtSmall(v) {
  if (v == null || !Number.isFinite(v)) return "—";
  return v >= 10 ? v.toFixed(0) : v.toPrecision(2);
}

function fmt(v, d = 2) {
  if (v == null || !Number.isFinite(v)) return "—";
  return d === 2 && Math.abs(v) < 0.1 ? v.toFixed(3) : v.toFixed(d);
}

/** The steps shown: their median and largest, the clip threshold, the clipped cycles
 * (null when the window holds no step: a recording made before steps were sent). */
function stepSummary(dq, clip, clipped, windowS) {
  const xs = dq.filter((v) => v !== null).sort((a, b) => a - b);
  if (!xs.length) return null;
  const lastClip = clip.filter((v) => v !== null).pop();
  return {
    median: xs[Math.floor(xs.length / 2)],
    max: xs[xs.length - 1],
    clip: lastClip ?? null,
    clipped: clipped.filter((v) => v !== null).length,
    n: xs.length,
    windowS,
  };
}

/** The loop's states in which it servos onto a target: the only cycles whose errors the
 * plots draw. Outside them (idle, a pre-plan, homing, jogging, a stop) an error is that
 * of a target the robot is not moving to: after a trial, the target back on its stand,
 * some 100 px and mm away, which would read as a divergence. Those cycles are gaps. */
export const SERVOING = new Set(["approaching", "holding", "tracking", "lost"]);

/**
 * One telemetry message as a row of the plots: t, |e| per camera (px), the 3D errors
 * true and VMS (mm), the command's step |Δq̇|, its clip threshold and the clipped step
 * (rad/s). The errors are null (a gap) where the loop does not servo (SERVOING); the
 * command's steps are drawn whatever the state. Null: a message without a time.
 */
export function plotRow(tel, nCameras) {
  const t = tel.t;
  if (!Number.isFinite(t)) return null;
  const servoing = SERVOING.has(tel.state);
  const cams = Array.isArray(tel.cameras) ? tel.cameras : [];
  const en = (i) => (servoing && cams[i] && Number.isFinite(cams[i].e_norm) ? cams[i].e_norm : null);
  const e3 = tel.err_3d_mm || {};
  const num = (v) => (Number.isFinite(v) ? v : null);
  const mm = (v) => (servoing ? pos(num(v)) : null);
  const es = Array.from({ length: nCameras }, (_, c) => pos(en(c)));
  // the step of the sent command (absent in recordings made before it was sent)
  const dq = num(tel.dq_rad_s);
  const clip = num(tel.dq_clip_rad_s);
  const clipped = tel.accel_limited === true && dq !== null ? pos(dq) : null;
  return [t, ...es, mm(e3.true), mm(e3.vms), dq, clip, clipped];
}

export class LivePlots {
  constructor({ windowS = 20, capacity = 4096, nCameras = 2, onSteps = null } = {}) {
    this.windowS = windowS;
    this.onSteps = onSteps;
    this.nCameras = nCameras;
    // t, e per camera, true, vms, the command's step |Δq̇|, the clip threshold, clipped
    this.ring = new Ring(6 + nCameras, capacity);
    this.dirty = false;
    this.lastT = null;

    const epxEl = document.getElementById("plot-epx");
    const emmEl = document.getElementById("plot-emm");
    const dqEl = document.getElementById("plot-dq");
    const height = 170;
    const xAxis = { ...AXIS, label: "t (s)", labelSize: 16, size: 36 };
    const cursor = { drag: { x: false, y: false }, points: { size: 5 } };
    // a fixed window ending at the newest sample
    const xScale = { time: false, range: (u, min, max) => [max - this.windowS, max] };

    this.epx = new uPlot(
      {
        ...sizeOf(epxEl, height),
        cursor,
        legend: { live: true },
        scales: { x: xScale, y: logScale(0.1, 10) },
        axes: [xAxis, { ...AXIS, label: "px (log)", labelSize: 16, size: 44, ...LOG_AXIS }],
        series: [
          { label: "t", value: (u, v) => fmt(v, 1) },
          ...Array.from({ length: nCameras }, (_, c) => ({
            label: `cam ${c}`,
            stroke: cameraColor(c),
            width: 1.5,
            spanGaps: false,
            value: (u, v) => fmt(v),
          })),
          { label: "1 px", stroke: SERIES_COLORS.ref, width: 1, dash: [4, 4], points: { show: false }, value: () => "" },
        ],
      },
      Array.from({ length: nCameras + 2 }, () => []),
      epxEl,
    );
    autosize(this.epx, epxEl, height);

    this.emm = new uPlot(
      {
        ...sizeOf(emmEl, height),
        cursor,
        scales: { x: xScale, y: logScale(0.1, 10) },
        axes: [xAxis, { ...AXIS, label: "mm (log)", labelSize: 16, size: 44, ...LOG_AXIS }],
        series: [
          { label: "t", value: (u, v) => fmt(v, 1) },
          { label: "true (sim)", stroke: SERIES_COLORS.true, width: 1.5, spanGaps: false, value: (u, v) => fmt(v) },
          { label: "VMS", stroke: SERIES_COLORS.vms, width: 1.5, spanGaps: false, value: (u, v) => fmt(v) },
        ],
      },
      [[], [], []],
      emmEl,
    );
    autosize(this.emm, emmEl, height);

    // the command's step per cycle: a chattering controller's steps climb towards the
    // line where the safety filter's acceleration limit clips them (red dots: clipped)
    this.dq = new uPlot(
      {
        ...sizeOf(dqEl, height),
        cursor,
        scales: { x: xScale, y: logScale(1e-3, 1) },
        axes: [xAxis, { ...AXIS, label: "rad/s (log)", labelSize: 16, size: 44, ...LOG_AXIS }],
        series: [
          { label: "t", value: (u, v) => fmt(v, 1) },
          { label: "|Δq̇|", stroke: SERIES_COLORS.step, width: 1.25, spanGaps: false, value: (u, v) => fmtSmall(v) },
          {
            label: "limit a_max·T",
            stroke: SERIES_COLORS.clip,
            width: 1.25,
            dash: [6, 4],
            points: { show: false },
            value: (u, v) => fmtSmall(v),
          },
          {
            label: "clipped",
            stroke: SERIES_COLORS.clip,
            fill: SERIES_COLORS.clip,
            width: 0,
            paths: () => null,
            points: { show: true, size: 6, fill: SERIES_COLORS.clip, stroke: SERIES_COLORS.clip },
            value: (u, v) => (v == null ? "" : "yes"),
          },
        ],
      },
      [[], [], [], []],
      dqEl,
    );
    autosize(this.dq, dqEl, height);

    setInterval(() => this.flush(), 100);
  }

  push(tel) {
    const row = plotRow(tel, this.nCameras);
    if (!row) return;
    const t = row[0];
    if (this.lastT !== null && t < this.lastT - 1) this.ring.clear(); // clock restarted
    this.lastT = t;
    this.ring.push(row);
    this.dirty = true;
  }

  /** Forget every sample (a replay seek refills the window). */
  reset() {
    this.ring.clear();
    this.lastT = null;
    this.epx.setData(Array.from({ length: this.nCameras + 2 }, () => []));
    this.emm.setData([[], [], []]);
    this.dq.setData([[], [], [], []]);
    this.epx.root.parentElement.dataset.points = "0";
    this.dq.root.parentElement.dataset.points = "0";
  }

  flush() {
    if (!this.dirty) return;
    this.dirty = false;
    const last = this.ring.lastX();
    if (last === null) return;
    const xMin = last - this.windowS;
    const [t, ...rest] = this.ring.columns(xMin);
    const es = rest.slice(0, this.nCameras);
    const [tr, vms, dq, clip, clipped] = rest.slice(this.nCameras);
    const ref = t.map(() => 1);
    this.epx.setData([t, ...es, ref]);
    this.emm.setData([t, tr, vms]);
    this.dq.setData([t, dq.map(pos), clip, clipped]);
    this.epx.root.parentElement.dataset.points = String(t.length); // samples shown
    const dqEl = this.dq.root.parentElement;
    dqEl.dataset.points = String(dq.filter((v) => v !== null).length);
    dqEl.dataset.clipped = String(clipped.filter((v) => v !== null).length);
    if (this.onSteps) this.onSteps(stepSummary(dq, clip, clipped, this.windowS));
  }
}

/** A chart of one recorded trial's series (GET /api/trials/{id} → series). */
export class TrialPlot {
  constructor(el) {
    this.el = el;
    this.plot = null;
    this.height = 240;
  }

  show(series) {
    const t = (series && series.t) || [];
    const ePx = (series && series.e_px) || [];
    const cols = [t];
    const defs = [{ label: "t", value: (u, v) => fmt(v, 2) }];
    // e_px: one value per sample, or a per-camera pair per sample
    if (ePx.length && Array.isArray(ePx[0])) {
      const nCam = ePx[0].length;
      for (let c = 0; c < nCam; c++) {
        cols.push(ePx.map((r) => (r && Number.isFinite(r[c]) ? pos(r[c]) : null)));
        defs.push({ label: `|e| cam ${c} px`, stroke: cameraColor(c), width: 1.5, scale: "px", value: (u, v) => fmt(v) });
      }
    } else {
      cols.push(ePx.map((v) => (Number.isFinite(v) ? pos(v) : null)));
      defs.push({ label: "max |e| coord px", stroke: cameraColor(0), width: 1.5, scale: "px", value: (u, v) => fmt(v) });
    }
    const mm = (k) => ((series && series[k]) || []).map((v) => (Number.isFinite(v) ? pos(v) : null));
    cols.push(mm("err_true_mm"));
    defs.push({ label: "true mm", stroke: SERIES_COLORS.true, width: 1.5, scale: "mm", value: (u, v) => fmt(v) });
    cols.push(mm("err_vms_mm"));
    defs.push({ label: "VMS mm", stroke: SERIES_COLORS.vms, width: 1.5, scale: "mm", value: (u, v) => fmt(v) });
    for (let i = 1; i < cols.length; i++) while (cols[i].length < t.length) cols[i].push(null);

    this.destroy();
    this.el.innerHTML = "";
    this.plot = new uPlot(
      {
        ...sizeOf(this.el, this.height),
        cursor: { drag: { x: true, y: false } },
        scales: { x: { time: false }, px: logScale(0.1, 10), mm: logScale(0.1, 10) },
        axes: [
          { ...AXIS, label: "t (s)", labelSize: 16, size: 36 },
          { ...AXIS, scale: "px", label: "px (log)", labelSize: 16, size: 44, ...LOG_AXIS },
          { ...AXIS, scale: "mm", label: "mm (log)", labelSize: 16, size: 44, side: 1, ...LOG_AXIS, grid: { show: false } },
        ],
        series: defs,
      },
      cols,
      this.el,
    );
    this.ro = autosize(this.plot, this.el, this.height);
  }

  destroy() {
    if (this.ro) this.ro.disconnect();
    this.ro = null;
    if (this.plot) this.plot.destroy();
    this.plot = null;
  }

  clear(note) {
    this.destroy();
    this.el.innerHTML = note ? `<div class="plot-empty">${note}</div>` : "";
  }
}
