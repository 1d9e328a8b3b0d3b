// One camera view: binary frames from /ws/camera/{i}, drawn newest-only on a canvas,
// with overlays (disc, ring, target s*, error arrow, pending click, epipolar line).

const COLORS = {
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

/** Build camera ``index``'s panel (canvas, caption, badges) at the end of ``container``. */
export function createCameraPanel(container, index, info = {}) {
  const id = `cam${index}`;
  const fig = document.createElement("figure");
  fig.className = "cam";
  fig.id = `${id}-wrap`;
  fig.innerHTML = `
    <figcaption class="cam-head">
      <span class="cam-title">Camera ${index}</span>
      <span id="${id}-info" class="cam-info muted small"></span>
    </figcaption>
    <div class="cam-stage">
      <canvas id="${id}" width="${info.width || 640}" height="${info.height || 480}" data-testid="${id}"></canvas>
      <div class="cam-tags" id="${id}-tags"></div>
      <div class="cam-caption">
        <span id="${id}-fps" class="cam-fps" data-frames="0" data-fps="" data-testid="${id}-fps">— fps</span>
        <span class="sep">·</span>
        <span id="${id}-enorm" class="cam-enorm">|e| — px</span>
      </div>
      <div class="cam-nosignal" id="${id}-nosignal">no signal — connecting…</div>
    </div>`;
  if (info.id) fig.querySelector(".cam-title").title = String(info.id);
  container.appendChild(fig);
  return fig;
}

const isPt = (p) => Array.isArray(p) && p.length >= 2 && Number.isFinite(p[0]) && Number.isFinite(p[1]);

export class CameraView {
  /**
   * @param {number} index camera index
   * @param {{onClick?: (i:number, u:number, v:number) => void}} opts
   */
  constructor(index, { onClick } = {}) {
    this.index = index;
    this.canvas = document.getElementById(`cam${index}`);
    this.ctx = this.canvas.getContext("2d");
    this.fpsEl = document.getElementById(`cam${index}-fps`);
    this.enormEl = document.getElementById(`cam${index}-enorm`);
    this.tagsEl = document.getElementById(`cam${index}-tags`);
    this.infoEl = document.getElementById(`cam${index}-info`);
    this.noSignalEl = document.getElementById(`cam${index}-nosignal`);
    this.onClick = onClick;
    this.clickable = false;

    this.frames = 0;
    this.received = []; // {seq, t (capture, s), at (arrival, ms)} of the last frames
    this.meta = null;
    this.bitmap = null;
    this.latest = null; // newest undecoded message
    this.decoding = false;
    this.renderQueued = false;
    this.connected = false;

    this.pending = null; // {u, v} the first click (this camera)
    this.epipolar = null; // [a, b, c] the line to show (this camera)
    this.eNorm = null; // from telemetry

    this.canvas.addEventListener("click", (ev) => this.handleClick(ev));
    this.canvas.addEventListener("mousemove", (ev) => this.handleMove(ev));
    this.canvas.addEventListener("mouseleave", () => {
      this.hover = null;
      this.scheduleRender();
    });
    setInterval(() => this.updateFps(), 500);
    this.scheduleRender();
  }

  setConnected(on) {
    this.connected = on;
    this.canvas.classList.toggle("stale", !on);
    this.noSignalEl.textContent = on ? "waiting for frames…" : "no signal — reconnecting…";
    this.noSignalEl.hidden = on && this.bitmap !== null;
    if (!on) {
      this.received = [];
      this.updateFps();
    }
  }

  setClickable(on) {
    this.clickable = on;
    this.canvas.classList.toggle("clickable", on);
    this.canvas.title = on ? "click to set the target point in this camera" : "";
  }

  /** One binary WebSocket message. */
  handleMessage(buf) {
    if (!(buf instanceof ArrayBuffer) || buf.byteLength < 4) return;
    this.frames += 1;
    this.fpsEl.dataset.frames = String(this.frames);
    this.latest = buf;
    if (!this.decoding) this.decodeLatest();
  }

  async decodeLatest() {
    this.decoding = true;
    try {
      while (this.latest) {
        const buf = this.latest;
        this.latest = null;
        let frame;
        try {
          frame = parseFrame(buf);
        } catch (err) {
          console.warn(`camera ${this.index}: bad frame`, err);
          continue;
        }
        let bmp;
        try {
          bmp = await createImageBitmap(frame.jpeg);
        } catch (err) {
          console.warn(`camera ${this.index}: JPEG decode failed`, err);
          continue;
        }
        if (this.bitmap) this.bitmap.close();
        this.bitmap = bmp;
        this.meta = frame.meta;
        this.noteFrame(frame.meta);
        this.noSignalEl.hidden = true;
        this.scheduleRender();
      }
    } finally {
      this.decoding = false;
    }
  }

  /** Remember a frame's own sequence number and capture time (for the fps badge). */
  noteFrame(meta) {
    const t = Number.isFinite(meta.captured_at) ? meta.captured_at : meta.t;
    if (!Number.isFinite(meta.seq) || !Number.isFinite(t)) return;
    this.received.push({ seq: meta.seq, t, at: performance.now() });
    while (this.received.length > 2 && t - this.received[0].t > 2) this.received.shift();
  }

  updateFps() {
    const last = this.received[this.received.length - 1];
    // no frame for 2 s: the camera (or its stream) stalled
    if (!last || performance.now() - last.at > 2000) {
      this.fpsEl.textContent = this.connected ? "0 fps" : "— fps";
      this.fpsEl.dataset.fps = "";
      this.fpsEl.title = "";
      return;
    }
    const fps = sourceFps(this.received);
    this.fpsEl.dataset.fps = fps === null ? "" : String(fps);
    this.fpsEl.textContent = fps === null ? "— fps" : `${fps.toFixed(1)} fps`;
    const span = last.seq - this.received[0].seq + 1;
    this.fpsEl.title = `camera frame rate, from the frames' sequence numbers and capture times; this page drew ${this.received.length} of the last ${span}`;
  }

  /** Telemetry's view of this camera: e_norm for the caption. */
  setTelemetry(cam) {
    const e = cam && Number.isFinite(cam.e_norm) ? cam.e_norm : null;
    this.eNorm = e;
    // a camera whose frames stopped being fresh (the controller gets none from it)
    this.notFresh = cam && cam.fresh === false ? (this.notFresh || 0) + 1 : 0;
    const down = this.notFresh >= 3;
    this.canvas.parentElement.classList.toggle("no-fresh", down);
    this.enormEl.textContent = down
      ? "no fresh frames"
      : e === null
        ? "|e| — px"
        : `|e| ${e < 10 ? e.toFixed(2) : e.toFixed(1)} px`;
    this.enormEl.classList.toggle("good", !down && e !== null && e <= 1);
    this.enormEl.classList.toggle("bad", down);
  }

  /** Pending click in this camera and/or the epipolar line to draw in this camera. */
  setTargetOverlay(pending, epipolarLine) {
    const same =
      JSON.stringify(pending) === JSON.stringify(this.pending) &&
      JSON.stringify(epipolarLine) === JSON.stringify(this.epipolar);
    this.pending = pending;
    this.epipolar = epipolarLine;
    this.canvas.dataset.pending = pending ? "1" : "";
    this.canvas.dataset.epipolar = epipolarLine ? "1" : "";
    if (!same) this.scheduleRender();
  }

  /** canvas-space event position → image pixel (u right, v down, origin at pixel 0's centre). */
  toImage(ev) {
    const rect = this.canvas.getBoundingClientRect();
    const w = this.canvas.width;
    const h = this.canvas.height;
    // object-fit: contain — the image may be letterboxed inside the element box
    const scale = Math.min(rect.width / w, rect.height / h);
    const offX = (rect.width - w * scale) / 2;
    const offY = (rect.height - h * scale) / 2;
    const x = (ev.clientX - rect.left - offX) / scale;
    const y = (ev.clientY - rect.top - offY) / scale;
    if (x < 0 || y < 0 || x > w || y > h) return null;
    return { u: x - 0.5, v: y - 0.5 };
  }

  handleClick(ev) {
    if (!this.clickable || !this.onClick) return;
    const p = this.toImage(ev);
    if (!p) return;
    this.onClick(this.index, Math.round(p.u * 10) / 10, Math.round(p.v * 10) / 10);
  }

  handleMove(ev) {
    if (!this.clickable) return;
    this.hover = this.toImage(ev);
    this.scheduleRender();
  }

  scheduleRender() {
    if (this.renderQueued) return;
    this.renderQueued = true;
    requestAnimationFrame(() => {
      this.renderQueued = false;
      this.render();
    });
  }

  render() {
    const meta = this.meta;
    const w = (meta && meta.width) || (this.bitmap && this.bitmap.width) || 640;
    const h = (meta && meta.height) || (this.bitmap && this.bitmap.height) || 480;
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    const ctx = this.ctx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#05070a";
    ctx.fillRect(0, 0, w, h);
    if (this.bitmap) ctx.drawImage(this.bitmap, 0, 0, w, h);
    this.infoEl.textContent = meta ? `${w}×${h} · frame ${meta.seq ?? "—"}` : "";

    // line widths constant in CSS pixels whatever the scaling
    const rect = this.canvas.getBoundingClientRect();
    const k = rect.width > 0 ? w / rect.width : 1;
    // image pixel (u, v) has its centre at canvas (u + 0.5, v + 0.5)
    ctx.setTransform(1, 0, 0, 1, 0.5, 0.5);

    if (this.epipolar) this.drawEpipolar(this.epipolar, w, h, k);

    const tags = [];
    if (meta) {
      this.drawMarker(meta.ring, 22, COLORS.ring, "ring", k, tags);
      this.drawMarker(meta.disc, 13, COLORS.disc, "disc", k, tags);
      if (isPt(meta.s_star)) this.drawCrosshair(meta.s_star, k);
      if (isPt(meta.s) && isPt(meta.s_star)) this.drawArrow(meta.s, meta.s_star, k);
      if (isPt(meta.s)) this.drawDot(meta.s, COLORS.s, k);
      if (isPt(meta.plan_uv)) this.drawDiamond(meta.plan_uv, k);
    }
    if (this.pending) this.drawPending(this.pending, k);
    if (this.hover && this.clickable) this.drawHover(this.hover, k);
    this.setTags(tags);
  }

  setTags(tags) {
    const html = tags.map(([cls, text]) => `<span class="cam-tag ${cls}">${text}</span>`).join("");
    if (this.tagsEl.innerHTML !== html) this.tagsEl.innerHTML = html;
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
