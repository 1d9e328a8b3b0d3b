// What the page's modules share: the element lookup, number and time formats, and the
// message area. (The page's state is js/state.js's.)

import { describeError } from "./api.js";

export const $ = (id) => document.getElementById(id);
export const num = (v) => (typeof v === "number" && Number.isFinite(v) ? v : null);
// one time format on the page and in the server's messages: "12:03:04 UTC"
export const clock = (iso) => {
  const d = iso ? new Date(iso) : null;
  if (!d) return "";
  return Number.isNaN(d.getTime()) ? String(iso) : `${d.toISOString().slice(11, 19)} UTC`;
};

// ---------------------------------------------------------------- messages

let infoTimer = null;

export function showError(err, context) {
  const d = describeError(err);
  const box = $("error-message");
  box.classList.remove("info");
  $("error-title").textContent = context ? `${context} — ${d.title.toLowerCase()}` : d.title;
  $("error-text").textContent = d.hint ? `${d.text}\n${d.hint}` : d.text;
  box.dataset.status = err && err.status !== undefined ? String(err.status) : "";
  box.hidden = false;
  clearTimeout(infoTimer);
}

export function showInfo(text) {
  const box = $("error-message");
  if (!box.hidden && !box.classList.contains("info")) return; // never hide an error
  box.classList.add("info");
  $("error-title").textContent = text;
  $("error-text").textContent = "";
  box.dataset.status = "";
  box.hidden = false;
  clearTimeout(infoTimer);
  infoTimer = setTimeout(() => {
    if (box.classList.contains("info")) box.hidden = true;
  }, 3000);
}

export function initMessages() {
  $("error-dismiss").addEventListener("click", () => {
    $("error-message").hidden = true;
  });
}
