// Heartbeats of the control lease, off the page's main thread: a page busy rendering
// (the 3D view in software WebGL, camera frames) or in a throttled background tab must
// not lose control — and so stop the robot — only because its timers ran late.
// The page posts {token} (null to stop); the worker renews every second and posts back
// {status, detail} when a heartbeat is refused.

let token = null;
let timer = null;

async function beat() {
  if (!token) return;
  const sent = token;
  try {
    const res = await fetch("/api/session/heartbeat", {
      method: "POST",
      headers: { "X-CSM-Lease": sent, "content-type": "application/json" },
      body: "{}",
    });
    if (!res.ok && sent === token) {
      let detail = "";
      try {
        detail = (await res.json()).detail;
      } catch {
        /* not JSON */
      }
      postMessage({ status: res.status, detail });
    }
  } catch {
    /* network error: the next beat retries; the server halts after its timeout */
  }
}

onmessage = (ev) => {
  token = ev.data && ev.data.token ? ev.data.token : null;
  clearInterval(timer);
  timer = token ? setInterval(beat, 1000) : null;
};
