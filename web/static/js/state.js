// State shared by the pages: the service's configuration, the session the E-STOP acts on, the
// account's rights and a banner carried over one navigation.

import * as api from "./api.js";

let configPromise = null;

/** GET /config once per login: {viewer_url, robots, omega_lim_deg, det_jd_lim}. */
export function config() {
  if (!configPromise) {
    configPromise = api.get("/config").catch((exc) => {
      configPromise = null;
      throw exc;
    });
  }
  return configPromise;
}

export function forgetConfig() {
  configPromise = null;
}

const ACTIVE_KEY = "genu.active";

/** The session the E-STOP posts to ({id, robot}), or null. */
export function activeSession() {
  const raw = sessionStorage.getItem(ACTIVE_KEY);
  return raw ? JSON.parse(raw) : null;
}

export function setActiveSession(id, robot) {
  sessionStorage.setItem(ACTIVE_KEY, JSON.stringify({ id, robot }));
}

/** Forget the active session if it is `id` (it has ended). */
export function endActiveSession(id) {
  const a = activeSession();
  if (a && a.id === id) sessionStorage.removeItem(ACTIVE_KEY);
}

export function forgetActiveSession() {
  sessionStorage.removeItem(ACTIVE_KEY);
}

/** Therapists write patients, profiles, schedules and sessions; admins and viewers only read them. */
export function canWrite() {
  const u = api.currentUser();
  return Boolean(u && u.role === "therapist");
}

let carried = null;

/** A banner to show after the next navigation (which otherwise clears the banner). */
export function carryBanner(kind, text, items) {
  carried = { kind, text, items };
}

export function takeCarriedBanner() {
  const c = carried;
  carried = null;
  return c;
}

export const ENDED_STATES = new Set(["finished", "stopped", "faulted", "interrupted"]);

const NEXT_KEY = "genu.next";

/** The route to open after the next login (the one a logged-out user asked for). */
export function rememberNext(path) {
  if (path && path !== "/login") sessionStorage.setItem(NEXT_KEY, path);
}

export function takeNext() {
  const next = sessionStorage.getItem(NEXT_KEY);
  sessionStorage.removeItem(NEXT_KEY);
  return next || "/patients";
}
