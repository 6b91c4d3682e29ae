// Element building without innerHTML (names and notes come from users), the page banner, and formatting.

/**
 * h("tag#id.class", {attr: value, onclick: fn, dataset: {...}}, ...children): an element; children are
 * nodes, strings, numbers, arrays or null/false (skipped).
 */
export function h(spec, attrs, ...children) {
  const [, tag, id, cls] = /^([a-z0-9-]+)(?:#([\w-]+))?((?:\.[\w-]+)*)$/i.exec(spec);
  const el = document.createElement(tag);
  if (id) el.id = id;
  if (cls) el.className = cls.slice(1).replace(/\./g, " ");
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k === "class") el.className = [el.className, v].filter(Boolean).join(" ");
    else if (k === "style") el.style.cssText = v; // through the CSSOM: the CSP refuses style attributes
    else if (k in el && typeof v !== "string") el[k] = v;
    else el.setAttribute(k, v === true ? "" : v);
  }
  append(el, children);
  return el;
}

/** Replace el's children, with h()'s rules for `children` (null/false skipped, arrays flattened). */
export function fill(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

function append(el, children) {
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    if (Array.isArray(c)) append(el, c);
    else el.append(c instanceof Node ? c : String(c));
  }
}

/** A labelled form field: <div class="field"><label for=id>text</label>control hint</div>. */
export function field(label, control, hint) {
  const help = hint ? h("small.hint", { id: `${control.id}-hint` }, hint) : null;
  if (help) control.setAttribute("aria-describedby", help.id);
  return h("div.field", null, h("label", { for: control.id }, label), control, help);
}

const OPTION_CHARS = 60;

/** An <option>; a text longer than OPTION_CHARS is cut (an unbroken name would widen its select past the
 * screen), whole in its title. */
export function option(value, text, selected = false) {
  const t = String(text);
  const cut = t.length > OPTION_CHARS ? `${t.slice(0, OPTION_CHARS - 1)}…` : t;
  return h("option", { value: String(value), selected, title: cut === t ? null : t }, cut);
}

/** Text cut to `n` characters with an ellipsis, the whole of it in a title: a span. */
export function clipped(text, n = 80) {
  const t = String(text);
  return t.length > n ? h("span", { title: t }, `${t.slice(0, n - 1)}…`) : t;
}

/** The side card standing in for a form this account may not use (its role only reads). */
export function readOnlyCard(title, what) {
  const note = h("p.muted", null, `Only therapists ${what}; this account reads.`);
  return h("section.card.side", null, h("h2", null, title), note);
}

// ---------------------------------------------------------------- banner
const banner = () => document.getElementById("banner");

/** Show one message in the page banner: kind "error" (red), "warn" (amber) or "ok" (green). */
export function showBanner(kind, text, items) {
  const b = banner();
  b.className = kind;
  b.replaceChildren(h("span.banner-text", null, text));
  if (items && items.length) b.append(h("ul", null, items.map((t) => h("li", null, t))));
  b.append(h("button.banner-close", { type: "button", "aria-label": "Dismiss message", onclick: clearBanner }, "×"));
  b.hidden = false;
}

export function clearBanner() {
  const b = banner();
  b.hidden = true;
  b.className = "";
  b.replaceChildren();
}

export function showError(exc) {
  if (exc && exc.name === "AbortError") return;
  showBanner("error", exc && exc.detail ? exc.detail : String((exc && exc.message) || exc));
}

// ---------------------------------------------------------------- formatting
export function num(v, digits = 2) {
  return v === null || v === undefined || !Number.isFinite(Number(v)) ? "–" : Number(v).toFixed(digits);
}

export const DEG = 180 / Math.PI;

const pad = (n) => String(n).padStart(2, "0");

const zoneShort = new Intl.DateTimeFormat(undefined, { timeZoneName: "short" });

/** "2025-05-12 09:30:05 CEST": local time in the screen's time zone, to the second, with the zone. */
export function dateTime(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  const zone = zoneShort.formatToParts(d).find((x) => x.type === "timeZoneName");
  const day = `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}`;
  return `${day} ${hhmm(d)}:${pad(d.getSeconds())}${zone ? ` ${zone.value}` : ""}`;
}

/** The screen's time zone, e.g. "Europe/Madrid". */
export function zoneName() {
  return Intl.DateTimeFormat().resolvedOptions().timeZone || "local time";
}

export function hhmm(d) {
  return `${pad(d.getHours())}:${pad(d.getMinutes())}`;
}

/** The value of a datetime-local input for a Date (local time, minutes). */
export function localInputValue(d) {
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}T${hhmm(d)}`;
}

/** Seconds as "m:ss" (or "h:mm:ss"). */
export function duration(s) {
  if (s === null || s === undefined || !Number.isFinite(s)) return "–";
  const t = Math.max(0, Math.round(s));
  const hrs = Math.floor(t / 3600);
  const mins = Math.floor((t % 3600) / 60);
  const secs = t % 60;
  return hrs ? `${hrs}:${pad(mins)}:${pad(secs)}` : `${mins}:${pad(secs)}`;
}

/** Index ranges [first, last] where flags[i] is true. */
export function trueRuns(flags) {
  const runs = [];
  let start = -1;
  for (let i = 0; i < flags.length; i++) {
    if (flags[i] && start < 0) start = i;
    if (!flags[i] && start >= 0) {
      runs.push([start, i - 1]);
      start = -1;
    }
  }
  if (start >= 0) runs.push([start, flags.length - 1]);
  return runs;
}
