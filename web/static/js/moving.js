// The robots moving now, on every page (the login page included): GET /robots/moving (no login needed) every
// POLL_MS. Logged out, the stop panel lists them with a STOP each (POST /robots/<robot>/estop-public, no
// login needed); logged in, the running bar says which robot is in session and links to its live page.

import * as api from "./api.js";
import { h, showBanner } from "./dom.js";
import { activeSession } from "./state.js";

const POLL_MS = 1000;

let robots = [];
let timer = 0;
const barLinks = new Map(); // robot -> session id of its open session (logged in)

/** [{robot, state}] of the robots moving at the last poll. */
export function movingRobots() {
  return robots;
}

export function anyMoving() {
  return robots.length > 0;
}

/** Open sessions, one per robot (the newest), for a logged-in account. */
export async function openSessionsByRobot() {
  const first = await api.get("/sessions", { limit: 1 });
  const page = await api.get("/sessions", { skip: Math.max(0, first.count - 200), limit: 200 });
  const byRobot = new Map();
  for (const s of page.data) if (s.outcome === null) byRobot.set(s.robot, s);
  return [...byRobot.values()];
}

async function poll() {
  try {
    const res = await fetch("/api/v1/robots/moving", { headers: { Accept: "application/json" } });
    if (res.ok) robots = (await res.json()).data;
  } catch {
    // the server is unreachable: keep the last list (a STOP that may still reach it beats none)
  }
  await render();
  timer = setTimeout(poll, POLL_MS);
}

const loggedOut = () => !api.token() || location.hash === "#/login";

async function render() {
  const panel = document.getElementById("stop-panel");
  const bar = document.getElementById("running-bar");
  if (loggedOut()) {
    bar.hidden = true;
    renderPanel(panel);
    return;
  }
  panel.hidden = true;
  panel.replaceChildren();
  await renderBar(bar);
}

function renderPanel(panel) {
  if (!robots.length) {
    panel.hidden = true;
    panel.replaceChildren();
    return;
  }
  const rows = robots.map(({ robot, state }) =>
    h(
      "li.stop-row",
      { dataset: { robot } },
      h("span.stop-robot", null, robot),
      h("span.stop-state", null, state),
      h(
        "button.stop-now",
        { type: "button", id: `public-stop-${robot}`, onclick: () => publicStop([robot]) },
        `STOP ${robot}`,
      ),
    ),
  );
  const same = panel.dataset.robots === robots.map((r) => `${r.robot}:${r.state}`).join(",");
  if (same && !panel.hidden) return; // keep the buttons under the pointer
  panel.dataset.robots = robots.map((r) => `${r.robot}:${r.state}`).join(",");
  panel.replaceChildren(
    h("h2", null, "A robot is moving"),
    h("p", null, "Stopping needs no login. Press a STOP (or Esc to stop them all)."),
    h("ul.stop-list", null, rows),
  );
  panel.hidden = false;
}

async function renderBar(bar) {
  if (!robots.length) {
    bar.hidden = true;
    bar.replaceChildren();
    barLinks.clear();
    return;
  }
  const missing = robots.filter((r) => !barLinks.has(r.robot));
  if (missing.length) {
    const known = activeSession();
    if (known) barLinks.set(known.robot, known.id);
    if (missing.some((r) => !barLinks.has(r.robot))) {
      try {
        for (const s of await openSessionsByRobot()) barLinks.set(s.robot, s.id);
      } catch {
        // a read that failed: the bar still names the robot
      }
    }
  }
  const here = location.hash;
  const shown = robots.filter((r) => here !== `#/live/${barLinks.get(r.robot)}`);
  bar.hidden = !shown.length;
  const key = shown.map((r) => `${r.robot}:${barLinks.get(r.robot)}`).join(",");
  if (bar.dataset.key === key) return;
  bar.dataset.key = key;
  bar.replaceChildren(
    ...shown.map(({ robot }) => {
      const id = barLinks.get(robot);
      return h(
        "span.running-item",
        { dataset: { robot } },
        `Session running on ${robot}`,
        id ? h("a.running-link", { href: `#/live/${id}` }, "Open the live page") : null,
      );
    }),
  );
}

/** E-stop `names` without a login, each on its own (one robot's failure does not hold up another's). */
export async function publicStop(names) {
  const results = await Promise.allSettled(
    names.map(async (robot) => {
      const res = await fetch(`/api/v1/robots/${encodeURIComponent(robot)}/estop-public`, { method: "POST" });
      const body = await res.json().catch(() => ({}));
      if (!res.ok || !body.ok) throw new Error(`${robot}: ${body.detail || body.reason || `HTTP ${res.status}`}`);
      return body;
    }),
  );
  const lines = results.map((r) =>
    r.status === "fulfilled" ? `robot ${r.value.robot}: stopped, core state ${r.value.state}` : String(r.reason.message),
  );
  if (results.some((r) => r.status === "rejected")) {
    showBanner("error", "STOP FAILED: use the robot's hardware emergency stop.", lines);
  } else {
    showBanner("warn", "STOP sent.", lines);
  }
  clearTimeout(timer);
  poll();
}

export function start() {
  window.addEventListener("hashchange", () => render());
  poll();
}
