// The target: clicks in the camera views (the first click's epipolar lines drawn in every
// other camera, the second click in any of them), the ring marker, the 3D view's
// proposal, and the hint under the cameras.
// What it owns: the first click just sent, until the server's status or answer has it.
// The target itself is the status's (js/state.js); an /api/target answer updates it
// there (setTarget), until the next status.

import { decodeTarget, hasControl } from "./api.js";
import { act } from "./controls.js";
import { $, num } from "./page.js";
import { setTarget, state, subscribe } from "./state.js";

/** status.target after a clear (DELETE /api/target) whose answer said nothing else. */
const NO_TARGET = { mode: "none", s_star: null, point_mm: null, pending: null };

/** @type {import("./api.js").PendingClick | null} the first click sent, before the server has it */
let pendingOptimistic = null;

function currentTarget() {
  const st = state.status;
  return st && st.target ? st.target : null;
}

/** The first click (the server's, else the one just sent): {camera, u, v, epipolar: [{camera, line}…]}. */
function pendingClick() {
  const tgt = currentTarget();
  return (tgt && tgt.pending) || pendingOptimistic;
}

/** The cameras that may take the second click, in order. */
function otherCameras(pending) {
  if (Array.isArray(pending.epipolar) && pending.epipolar.length) return pending.epipolar.map((e) => e.camera);
  return state.cams.map((c) => c.index).filter((i) => i !== pending.camera);
}

const list = (xs) => (xs.length <= 1 ? String(xs[0] ?? "") : `${xs.slice(0, -1).join(", ")} or ${xs[xs.length - 1]}`);

export function refreshTargetOverlays() {
  const pending = pendingClick();
  const lines = pending && Array.isArray(pending.epipolar) ? pending.epipolar : [];
  for (const cam of state.cams) {
    const mine = pending && pending.camera === cam.index && num(pending.u) !== null ? { u: pending.u, v: pending.v } : null;
    const epi = lines.find((e) => e && e.camera === cam.index && Array.isArray(e.line));
    cam.setTargetOverlay(mine, epi ? epi.line : null);
  }
  refreshTargetHint();
}

export function refreshTargetHint() {
  refreshProposal();
  const hint = $("target-hint");
  const tgt = currentTarget();
  const pending = pendingClick();
  hint.classList.remove("hint-action");
  if (pending) {
    const others = otherCameras(pending);
    const cams = `camera${others.length > 1 ? "s" : ""}`;
    const lines = others.length > 1 ? "lines" : "line";
    hint.innerHTML = !hasControl()
      ? `First click in camera ${pending.camera}; waiting for the second in camera ${list(others)}.`
      : `<b>Now click the same point in camera ${list(others)}</b> — along the green epipolar ${lines} in the other ${cams}. (First click in camera ${pending.camera} at ${pending.u.toFixed(1)}, ${pending.v.toFixed(1)} px.)`;
    hint.classList.add("hint-action");
    return;
  }
  const mode = tgt ? tgt.mode : "none";
  const pm = tgt && Array.isArray(tgt.point_mm) ? ` at (${tgt.point_mm.map((x) => x.toFixed(1)).join(", ")}) mm` : "";
  if (mode === "marker") hint.textContent = `Target: the ring marker${pm}.`;
  else if (mode === "pixels") hint.textContent = `Target: clicked point${pm}.`;
  else if (mode && mode !== "none") hint.textContent = `Target: ${mode}${pm}.`;
  else
    hint.textContent = !hasControl()
      ? "Target: none."
      : "Target: none. Click a point in one camera, then the same point in another — or track the ring marker.";
}

/** An /api/target answer: its target is the page's until the next status (the
 * subscribers of "target" re-render: the overlays below, the controls). */
function applyTargetResponse(res) {
  const tgt = decodeTarget(res);
  if (tgt && state.status) {
    pendingOptimistic = null;
    setTarget(tgt);
  }
}

/** A click in camera ``camera`` at image pixel (u, v). */
export async function onCameraClick(camera, u, v) {
  if (!hasControl()) return;
  const tgt = currentTarget();
  const first = !(tgt && tgt.pending);
  if (first) {
    pendingOptimistic = { camera, u, v, epipolar: null };
    refreshTargetOverlays();
  }
  const res = await act(`Could not set the target point in camera ${camera}`, "POST", "/api/target", { camera, u, v });
  if (res === undefined) {
    pendingOptimistic = null;
    refreshTargetOverlays();
    return;
  }
  applyTargetResponse(res);
}

// The 3D view's gizmo only proposes a target (viser has no roles); the operator holding
// control applies it here.
function refreshProposal() {
  const tgt = currentTarget();
  const p = tgt && Array.isArray(tgt.proposed_mm) ? tgt.proposed_mm : null;
  const btn = $("target-proposed");
  btn.hidden = !p;
  if (p) {
    btn.textContent = `Use the 3D view's target (${p.map((x) => x.toFixed(0)).join(", ")}) mm`;
    btn.dataset.point = JSON.stringify(p);
  }
}

export function initTarget() {
  $("target-proposed").addEventListener("click", async () => {
    const point = JSON.parse($("target-proposed").dataset.point || "null");
    if (!point) return;
    const res = await act("Could not use the 3D view's target", "POST", "/api/target", { point_mm: point }, $("target-proposed"));
    applyTargetResponse(res);
  });
  $("target-ring").addEventListener("click", async () => {
    const res = await act("Could not target the ring marker", "POST", "/api/target", { marker: "ring" }, $("target-ring"));
    applyTargetResponse(res);
  });
  $("target-clear").addEventListener("click", async () => {
    const res = await act("Could not clear the target", "DELETE", "/api/target", undefined, $("target-clear"));
    if (res !== undefined) {
      pendingOptimistic = null;
      // the answer's target, else none; without a status yet only the overlays redraw
      if (!setTarget(decodeTarget(res) ?? NO_TARGET)) refreshTargetOverlays();
    }
  });
  subscribe("status", (st) => {
    // the server has the first click now: its own (with the epipolar lines) is drawn
    if (st.target && st.target.pending) pendingOptimistic = null;
    refreshTargetOverlays();
  });
  subscribe("target", refreshTargetOverlays);
}
