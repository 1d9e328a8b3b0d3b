// One camera view's pixels: the newest frame decoded and drawn with its overlays (disc,
// ring, target s*, error arrow, plan, pending click, epipolar line), and a count of what
// was drawn. It runs in js/camera-worker.js on the canvas the page transferred to it (an
// OffscreenCanvas: the page's main thread, busy with the plots, the panels and their
// layout, never holds a frame back), or on the page's own canvas where the browser
// cannot transfer one. No DOM: the page shows the tags and the rates it reports.

export const COLORS = {
  disc: "#22d3ee",
  ring: "#f472b6",
  star: "#facc15",
  err: "#fb923c",
  s: "#22d3ee",
  epi: "#a3e635",
  pending: "#ffffff",
  plan: "#c084fc",
};

const decoder = new TextDecoder();

/** Parse one binary camera message: 4-byte big-endian length, JSON metadata, JPEG. */
export function parseFrame(buf) {
  const view = new DataView(buf);
  const n = view.getUint32(0, false);
  const meta = JSON.parse(decoder.decode(new Uint8Array(buf, 4, n)));
  const jpeg = new Blob([new Uint8Array(buf, 4 + n)], { type: "image/jpeg" });
  return { meta, jpeg };
}

/**
 * Clip the line a·u + b·v + c = 0 to the image rectangle (pixel centres at integers, so
 * the visible area spans [-0.5, w-0.5] × [-0.5, h-0.5]). Returns [[u0,v0],[u1,v1]] or null.
 */
export function clipLine([a, b, c], w, h) {
  const lo = -0.5;
  const uMax = w - 0.5;
  const vMax = h - 0.5;
  const pts = [];
  const eps = 1e-9;
  if (Math.abs(b) > eps) {
    for (const u of [lo, uMax]) {
      const v = -(a * u + c) / b;
      if (v >= lo - 1e-6 && v <= vMax + 1e-6) pts.push([u, v]);
    }
  }
  if (Math.abs(a) > eps) {
    for (const v of [lo, vMax]) {
      const u = -(b * v + c) / a;
      if (u >= lo - 1e-6 && u <= uMax + 1e-6) pts.push([u, v]);
    }
  }
  if (pts.length < 2) return null;
  // farthest pair (corners can produce duplicates)
  let best = null;
  let bestD = -1;
  for (let i = 0; i < pts.length; i++) {
    for (let j = i + 1; j < pts.length; j++) {
      const d = (pts[i][0] - pts[j][0]) ** 2 + (pts[i][1] - pts[j][1]) ** 2;
      if (d > bestD) {
        bestD = d;
        best = [pts[i], pts[j]];
      }
    }
  }
  return bestD > 1e-6 ? best : null;
}

/**
 * The camera's frame rate from the frames' own metadata, not from when they reached the
 * browser (queued messages arrive in bursts): (newest seq − oldest seq) over (newest
 * capture time − oldest capture time), for the frames captured within ``windowS`` of the
 * newest. A sequence number that goes back (a restarted server) starts the window anew.
 *
 * @param {{seq: number, t: number}[]} frames in arrival order; t: capture time, s
 * @param {number} windowS
 * @returns {number | null} frames per second, or null with fewer than two frames
 */
export function sourceFps(frames, windowS = 2) {
  let start = 0;
  for (let i = 1; i < frames.length; i++) if (!(frames[i].seq > frames[i - 1].seq)) start = i;
  const run = frames.slice(start).filter((f) => Number.isFinite(f.seq) && Number.isFinite(f.t));
  if (run.length < 2) return null;
  const last = run[run.length - 1];
  const first = run.find((f) => last.t - f.t <= windowS);
  const dt = last.t - first.t;
  return dt > 0 ? (last.seq - first.seq) / dt : null;
}

/**
 * The rate at which frames were drawn: the distinct frames drawn within ``windowMs``
 * before ``now``, over that window.
 *
 * @param {number[]} times when each frame was drawn, ms
 * @param {number} now ms, on the same clock
 * @param {number} windowMs
 * @returns {number} frames per second (0 without any)
 */
export function drawnFps(times, now, windowMs = 2000) {
  const n = times.filter((t) => t <= now && now - t < windowMs).length;
  return (1000 * n) / windowMs;
}

const isPt = (p) => Array.isArray(p) && p.length >= 2 && Number.isFinite(p[0]) && Number.isFinite(p[1]);

// decodes in flight at once: a second one starts while the first finishes, so a decode's
// latency does not cap the rate at 1 / latency
const MAX_DECODES = 2;
// A frame is drawn as soon as it is decoded (changes that come together coalesced in one
// task), not at the next animation frame: a worker's animation frames follow the
// compositor's, which a loaded machine (or the 3D view's software WebGL in the GPU
// process) slows to half the camera's rate. The canvas commits each drawing; the
// compositor shows the newest.
const nextTick = (fn) => setTimeout(fn, 0);

export class FrameRenderer {
  /**
   * @param {HTMLCanvasElement | OffscreenCanvas} canvas
   * @param {{onDrawn?: (meta: object, tags: string[][]) => void}} opts called after a new
   *   frame was drawn, with its metadata and the tags its markers call for
   */
  constructor(canvas, { onDrawn } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.onDrawn = onDrawn || (() => {});
    this.frames = 0; // messages received
    this.drawn = 0; // distinct frames drawn
    this.received = []; // {seq, t (capture, s), at (ms)} of the frames received in the last 2 s
    this.drawnAt = []; // when each of the last frames was drawn, ms
    this.arrivals = 0; // order of arrival: a decode that finishes late never replaces a newer frame
    this.inflight = 0;
    this.waiting = null; // the newest message not yet decoding
    this.decoded = null; // {bmp, meta, order}: decoded, not drawn yet
    this.shownOrder = -1;
    this.bitmap = null;
    this.meta = null;
    this.overlay = { pending: null, epipolar: null, hover: null, clickable: false, k: 1 };
    this.queued = false;
    this.requestDraw();
  }

  /** One binary WebSocket message. */
  receive(buf) {
    if (!(buf instanceof ArrayBuffer) || buf.byteLength < 4) return;
    this.frames += 1;
    let frame;
    try {
      frame = parseFrame(buf);
    } catch (err) {
      console.warn("camera: bad frame", err);
      return;
    }
    this.arrivals += 1;
    frame.order = this.arrivals;
    this.noteReceived(frame.meta);
    if (this.inflight < MAX_DECODES) this.decode(frame);
    else this.waiting = frame; // an older one waiting is dropped
  }

  async decode(frame) {
    this.inflight += 1;
    let bmp = null;
    try {
      bmp = await createImageBitmap(frame.jpeg);
    } catch (err) {
      console.warn("camera: JPEG decode failed", err);
    }
    this.inflight -= 1;
    const newest = this.decoded ? this.decoded.order : this.shownOrder;
    if (bmp && frame.order > newest) {
      if (this.decoded) this.decoded.bmp.close();
      this.decoded = { bmp, meta: frame.meta, order: frame.order };
      this.requestDraw();
    } else if (bmp) bmp.close();
    if (this.waiting && this.inflight < MAX_DECODES) {
      const next = this.waiting;
      this.waiting = null;
      this.decode(next);
    }
  }

  /** Remember a frame's own sequence number and capture time (the camera's rate). */
  noteReceived(meta) {
    const t = Number.isFinite(meta.captured_at) ? meta.captured_at : meta.t;
    if (!Number.isFinite(meta.seq) || !Number.isFinite(t)) return;
    this.received.push({ seq: meta.seq, t, at: performance.now() });
    while (this.received.length > 2 && t - this.received[0].t > 2) this.received.shift();
  }

  /** The stream went down: the rates start again with the next frames. */
  disconnected() {
    this.received = [];
    this.drawnAt = [];
  }

  /** What the view shows besides the frame: {pending, epipolar, hover, clickable, k (image px per CSS px)}. */
  setOverlay(overlay) {
    this.overlay = { ...this.overlay, ...overlay };
    this.requestDraw();
  }

  /** The rates and counts the page's badge shows. */
  stats() {
    const now = performance.now();
    while (this.drawnAt.length && now - this.drawnAt[0] > 2000) this.drawnAt.shift();
    const last = this.received[this.received.length - 1];
    const first = this.received[0];
    return {
      frames: this.frames,
      drawn: this.drawn,
      drawnFps: drawnFps(this.drawnAt, now),
      cameraFps: sourceFps(this.received),
      // the frames the camera sent in the window, and how many of them this view drew
      span: last && first ? last.seq - first.seq + 1 : 0,
      drawnInWindow: this.drawnAt.length,
      lastAgeMs: last ? now - last.at : null,
    };
  }

  requestDraw() {
    if (this.queued) return;
    this.queued = true;
    nextTick(() => {
      this.queued = false;
      this.draw();
    });
  }

  draw() {
    const fresh = this.decoded;
    if (fresh) {
      this.decoded = null;
      if (this.bitmap) this.bitmap.close();
      this.bitmap = fresh.bmp;
      this.meta = fresh.meta;
      this.shownOrder = fresh.order;
    }
    const tags = this.render();
    if (fresh) {
      this.drawn += 1;
      this.drawnAt.push(performance.now());
      this.onDrawn(fresh.meta, tags);
    }
  }

  /** Draw the frame and its overlays; returns the tags ([class, text]) of its markers. */
  render() {
    const meta = this.meta;
    const w = (meta && meta.width) || (this.bitmap && this.bitmap.width) || this.canvas.width || 640;
    const h = (meta && meta.height) || (this.bitmap && this.bitmap.height) || this.canvas.height || 480;
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    const ctx = this.ctx;
    const o = this.overlay;
    const k = o.k > 0 ? o.k : 1; // line widths constant in CSS pixels whatever the scaling
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#05070a";
    ctx.fillRect(0, 0, w, h);
    if (this.bitmap) ctx.drawImage(this.bitmap, 0, 0, w, h);
    // image pixel (u, v) has its centre at canvas (u + 0.5, v + 0.5)
    ctx.setTransform(1, 0, 0, 1, 0.5, 0.5);

    if (o.epipolar) this.drawEpipolar(o.epipolar, w, h, k);
    const tags = [];
    if (meta) {
      this.drawMarker(meta.ring, 22, COLORS.ring, "ring", k, tags);
      this.drawMarker(meta.disc, 13, COLORS.disc, "disc", k, tags);
      if (isPt(meta.s_star)) this.drawCrosshair(meta.s_star, k);
      if (isPt(meta.s) && isPt(meta.s_star)) this.drawArrow(meta.s, meta.s_star, k);
      if (isPt(meta.s)) this.drawDot(meta.s, COLORS.s, k);
      if (isPt(meta.plan_uv)) this.drawDiamond(meta.plan_uv, k);
    }
    if (o.pending) this.drawPending(o.pending, k);
    if (o.hover && o.clickable) this.drawHover(o.hover, k);
    return tags;
  }

  drawMarker(m, r, color, name, k, tags) {
    if (!m) return;
    const ctx = this.ctx;
    const status = m.status || "found";
    if (status === "lost") tags.push([`tag-lost tag-${name}`, `${name} lost`]);
    else if (status === "occluded") tags.push([`tag-occl tag-${name}`, `${name} occluded`]);
    if (!isPt(m.uv)) return;
    const [u, v] = m.uv;
    ctx.save();
    ctx.strokeStyle = color;
    ctx.lineWidth = 2 * k;
    ctx.globalAlpha = status === "found" ? 1 : 0.75;
    if (status !== "found") ctx.setLineDash([5 * k, 4 * k]);
    ctx.beginPath();
    ctx.arc(u, v, r, 0, Math.PI * 2);
    ctx.stroke();
    if (status === "lost") {
      ctx.setLineDash([]);
      this.label(`${name}?`, u + r + 3 * k, v - r, color, k);
    }
    ctx.restore();
  }

  /** The intercept plan's meeting point: where the planner means to meet the target. */
  drawDiamond([u, v], k) {
    const ctx = this.ctx;
    const r = 7 * k;
    ctx.save();
    ctx.beginPath();
    ctx.moveTo(u, v - r);
    ctx.lineTo(u + r, v);
    ctx.lineTo(u, v + r);
    ctx.lineTo(u - r, v);
    ctx.closePath();
    ctx.strokeStyle = "rgba(0,0,0,0.7)"; // a dark outline, then the colour on the same path
    ctx.lineWidth = 4 * k;
    ctx.stroke();
    ctx.strokeStyle = COLORS.plan;
    ctx.lineWidth = 2 * k;
    ctx.stroke();
    ctx.restore();
  }

  drawCrosshair([u, v], k) {
    const ctx = this.ctx;
    const r = 12 * k;
    const gap = 4 * k;
    ctx.save();
    ctx.strokeStyle = "rgba(0,0,0,0.7)";
    ctx.lineWidth = 4 * k;
    this.crossPath(u, v, r, gap);
    ctx.stroke();
    ctx.strokeStyle = COLORS.star;
    ctx.lineWidth = 2 * k;
    this.crossPath(u, v, r, gap);
    ctx.stroke();
    ctx.restore();
  }

  crossPath(u, v, r, gap) {
    const ctx = this.ctx;
    ctx.beginPath();
    ctx.moveTo(u - r, v);
    ctx.lineTo(u - gap, v);
    ctx.moveTo(u + gap, v);
    ctx.lineTo(u + r, v);
    ctx.moveTo(u, v - r);
    ctx.lineTo(u, v - gap);
    ctx.moveTo(u, v + gap);
    ctx.lineTo(u, v + r);
  }

  drawArrow([u0, v0], [u1, v1], k) {
    const du = u1 - u0;
    const dv = v1 - v0;
    const len = Math.hypot(du, dv);
    if (len < 1.5) return; // within ~1 px: nothing useful to draw
    const ctx = this.ctx;
    const head = Math.min(10 * k, len * 0.5);
    const ang = Math.atan2(dv, du);
    ctx.save();
    ctx.strokeStyle = COLORS.err;
    ctx.fillStyle = COLORS.err;
    ctx.lineWidth = 2 * k;
    ctx.beginPath();
    ctx.moveTo(u0, v0);
    ctx.lineTo(u1 - Math.cos(ang) * head * 0.8, v1 - Math.sin(ang) * head * 0.8);
    ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(u1, v1);
    ctx.lineTo(u1 - head * Math.cos(ang - 0.45), v1 - head * Math.sin(ang - 0.45));
    ctx.lineTo(u1 - head * Math.cos(ang + 0.45), v1 - head * Math.sin(ang + 0.45));
    ctx.closePath();
    ctx.fill();
    ctx.restore();
  }

  drawDot([u, v], color, k) {
    const ctx = this.ctx;
    ctx.save();
    ctx.fillStyle = color;
    ctx.beginPath();
    ctx.arc(u, v, 2.5 * k, 0, Math.PI * 2);
    ctx.fill();
    ctx.restore();
  }

  drawEpipolar(line, w, h, k) {
    const seg = clipLine(line, w, h);
    if (!seg) return;
    const ctx = this.ctx;
    ctx.save();
    ctx.strokeStyle = "rgba(0,0,0,0.6)";
    ctx.lineWidth = 4 * k;
    ctx.beginPath();
    ctx.moveTo(seg[0][0], seg[0][1]);
    ctx.lineTo(seg[1][0], seg[1][1]);
    ctx.stroke();
    ctx.strokeStyle = COLORS.epi;
    ctx.lineWidth = 2 * k;
    ctx.setLineDash([8 * k, 5 * k]);
    ctx.stroke();
    ctx.restore();
  }

  drawPending({ u, v }, k) {
    const ctx = this.ctx;
    const r = 8 * k;
    ctx.save();
    ctx.lineWidth = 2 * k;
    ctx.strokeStyle = "rgba(0,0,0,0.7)";
    ctx.beginPath();
    ctx.arc(u, v, r, 0, Math.PI * 2);
    ctx.stroke();
    ctx.strokeStyle = COLORS.pending;
    ctx.lineWidth = 1.5 * k;
    ctx.beginPath();
    ctx.arc(u, v, r, 0, Math.PI * 2);
    ctx.moveTo(u - r * 1.6, v);
    ctx.lineTo(u + r * 1.6, v);
    ctx.moveTo(u, v - r * 1.6);
    ctx.lineTo(u, v + r * 1.6);
    ctx.stroke();
    this.label("click 1", u + r + 4 * k, v - r, COLORS.pending, k);
    ctx.restore();
  }

  drawHover({ u, v }, k) {
    const ctx = this.ctx;
    ctx.save();
    ctx.strokeStyle = "rgba(255,255,255,0.35)";
    ctx.lineWidth = 1 * k;
    ctx.beginPath();
    ctx.arc(u, v, 6 * k, 0, Math.PI * 2);
    ctx.stroke();
    ctx.restore();
  }

  label(text, x, y, color, k) {
    const ctx = this.ctx;
    ctx.save();
    ctx.setLineDash([]);
    ctx.font = `${Math.round(12 * k)}px system-ui, sans-serif`;
    ctx.textBaseline = "middle";
    const tw = ctx.measureText(text).width;
    ctx.fillStyle = "rgba(0,0,0,0.65)";
    ctx.fillRect(x - 3 * k, y - 9 * k, tw + 6 * k, 18 * k);
    ctx.fillStyle = color;
    ctx.fillText(text, x, y);
    ctx.restore();
  }
}
