// The single-page app: hash routes, the header (navigation, account, E-STOP) and error reporting.
// Each page module exports render(view, page, ...routeParams); `page.alive` turns false and the
// functions given to `page.onLeave` run when the user navigates away.

import * as api from "./api.js";
import { clearBanner, h, showBanner, showError } from "./dom.js";
import * as history from "./history.js";
import * as live from "./live.js";
import * as login from "./login.js";
import { anyMoving, movingRobots, openSessionsByRobot, publicStop, start as watchMoving } from "./moving.js";
import * as patient from "./patient.js";
import * as patients from "./patients.js";
import * as profiles from "./profiles.js";
import * as rehearse from "./rehearse.js";
import * as schedule from "./schedule.js";
import {
  activeSession,
  carryBanner,
  endActiveSession,
  forgetActiveSession,
  forgetConfig,
  rememberNext,
  takeCarriedBanner,
} from "./state.js";

// [path, render, page class (page-<key> on <main>), highlighted nav entry, title]
const ROUTES = [
  [/^\/login$/, login.render, "login", "", "Log in"],
  [/^\/patients$/, patients.render, "patients", "patients", "Patients"],
  [/^\/patients\/(\d+)$/, patient.render, "patient", "patients", "Patient"],
  [/^\/profiles$/, profiles.render, "profiles", "profiles", "Profiles"],
  [/^\/profiles\/(\d+)$/, profiles.renderPreview, "preview", "profiles", "Profile preview"],
  [/^\/schedule$/, schedule.render, "schedule", "schedule", "Schedule"],
  [/^\/live\/(\d+)$/, live.render, "live", "schedule", "Live session"],
  [/^\/rehearse\/(\d+)$/, rehearse.render, "rehearse", "profiles", "Rehearsal"],
  [/^\/sessions\/(\d+)$/, history.render, "history", "schedule", "Session history"],
];

const view = document.getElementById("view");
let current = null;

class Page {
  constructor() {
    this.leaves = [];
    this.left = false;
  }

  get alive() {
    return !this.left;
  }

  onLeave(fn) {
    this.leaves.push(fn);
  }

  leave() {
    this.left = true;
    for (const fn of this.leaves) fn();
  }
}

function route() {
  const path = location.hash.replace(/^#/, "");
  const loggedIn = Boolean(api.token());
  if (!loggedIn && path !== "/login") {
    rememberNext(path);
    location.replace("#/login");
    return;
  }
  if (!path) {
    location.replace("#/patients");
    return;
  }
  if (current) current.leave();
  current = new Page();
  clearBanner();
  const carried = takeCarriedBanner();
  if (carried) showBanner(carried.kind, carried.text, carried.items);
  updateHeader(loggedIn && path !== "/login");
  for (const [re, render, key, nav, title] of ROUTES) {
    const m = re.exec(path);
    if (!m) continue;
    document.title = `${title} · genu`;
    for (const a of document.querySelectorAll("#top nav a")) {
      if (a.dataset.nav === nav) a.setAttribute("aria-current", "page");
      else a.removeAttribute("aria-current");
    }
    view.replaceChildren();
    view.className = `page-${key}`;
    const page = current;
    Promise.resolve()
      .then(() => render(view, page, ...m.slice(1).map(Number)))
      .catch((exc) => page.alive && showError(exc));
    return;
  }
  view.replaceChildren(h("h1", null, "Not found"), h("p", null, "No page at ", h("code", null, path), "."));
}

function updateHeader(show) {
  document.getElementById("top").hidden = !show;
  const u = api.currentUser();
  document.getElementById("who").textContent = u ? `${u.name} (${u.role})` : "";
}

function logout() {
  if (anyMoving()) {
    confirmLogout();
    return;
  }
  doLogout();
}

/** Logging out leaves a moving robot moving: ask first (the login page keeps a STOP for it). */
function confirmLogout() {
  const names = movingRobots()
    .map((r) => r.robot)
    .join(", ");
  const dialog = h("dialog#logout-dialog", { "aria-labelledby": "logout-dialog-title" });
  const stay = h("button#logout-cancel.primary", { type: "button", onclick: () => dialog.close() }, "Stay logged in");
  const go = h("button#logout-confirm.quiet", { type: "button" }, "Log out anyway");
  go.addEventListener("click", () => {
    dialog.close();
    doLogout();
  });
  dialog.append(
    h("h2#logout-dialog-title", null, "A session is running"),
    h(
      "p",
      null,
      `A session is running on ${names}. Logging out does not stop the robot; `,
      "the login page keeps a STOP for it.",
    ),
    h("div.buttons", null, stay, go),
  );
  dialog.addEventListener("close", () => dialog.remove());
  document.body.append(dialog);
  dialog.showModal();
  stay.focus();
}

function doLogout() {
  api.clearSession();
  forgetActiveSession();
  forgetConfig();
  location.hash = "#/login";
}

api.onUnauthorized((detail) => {
  if (!api.token()) return;
  api.clearSession();
  forgetConfig();
  rememberNext(location.hash.replace(/^#/, ""));
  carryBanner("error", `Please log in again: ${detail}`);
  location.hash = "#/login";
});

// ---------------------------------------------------------------- E-STOP
/**
 * Post an e-stop for the session the dashboard knows is active (set by the live page or when a session
 * is started); without one, for the newest session still open on each robot. Nothing is sent when no
 * session is open: the robot is idle.
 */
async function estop() {
  const btn = document.getElementById("estop");
  btn.classList.add("sent");
  try {
    const known = activeSession();
    const targets = known ? [known] : await openSessionsByRobot();
    if (!targets.length) {
      showBanner("warn", "E-STOP: no session is running, so nothing was sent to a robot.");
      return;
    }
    const results = await Promise.allSettled(targets.map((s) => api.post(`/sessions/${s.id}/estop`)));
    const lines = [];
    let failed = 0;
    results.forEach((r, i) => {
      if (r.status === "fulfilled") {
        lines.push(`robot ${r.value.session.robot}: e-stopped, core state ${r.value.reply.state}`);
        endActiveSession(targets[i].id);
        document.dispatchEvent(new CustomEvent("genu:estop", { detail: r.value }));
      } else {
        failed++;
        lines.push(`session ${targets[i].id}: ${r.reason.detail || r.reason}`);
      }
    });
    if (failed) showBanner("error", "E-STOP FAILED: use the robot's hardware emergency stop.", lines);
    else showBanner("warn", "E-STOP sent.", lines);
  } catch (exc) {
    showBanner("error", `E-STOP FAILED (${exc.detail || exc}): use the robot's hardware emergency stop.`);
  } finally {
    setTimeout(() => btn.classList.remove("sent"), 600);
  }
}

document.getElementById("estop").addEventListener("click", estop);
document.getElementById("logout").addEventListener("click", logout);
// Escape stops whatever moves (the robots polled as moving, or the session this tab started); with nothing
// moving it keeps its usual meaning: it closes a dialog.
document.addEventListener(
  "keydown",
  (e) => {
    if (e.key !== "Escape" || e.repeat) return;
    const loggedIn = api.token() && !document.getElementById("top").hidden;
    const dialogOpen = Boolean(document.querySelector("dialog[open]"));
    if (!anyMoving() && (dialogOpen || !loggedIn || !activeSession())) return;
    e.preventDefault();
    if (loggedIn) estop();
    else publicStop(movingRobots().map((r) => r.robot));
  },
  true,
);

window.addEventListener("unhandledrejection", (e) => {
  showError(e.reason);
});
window.addEventListener("hashchange", route);
route();
watchMoving();
