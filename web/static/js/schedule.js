// #/schedule: a week calendar per robot (7 day columns, hour rows 07-20, widened to show any booking
// outside them) with the booked sessions as blocks, and the form to plan one. An empty slot pre-fills
// the form's start. A booking is one run: a scheduled block starts its session (after a confirmation)
// from START_EARLY_MIN before its start until its end, and is moved or cancelled with "Change"; a block
// whose run ended (done, interrupted) or that was missed offers "Book again" (a new booking, one click).

import * as api from "./api.js";
import {
  dateTime,
  duration,
  field,
  h,
  hhmm,
  localInputValue,
  option,
  readOnlyCard,
  showBanner,
  showError,
  zoneName,
} from "./dom.js";
import { confirmStart } from "./start.js";
import { canWrite, config } from "./state.js";

const FIRST_HOUR = 7;
const LAST_HOUR = 20;
const DAYS = ["Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun"];
const DAY_NAMES = ["Monday", "Tuesday", "Wednesday", "Thursday", "Friday", "Saturday", "Sunday"];
const GAIN_DEFAULTS = [0.004, 0.002, 0.04, 0.04];
const GAIN_DOFS = ["xm", "zm", "theta", "psi"];
// the therapist's words; the engineering name stays in the label and its tooltip
const GAIN_LABELS = ["Anterior-posterior (xm)", "Vertical (zm)", "Flexion tilt (θ)", "Knee rotation (ψ)"];
const START_EARLY_MIN = 60; // backend.crud.schedules.START_EARLY
const STATE_WORDS = {
  scheduled: "booked",
  running: "running",
  done: "done",
  interrupted: "interrupted",
  cancelled: "cancelled",
  missed: "missed",
};

// The week and robot shown survive navigation within the app.
let weekStart = mondayOf(new Date());
let shownRobot = null;

function mondayOf(d) {
  const m = new Date(d.getFullYear(), d.getMonth(), d.getDate());
  m.setDate(m.getDate() - ((m.getDay() + 6) % 7));
  return m;
}

function addDays(d, n) {
  const r = new Date(d);
  r.setDate(r.getDate() + n);
  return r;
}

const sameDay = (a, b) =>
  a.getFullYear() === b.getFullYear() && a.getMonth() === b.getMonth() && a.getDate() === b.getDate();

export async function render(view, page) {
  const [cfg, patients, profiles] = await Promise.all([
    config(),
    api.get("/patients", { limit: 500 }),
    api.get("/profiles", { limit: 500 }),
  ]);
  if (!page.alive) return;
  const robots = cfg.robots || [];
  if (!robots.includes(shownRobot)) shownRobot = robots[0] || null;
  const patientById = new Map(patients.data.map((p) => [p.id, p]));
  const profileById = new Map(profiles.data.map((p) => [p.id, p]));

  const robotSel = h("select#cal-robot", null, robots.map((r) => option(r, r, r === shownRobot)));
  const weekLabel = h("h2#week-label.week-label", { "aria-live": "polite" });
  const calendar = h("div#calendar.calendar");
  const form = canWrite() ? planForm(robots, patients.data, profiles.data, planned) : null;
  const side = form || readOnlyCard("Plan a session", "plan and start sessions");

  async function planned(s) {
    weekStart = mondayOf(new Date(s.start));
    shownRobot = s.robot;
    robotSel.value = s.robot;
    await drawWeek();
  }

  let seq = 0;
  async function drawWeek() {
    const mine = ++seq;
    const end = addDays(weekStart, 7);
    const from = weekStart.toLocaleDateString(undefined, { day: "numeric", month: "long", year: "numeric" });
    weekLabel.textContent = `Week of ${from} · ${shownRobot}`;
    const res = await api.get("/schedules", {
      robot: shownRobot,
      from: weekStart.toISOString(),
      to: end.toISOString(),
      cancelled: true,
      limit: 500,
    });
    if (mine !== seq || !page.alive) return;
    const items = res.data.map((s) => ({ s }));
    calendar.replaceChildren(...grid(items));
    calendar.dataset.week = localInputValue(weekStart).slice(0, 10);
  }

  function hourRange(items) {
    let lo = FIRST_HOUR;
    let hi = LAST_HOUR;
    for (const { s } of items) {
      const a = new Date(s.start);
      const b = new Date(s.end);
      lo = Math.min(lo, a.getHours());
      hi = Math.max(hi, sameDay(a, b) ? b.getHours() : 23);
    }
    return [lo, hi];
  }

  function grid(items) {
    const [h0, h1] = hourRange(items);
    const hours = [];
    for (let hr = h0; hr <= h1; hr++) hours.push(hr);
    const today = new Date();
    const head = [h("div.cal-corner", { "aria-hidden": "true" })];
    const cols = [
      h(
        "div.cal-hours",
        { "aria-hidden": "true" },
        hours.map((hr) => h("div.cal-hour", null, `${String(hr).padStart(2, "0")}:00`)),
      ),
    ];
    for (let d = 0; d < 7; d++) {
      const day = addDays(weekStart, d);
      const isToday = sameDay(day, today);
      const label = `${DAY_NAMES[d]} ${day.toLocaleDateString(undefined, { day: "numeric", month: "long" })}`;
      const short = `${DAYS[d]} ${day.getDate()}.${day.getMonth() + 1}.`;
      head.push(h("div.cal-dayhead", { class: isToday ? "today" : "" }, short));
      const col = h("div.cal-day", { role: "group", "aria-label": label, class: isToday ? "today" : "" });
      for (const hr of hours) {
        const slot = new Date(day.getFullYear(), day.getMonth(), day.getDate(), hr);
        col.append(
          h(
            "button.cal-slot",
            {
              type: "button",
              tabIndex: -1,
              "aria-label": `Plan ${label} at ${String(hr).padStart(2, "0")}:00`,
              dataset: { day: d, hour: hr, testid: "slot" },
              onclick: () => pickSlot(slot),
            },
            "",
          ),
        );
      }
      const dayItems = items.filter((it) => sameDay(new Date(it.s.start), day));
      for (const [it, lane, lanes] of assignLanes(dayItems, h0)) col.append(block(it, h0, lane, lanes));
      if (isToday && today.getHours() >= h0 && today.getHours() <= h1) {
        const y = today.getHours() + today.getMinutes() / 60 - h0;
        col.append(h("div.cal-now", { style: `--at: ${y}`, "aria-hidden": "true" }));
      }
      cols.push(col);
    }
    const entry = cols.slice(1).find((c) => c.classList.contains("today")) || cols[1];
    entry.querySelector(".cal-slot").tabIndex = 0;
    const body = h("div.cal-body", { onkeydown: (e) => moveFocus(e, hours.length) }, cols);
    return [h("div.cal-head", null, head), body];
  }

  // Arrow keys move between slots (one tab stop for the whole grid).
  function moveFocus(e, nHours) {
    const t = e.target;
    if (!t.classList.contains("cal-slot")) return;
    const d = Number(t.dataset.day);
    const row = [...t.parentElement.querySelectorAll(".cal-slot")].indexOf(t);
    const delta = { ArrowUp: [0, -1], ArrowDown: [0, 1], ArrowLeft: [-1, 0], ArrowRight: [1, 0] }[e.key];
    if (!delta) return;
    e.preventDefault();
    const nd = Math.min(6, Math.max(0, d + delta[0]));
    const nr = Math.min(nHours - 1, Math.max(0, row + delta[1]));
    const next = calendar.querySelectorAll(".cal-day")[nd].querySelectorAll(".cal-slot")[nr];
    t.tabIndex = -1;
    next.tabIndex = 0;
    next.focus();
  }

  function pickSlot(slot) {
    if (!form) {
      showBanner("warn", "Only therapists plan sessions; this account reads.");
      return;
    }
    // The hour under way: the soonest whole minute still ahead, since a start in the past is refused.
    const soon = new Date(Math.ceil((Date.now() + 60_000) / 60_000) * 60_000);
    const start = slot < soon && soon - slot < 3_600_000 ? soon : slot;
    const input = form.querySelector("#s-start");
    input.value = localInputValue(start);
    form.querySelector("#s-robot").value = shownRobot;
    form.querySelector("#s-patient").focus();
    if (start < new Date()) showBanner("warn", "This slot is in the past: the server will refuse it.");
  }

  function block({ s }, h0, lane, lanes) {
    const a = new Date(s.start);
    const b = new Date(s.end);
    const top = a.getHours() + a.getMinutes() / 60 - h0;
    const len = (b - a) / 3_600_000;
    const pt = patientById.get(s.patient_id);
    const pr = profileById.get(s.profile_id);
    const who = pt ? pt.code : `patient ${s.patient_id}`;
    const what = pr ? `${pr.name} v${pr.version}` : "profile (retired)";
    const actions = [];
    if (s.state === "running") {
      actions.push(h("a.block-link", { href: `#/live/${s.session_id}` }, "Live view"));
    } else if (s.session_id !== null) {
      actions.push(h("a.block-link", { href: `#/sessions/${s.session_id}` }, "History"));
    }
    if (canWrite() && s.state === "scheduled") {
      const opens = new Date(a.getTime() - START_EARLY_MIN * 60_000);
      const now = new Date();
      const open = now >= opens && now < b;
      actions.push(
        h(
          "button.small.start",
          {
            type: "button",
            disabled: !open,
            title: open ? "Start the session" : `Can start from ${dateTime(opens.toISOString())} (${zoneName()})`,
            dataset: { testid: "start-session", scheduleId: s.id },
            onclick: () => confirmStart(s, `${who} · ${what}`),
          },
          open ? "Start session" : `Start from ${hhmm(opens)}`,
        ),
        h(
          "button.small.change",
          { type: "button", dataset: { testid: "change-booking" }, onclick: () => changeBooking(s, `${who} · ${what}`) },
          "Change",
        ),
      );
    }
    if (canWrite() && ["done", "interrupted", "missed"].includes(s.state)) {
      actions.push(
        h(
          "button.small.again",
          { type: "button", dataset: { testid: "book-again" }, onclick: () => bookAgain(s) },
          "Book again",
        ),
      );
    }
    const word = STATE_WORDS[s.state] || s.state;
    return h(
      "div.block",
      {
        class: s.state,
        style: `--top: ${top}; --len: ${len}; --min: ${MIN_BLOCK_ROWS}; --lane: ${lane}; --lanes: ${lanes}`,
        title: `${hhmm(a)}–${hhmm(b)} ${who} · ${what} (${word})`,
        dataset: { scheduleId: s.id, testid: "schedule-block", state: s.state },
      },
      h("span.block-time", null, `${hhmm(a)} ${who}`, h("span.block-state", null, ` · ${word}`)),
      h("span.block-what", null, what),
      actions.length ? h("span.block-actions", null, actions) : null,
    );
  }

  /** Move (a new start) or cancel a booking that has not run, in a dialog. */
  function changeBooking(s, label) {
    const dialog = h("dialog#booking-dialog", { "aria-labelledby": "booking-dialog-title" });
    const start = h("input#move-start", {
      type: "datetime-local",
      required: true,
      step: 60,
      value: localInputValue(new Date(s.start)),
    });
    const move = h("button#move-confirm.primary", { type: "button" }, "Move the booking");
    const cancel = h("button#cancel-booking.danger", { type: "button" }, "Cancel the booking");
    const close = h("button.quiet", { type: "button", onclick: () => dialog.close() }, "Close");
    dialog.append(
      h("h2#booking-dialog-title", null, "Change the booking"),
      h("p", null, `${label} on ${s.robot}, ${dateTime(s.start)} for ${duration(s.duration_s)}.`),
      field(`New start (${zoneName()})`, start),
      h("div.buttons", null, move, cancel, close),
    );
    dialog.addEventListener("close", () => dialog.remove());
    move.addEventListener("click", async () => {
      try {
        const moved = await api.patch(`/schedules/${s.id}`, { start: new Date(start.value).toISOString() });
        dialog.close();
        showBanner("ok", `Booking moved to ${dateTime(moved.start)} on ${moved.robot}.`);
        await planned(moved);
      } catch (exc) {
        dialog.close();
        showError(exc);
      }
    });
    cancel.addEventListener("click", async () => {
      if (cancel.dataset.armed !== "yes") {
        cancel.dataset.armed = "yes";
        cancel.textContent = "Yes, cancel it";
        return;
      }
      try {
        await api.del(`/schedules/${s.id}`);
        dialog.close();
        showBanner("ok", `Booking of ${dateTime(s.start)} cancelled.`);
        await drawWeek();
      } catch (exc) {
        dialog.close();
        showError(exc);
      }
    });
    document.body.append(dialog);
    dialog.showModal();
    start.focus();
  }

  /** The same patient, profile, robot and settings, booked anew at the soonest whole minute ahead. */
  async function bookAgain(s) {
    const soon = new Date(Math.ceil((Date.now() + 60_000) / 60_000) * 60_000);
    try {
      const again = await api.post("/schedules", {
        patient_id: s.patient_id,
        profile_id: s.profile_id,
        robot: s.robot,
        start: soon.toISOString(),
        params: s.params,
      });
      showBanner("ok", `Booked again: ${dateTime(again.start)}–${hhmm(new Date(again.end))} on ${again.robot}.`);
      await planned(again);
    } catch (exc) {
      showError(exc);
    }
  }

  robotSel.addEventListener("change", () => {
    shownRobot = robotSel.value;
    drawWeek().catch(showError);
  });
  const shift = (n) => () => {
    weekStart = n === 0 ? mondayOf(new Date()) : addDays(weekStart, 7 * n);
    drawWeek().catch(showError);
  };
  view.append(
    h(
      "div.columns",
      null,
      h(
        "section.card.grow.cal-card",
        { "aria-labelledby": "schedule-title" },
        h(
          "div.toolbar",
          null,
          h("h1#schedule-title", null, "Schedule"),
          h("label.inline", { for: "cal-robot" }, "Robot"),
          robotSel,
          h("button#week-prev", { type: "button", onclick: shift(-1), "aria-label": "Previous week" }, "◀ Previous"),
          h("button#week-today", { type: "button", onclick: shift(0) }, "This week"),
          h("button#week-next", { type: "button", onclick: shift(1), "aria-label": "Next week" }, "Next ▶"),
          weekLabel,
        ),
        calendar,
      ),
      side,
    ),
  );
  if (!robots.length) {
    showBanner("warn", "The service lists no robot (GET /config): nothing to schedule.");
    return;
  }
  await drawWeek();
}

// A block is drawn at least this tall (rows) so that its text and button stay readable.
const MIN_BLOCK_ROWS = 2;

/**
 * Side-by-side lanes for blocks whose drawn extents overlap (a short session still takes
 * MIN_BLOCK_ROWS): yields [item, lane, lanes in its cluster of overlapping blocks].
 */
function assignLanes(items, h0) {
  const spans = items
    .map((it) => {
      const a = new Date(it.s.start);
      const top = a.getHours() + a.getMinutes() / 60 - h0;
      const len = (new Date(it.s.end) - a) / 3_600_000;
      return { it, top, bottom: top + Math.max(len, MIN_BLOCK_ROWS), lane: 0 };
    })
    .sort((x, y) => x.top - y.top);
  const out = [];
  let cluster = [];
  let laneEnds = [];
  const close = () => {
    for (const sp of cluster) out.push([sp.it, sp.lane, laneEnds.length]);
    cluster = [];
    laneEnds = [];
  };
  for (const sp of spans) {
    if (cluster.length && sp.top >= Math.max(...laneEnds)) close();
    let lane = laneEnds.findIndex((end) => end <= sp.top);
    if (lane < 0) lane = laneEnds.push(0) - 1;
    laneEnds[lane] = sp.bottom;
    sp.lane = lane;
    cluster.push(sp);
  }
  close();
  return out;
}

function planForm(robots, patients, profiles, planned) {
  const patient = h(
    "select#s-patient",
    { required: true },
    option("", "choose…"),
    patients.map((p) => option(p.id, `${p.code} · ${p.name}`)),
  );
  const profile = h("select#s-profile", { required: true });
  // the chosen patient's own profiles, then the lab's templates (profiles of no patient)
  const listProfiles = () => {
    const pid = Number(patient.value);
    const label = (p) => `${p.name} v${p.version} (${duration(p.duration_s)})${p.feasibility.within_limits ? "" : " ⚠"}`;
    const sorted = [...profiles].sort((a, b) => a.name.localeCompare(b.name) || b.version - a.version);
    const own = sorted.filter((p) => pid && p.patient_id === pid);
    const templates = sorted.filter((p) => p.patient_id === null);
    profile.replaceChildren(
      option("", pid ? "choose…" : "choose a patient first"),
      own.length ? h("optgroup", { label: "This patient's profiles" }, own.map((p) => option(p.id, label(p)))) : null,
      templates.length
        ? h("optgroup", { label: "Lab templates" }, templates.map((p) => option(p.id, `${label(p)} · template`)))
        : null,
    );
  };
  patient.addEventListener("change", listProfiles);
  listProfiles();
  const robot = h("select#s-robot", { required: true }, robots.map((r) => option(r, r)));
  const start = h("input#s-start", { type: "datetime-local", required: true, step: 60 });
  const gains = GAIN_DOFS.map((dof, i) =>
    h("input", {
      id: `s-gain-${dof}`,
      type: "number",
      value: String(GAIN_DEFAULTS[i]),
      min: "0.0001",
      max: "0.1",
      step: "any",
      required: true,
    }),
  );
  const speed = h("input#s-speed", { type: "number", value: "1", min: "0.5", max: "1", step: "0.05", required: true });
  const submit = h("button#s-submit.primary", { type: "submit" }, "Plan session");
  const form = h(
    "form#schedule-form.card.side",
    { "aria-labelledby": "plan-title" },
    h("h2#plan-title", null, "Plan a session"),
    field("Patient", patient),
    field("Profile", profile, "⚠ marks a profile outside the robot's limits"),
    field("Robot", robot),
    field("Start (date and time)", start, "Or click an empty slot in the calendar"),
    h(
      "fieldset.gains",
      null,
      h("legend", { title: "gain_adm: the admittance gain per degree of freedom" }, "Admittance (how much the robot yields)"),
      h(
        "div.row4",
        null,
        gains.map((g, i) => h("label", { for: g.id, title: `gain_adm[${i}] (${GAIN_DOFS[i]})` }, GAIN_LABELS[i], g)),
      ),
    ),
    field("Speed scale", speed, "0.5 to 1 (the core runs 1 only for now)"),
    submit,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    submit.disabled = true;
    try {
      const s = await api.post("/schedules", {
        patient_id: Number(patient.value),
        profile_id: Number(profile.value),
        robot: robot.value,
        start: new Date(start.value).toISOString(),
        params: { gain_adm: gains.map((g) => Number(g.value)), speed_scale: Number(speed.value) },
      });
      showBanner("ok", `Planned schedule ${s.id}: ${dateTime(s.start)}–${hhmm(new Date(s.end))} on ${s.robot}.`);
      await planned(s);
    } catch (exc) {
      showError(exc);
    } finally {
      submit.disabled = false;
    }
  });
  return form;
}
