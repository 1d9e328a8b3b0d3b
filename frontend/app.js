// csm-console browser UI — entry point. The page's parts live in js/ (docs/frontend.md):
// the page's state and its topics (state.js), the status poll and telemetry socket that
// write it (status.js), the panels that show it (panels.js), the control lease and role
// (lease.js), the operator's controls (controls.js), the target clicks (target.js), the
// camera views (camera.js), the live plots (plots.js), the trials runner (trials.js) and
// the jog panel (jog.js: jog, drives, homing, soft limits).
//
// The modules subscribe to the page's state in the order they are initialised here,
// which is the order a new status renders in: the lease (holder, lost), the panels
// (cameras, badge, pre-plan, banners), the trials, the target overlays, and last the
// controls, whose enabled state has the final word on the shared buttons. The registered
// controllers (GET /api/controllers) are fetched once, first: the trials name what a
// trial's config ran with them, the controls build the settings form from them.

import { hasControl } from "./js/api.js";
import { initControls, refreshControls } from "./js/controls.js";
import { initJog, refreshJog } from "./js/jog.js";
import { applyRole, initLease, onLeaseChange, refreshControl, startControl } from "./js/lease.js";
import { initMessages, showError, showInfo } from "./js/page.js";
import { initPanels, showConnecting } from "./js/panels.js";
import { state, subscribe } from "./js/state.js";
import { initStatus, loadControllers, poll } from "./js/status.js";
import { initTarget, refreshTargetHint } from "./js/target.js";
import { Trials } from "./js/trials.js";

initMessages();
loadControllers(); // once: what the settings form offers, what a trial's config means
const trials = new Trials({ onError: showError, onInfo: showInfo });
onLeaseChange(() => {
  for (const cam of state.cams) cam.setClickable(hasControl());
  trials.render();
  refreshControls();
  refreshJog();
  refreshTargetHint();
});
initLease();
initPanels();
// the trials runner: this console's rig, and the running trial from the freshest source
subscribe("status", (st) => {
  if (st.rig) trials.setRig(st.rig.id);
  if (state.statusCarriesState) trials.setRunning(st.trial);
});
subscribe("telemetry", (tel) => trials.setRunning(tel.trial));
subscribe("role", () => trials.render());
subscribe("controllers", (controllers) => trials.setControllers(controllers));
initTarget();
initControls({ onControlBack: () => trials.updateFormFields() });
initJog(); // after the controls: its buttons' enabled state is its own
initStatus();

applyRole();
refreshControl();
showConnecting();
startControl().finally(poll);
