// A camera view off the page's main thread: its WebSocket (/ws/camera/{i}), the JPEG
// decodes and the drawing on the canvas the page transferred (js/camera-render.js). The
// page's main thread lays out and paints the rest of the page, and the 3D view may run
// in software WebGL; neither holds a frame back here.
//
// The page posts {type: "init", canvas, path, monitor}, then {type: "overlay", overlay}
// when its clicks change, and {type: "restart", monitor} when its role changes. The
// worker posts {type: "status", on} when the stream goes up or down, {type: "drawn",
// meta, tags} after each frame drawn, and {type: "stats", …} (FrameRenderer.stats) twice a
// second.

import { ReconnectingSocket, setMonitor } from "./api.js";
import { FrameRenderer } from "./camera-render.js";

let renderer = null;
let socket = null;

self.onmessage = (ev) => {
  const m = ev.data || {};
  if (m.type === "init" && !renderer) {
    if (m.monitor) setMonitor(true);
    renderer = new FrameRenderer(m.canvas, {
      onDrawn: (meta, tags) => self.postMessage({ type: "drawn", meta, tags }),
    });
    socket = new ReconnectingSocket(m.path, {
      binary: true,
      onMessage: (buf) => renderer.receive(buf),
      onStatus: (on) => {
        if (!on) renderer.disconnected();
        self.postMessage({ type: "status", on });
      },
    });
    setInterval(() => self.postMessage({ type: "stats", ...renderer.stats() }), 500);
  } else if (m.type === "overlay" && renderer) {
    renderer.setOverlay(m.overlay);
  } else if (m.type === "restart" && socket) {
    if (m.monitor) setMonitor(true);
    socket.restart();
  }
};
