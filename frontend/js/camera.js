// One camera view on the page: its panel (canvas, caption, badges), the clicks on it,
// and what its renderer reports. The frames themselves (the /ws/camera/{i} socket, the
// JPEG decodes, the drawing with the overlays) run in a worker (js/camera-worker.js) on
// the canvas transferred to it, so that the page's main thread never holds a frame back;
// where the browser cannot transfer a canvas, the same renderer (js/camera-render.js)
// runs here. The fps badge shows the frames this page draws; its tooltip, the camera's
// own rate.

import { isMonitor, ReconnectingSocket } from "./api.js";
import { FrameRenderer } from "./camera-render.js";

const STATS_MS = 500;
const INFO_MS = 250; // the "frame N" caption at most 4 times a second (a layout each)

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

export class CameraView {
  /**
   * @param {number} index camera index
   * @param {{onClick?: (i:number, u:number, v:number) => void, onStatus?: (on: boolean) => void}} opts
   *   onClick: a click on the image, px; onStatus: the stream went up or down
   */
  constructor(index, { onClick, onStatus } = {}) {
    this.index = index;
    this.canvas = document.getElementById(`cam${index}`);
    this.fpsEl = document.getElementById(`cam${index}-fps`);
    this.enormEl = document.getElementById(`cam${index}-enorm`);
    this.tagsEl = document.getElementById(`cam${index}-tags`);
    this.infoEl = document.getElementById(`cam${index}-info`);
    this.noSignalEl = document.getElementById(`cam${index}-nosignal`);
    this.onClick = onClick;
    this.onStatus = onStatus || (() => {});
    this.clickable = false;
    this.connected = false;
    this.hasFrame = false;
    this.imgW = this.canvas.width; // the image's size, px (the canvas's own is the renderer's)
    this.imgH = this.canvas.height;
    this.infoAt = -Infinity;

    this.pending = null; // {u, v} the first click (this camera)
    this.epipolar = null; // [a, b, c] the line to show (this camera)
    this.eNorm = null; // from telemetry
    this.overlay = { pending: null, epipolar: null, hover: null, clickable: false, k: 1 };

    const path = `/ws/camera/${index}`;
    if (typeof this.canvas.transferControlToOffscreen === "function" && typeof Worker === "function") {
      const offscreen = this.canvas.transferControlToOffscreen();
      this.worker = new Worker(new URL("./camera-worker.js", import.meta.url), { type: "module" });
      this.worker.onmessage = (ev) => this.onWorker(ev.data);
      this.worker.postMessage({ type: "init", canvas: offscreen, path, monitor: isMonitor() }, [offscreen]);
      this.fpsEl.dataset.drawing = "worker";
    } else {
      this.renderer = new FrameRenderer(this.canvas, { onDrawn: (meta, tags) => this.onDrawn(meta, tags) });
      this.socket = new ReconnectingSocket(path, {
        binary: true,
        onMessage: (buf) => this.renderer.receive(buf),
        onStatus: (on) => {
          if (!on) this.renderer.disconnected();
          this.setConnected(on);
        },
      });
      setInterval(() => this.showStats(this.renderer.stats()), STATS_MS);
      this.fpsEl.dataset.drawing = "page";
    }

    this.canvas.addEventListener("click", (ev) => this.handleClick(ev));
    this.canvas.addEventListener("mousemove", (ev) => this.handleMove(ev));
    this.canvas.addEventListener("mouseleave", () => {
      this.hover = null;
      this.sendOverlay({ hover: null });
    });
    new ResizeObserver(() => this.updateScale()).observe(this.canvas);
  }

  /** A message of the worker (js/camera-worker.js). */
  onWorker(m) {
    if (m.type === "status") this.setConnected(m.on);
    else if (m.type === "drawn") this.onDrawn(m.meta, m.tags);
    else if (m.type === "stats") this.showStats(m);
  }

  /** Reconnect the stream (the page became a monitor). */
  restart() {
    if (this.worker) this.worker.postMessage({ type: "restart", monitor: isMonitor() });
    else this.socket.restart();
  }

  sendOverlay(change) {
    this.overlay = { ...this.overlay, ...change };
    if (this.worker) this.worker.postMessage({ type: "overlay", overlay: change });
    else this.renderer.setOverlay(change);
  }

  /** Line widths stay constant in CSS pixels: image px per CSS px. */
  updateScale() {
    const rect = this.canvas.getBoundingClientRect();
    const k = rect.width > 0 ? this.imgW / rect.width : 1;
    if (Math.abs(k - this.overlay.k) > 1e-3) this.sendOverlay({ k });
  }

  setConnected(on) {
    this.connected = on;
    this.canvas.classList.toggle("stale", !on);
    this.noSignalEl.textContent = on ? "waiting for frames…" : "no signal — reconnecting…";
    this.noSignalEl.hidden = on && this.hasFrame;
    this.onStatus(on);
  }

  setClickable(on) {
    this.clickable = on;
    this.canvas.classList.toggle("clickable", on);
    this.canvas.title = on ? "click to set the target point in this camera" : "";
    this.sendOverlay({ clickable: on });
  }

  /** A new frame was drawn: its size, the caption and the markers' tags. */
  onDrawn(meta, tags) {
    this.hasFrame = true;
    this.noSignalEl.hidden = true;
    const w = meta.width || this.imgW;
    const h = meta.height || this.imgH;
    if (w !== this.imgW || h !== this.imgH) {
      this.imgW = w;
      this.imgH = h;
      this.updateScale();
    }
    const now = performance.now();
    if (now - this.infoAt >= INFO_MS) {
      this.infoAt = now;
      this.infoEl.textContent = `${w}×${h} · frame ${meta.seq ?? "—"}`;
    }
    this.setTags(tags);
  }

  /** The badge: the frames this page draws a second; the camera's own rate in its tooltip. */
  showStats(s) {
    const el = this.fpsEl;
    el.dataset.frames = String(s.frames); // frames received
    el.dataset.drawn = String(s.drawn); // distinct frames drawn
    // no frame for 2 s: the camera (or its stream) stalled
    if (s.lastAgeMs === null || s.lastAgeMs > 2000) {
      el.textContent = this.connected ? "0 fps" : "— fps";
      el.dataset.fps = "";
      el.dataset.cameraFps = "";
      el.title = "";
      return;
    }
    const cam = s.cameraFps === null ? "—" : s.cameraFps.toFixed(1);
    el.dataset.fps = String(s.drawnFps);
    el.dataset.cameraFps = s.cameraFps === null ? "" : String(s.cameraFps);
    el.textContent = `${s.drawnFps.toFixed(1)} fps`;
    el.title =
      `this page draws ${s.drawnFps.toFixed(1)} frames a second; the camera sends ${cam} fps ` +
      `(from the frames' sequence numbers and capture times); ${s.drawnInWindow} of its last ${s.span} frames were drawn`;
  }

  /** Telemetry's view of this camera: e_norm for the caption. */
  setTelemetry(cam) {
    const e = cam && Number.isFinite(cam.e_norm) ? cam.e_norm : null;
    this.eNorm = e;
    // a camera whose frames stopped being fresh (the controller gets none from it)
    this.notFresh = cam && cam.fresh === false ? (this.notFresh || 0) + 1 : 0;
    const down = this.notFresh >= 3;
    this.canvas.parentElement.classList.toggle("no-fresh", down);
    const text = down ? "no fresh frames" : e === null ? "|e| — px" : `|e| ${e < 10 ? e.toFixed(2) : e.toFixed(1)} px`;
    if (this.enormEl.textContent !== text) this.enormEl.textContent = text;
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
    if (!same) this.sendOverlay({ pending, epipolar: epipolarLine });
  }

  /** canvas-space event position → image pixel (u right, v down, origin at pixel 0's centre). */
  toImage(ev) {
    const rect = this.canvas.getBoundingClientRect();
    const w = this.imgW;
    const h = this.imgH;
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
    this.sendOverlay({ hover: this.hover });
  }

  setTags(tags) {
    const html = tags.map(([cls, text]) => `<span class="cam-tag ${cls}">${text}</span>`).join("");
    if (this.tagsEl.innerHTML !== html) this.tagsEl.innerHTML = html;
  }
}
