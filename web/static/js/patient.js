// #/patients/<id>: the patient's details, schedules with their sessions, and the trends over sessions
// (range of motion, interaction force, evader use, tracking error) as a table and small plots.

import * as api from "./api.js";
import { DEG, dateTime, duration, field, h, num, option, showError } from "./dom.js";
import { plotFigure } from "./plot.js";
import { ENDED_STATES, canWrite, carryBanner } from "./state.js";

const SIDES = { left: "Left knee", right: "Right knee", both: "Both knees" };

export async function render(view, page, id) {
  const p = await api.get(`/patients/${id}`);
  if (!page.alive) return;
  const schedulesBody = h("tbody", null, h("tr", null, h("td.muted", { colSpan: 6 }, "Loading…")));
  const trendsSection = h("section.card", { "aria-labelledby": "trends-title" }, h("h2#trends-title", null, "Trends"));
  view.append(
    h(
      "div.columns",
      null,
      h(
        "section.card.side",
        { "aria-labelledby": "patient-title" },
        h("h1#patient-title", null, `${p.code} · ${p.name}`),
        h(
          "dl.facts",
          null,
          h("dt", null, "Date of birth"),
          h("dd", null, p.date_of_birth),
          h("dt", null, "Affected"),
          h("dd", null, SIDES[p.side] || p.side),
          h("dt", null, "Status"),
          h("dd", null, p.archived ? "archived" : "active"),
          h("dt", null, "Notes"),
          h("dd.notes", null, p.notes || "–"),
        ),
        h("p", null, h("a.button", { href: "#/schedule" }, "Plan a session")),
        canWrite() ? editForm(p) : null,
      ),
      h(
        "section.card.grow",
        { "aria-labelledby": "sched-title" },
        h("h2#sched-title", null, "Schedules and sessions"),
        h(
          "div.scroll.short",
          null,
          h(
            "table.list",
            null,
            h(
              "thead",
              null,
              h(
                "tr",
                null,
                ["Start", "Robot", "Profile", "Duration", "Status", "Sessions"].map((t) =>
                  h("th", { scope: "col" }, t),
                ),
              ),
            ),
            schedulesBody,
          ),
        ),
      ),
    ),
    trendsSection,
  );
  await Promise.all([
    loadSchedules(page, id, schedulesBody).catch(showError),
    loadTrends(page, id, trendsSection).catch((exc) => {
      trendsSection.append(h("p.muted", null, `Trends unavailable: ${exc.detail || exc}`));
      showError(exc);
    }),
  ]);
}

/** "Edit details": the patient's code, name, date of birth, side and notes (PATCH /patients/<id>). */
function editForm(p) {
  const code = h("input#pe-code", { value: p.code, required: true, maxLength: 32, pattern: "[A-Za-z0-9_-]+" });
  const name = h("input#pe-name", { value: p.name, required: true, maxLength: 128 });
  const dob = h("input#pe-dob", { type: "date", value: p.date_of_birth, required: true });
  const side = h(
    "select#pe-side",
    null,
    Object.entries(SIDES).map(([v, t]) => option(v, t, v === p.side)),
  );
  const notes = h("textarea#pe-notes", { rows: 3, maxLength: 10000 }, p.notes || "");
  const save = h("button#pe-save.primary", { type: "submit" }, "Save changes");
  const form = h(
    "form#patient-edit-form",
    { "aria-label": "Edit the patient's details" },
    field("Code", code),
    field("Name", name),
    field("Date of birth", dob),
    field("Affected knee", side),
    field("Notes", notes),
    save,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    save.disabled = true;
    try {
      const body = { code: code.value.trim(), name: name.value.trim(), date_of_birth: dob.value, side: side.value };
      const updated = await api.patch(`/patients/${p.id}`, { ...body, notes: notes.value });
      carryBanner("ok", `${updated.code} saved.`);
      window.dispatchEvent(new HashChangeEvent("hashchange"));
    } catch (exc) {
      showError(exc);
    } finally {
      save.disabled = false;
    }
  });
  return h("details#patient-edit.more", null, h("summary", null, "Edit details"), form);
}

async function loadSchedules(page, id, body) {
  const scheds = await api.get("/schedules", { patient_id: id, cancelled: true, limit: 500 });
  const profileIds = [...new Set(scheds.data.map((s) => s.profile_id))];
  const [profiles, sessions] = await Promise.all([
    Promise.all(profileIds.map((pid) => api.get(`/profiles/${pid}`))),
    Promise.all(scheds.data.map((s) => api.get("/sessions", { schedule_id: s.id, limit: 50 }))),
  ]);
  const names = new Map(profiles.map((pr) => [pr.id, `${pr.name} v${pr.version}`]));
  if (!page.alive) return;
  body.replaceChildren(
    ...scheds.data.map((s, i) =>
      h(
        "tr",
        { class: s.status === "cancelled" ? "archived" : "" },
        h("td", null, dateTime(s.start)),
        h("td", null, s.robot),
        h("td", null, names.get(s.profile_id) || `profile ${s.profile_id}`),
        h("td", null, duration(s.duration_s)),
        h("td", null, s.state),
        h("td", null, sessionLinks(sessions[i].data)),
      ),
    ),
  );
  if (!scheds.data.length) body.append(h("tr", null, h("td.muted", { colSpan: 6 }, "No schedule yet.")));
}

function sessionLinks(list) {
  if (!list.length) return h("span.muted", null, "none");
  return list.map((s) => {
    const open = s.outcome === null && !ENDED_STATES.has(s.state);
    return h(
      "a.chip",
      { href: open ? `#/live/${s.id}` : `#/sessions/${s.id}` },
      `#${s.id} ${s.outcome || s.state}${open ? " (live)" : ""}`,
    );
  });
}

const mm = (v) => (v === null || v === undefined ? null : v * 1000);
const deg = (v) => (v === null || v === undefined ? null : v * DEG);
// Display unit per DOF: m -> mm, rad -> deg.
const DOFS = [
  ["xm", mm, "mm"],
  ["zm", mm, "mm"],
  ["θ", deg, "deg"],
  ["ψ", deg, "deg"],
];

async function loadTrends(page, id, section) {
  const t = await api.get(`/patients/${id}/trends`);
  if (!page.alive) return;
  const rows = t.sessions || [];
  if (!rows.length) {
    section.append(h("p.muted", null, "No completed session yet: trends appear after the first session."));
    return;
  }
  // a run stopped after a few seconds says little about the patient: marked, and left out on request
  const only = h("input#trends-complete-only", { type: "checkbox" });
  const content = h("div#trends-content");
  const all = rows.length;
  const redraw = () => drawTrends(page, only.checked ? rows.filter(complete) : rows, content, all);
  only.addEventListener("change", redraw);
  const n = rows.filter((r) => !complete(r)).length;
  section.append(
    h("label.check", null, only, `Only complete sessions (${n} ended early of ${all})`),
    content,
  );
  redraw();
}

const complete = (r) => r.outcome === "finished";

function drawTrends(page, rows, content, all) {
  if (!rows.length) {
    content.replaceChildren(h("p.muted", null, `None of the ${all} sessions ran to its end.`));
    return;
  }
  const dof = (arr, k) => (arr ? DOFS[k][1](arr[k]) : null);
  const group = (label, span) => h("th", { scope: "colgroup", colSpan: span }, label);
  const sub = [
    ...DOFS.map(([n, , u]) => `${n} [${u}]`),
    "peak",
    "mean",
    "time [s]",
    "entries",
    ...DOFS.map(([n, , u]) => `${n} [${u}]`),
  ];
  const table = h(
    "table#trends-table.list.numeric",
    null,
    h(
      "thead",
      null,
      h(
        "tr.groups",
        null,
        h("th", { scope: "col", rowSpan: 2 }, "Session"),
        h("th", { scope: "col", rowSpan: 2 }, "Date"),
        h("th", { scope: "col", rowSpan: 2 }, "Outcome"),
        group("Range of motion", 4),
        group("Force |F| [N]", 2),
        group("Evader", 2),
        group("Tracking error RMS", 4),
      ),
      h("tr", null, sub.map((c) => h("th", { scope: "col" }, c))),
    ),
    h(
      "tbody",
      null,
      rows.map((r) =>
        h(
          "tr",
          { class: complete(r) ? "" : "incomplete", dataset: { sessionId: r.session_id } },
          h("td", null, h("a", { href: `#/sessions/${r.session_id}` }, `#${r.session_id}`)),
          h("td", null, dateTime(r.started_at)),
          h("td", null, complete(r) ? r.outcome : `${r.outcome || "–"} (ended early)`),
          DOFS.map((_, k) => h("td", null, num(dof(r.rom_range, k), 1))),
          h("td", null, num(r.force_peak_n, 1)),
          h("td", null, num(r.force_mean_n, 1)),
          h("td", null, num(r.evader_time_s, 1)),
          h("td", null, r.evader_entries ?? "–"),
          DOFS.map((_, k) => h("td", null, num(dof(r.tracking_rms, k), 2))),
        ),
      ),
    ),
  );
  // x: the session number (the date is in the table): a gap in the numbers is a session left out
  const x = rows.map((r) => r.session_id);
  const small = (title, series, columns) => {
    const { fig, plot } = plotFigure(page, null, {
      title,
      xAxis: "number",
      xLabel: "session #",
      series: series.map((label) => ({ label, marker: true })),
    });
    columns.forEach((col, i) => plot.set(i, x, col));
    fig.classList.add("small");
    return { fig, plot };
  };
  const plots = [
    small(
      "Range of motion [deg]",
      ["θ", "ψ"],
      [2, 3].map((k) => rows.map((r) => dof(r.rom_range, k))),
    ),
    small(
      "Range of motion [mm]",
      ["xm", "zm"],
      [0, 1].map((k) => rows.map((r) => dof(r.rom_range, k))),
    ),
    small(
      "Interaction force [N]",
      ["peak", "mean"],
      [rows.map((r) => r.force_peak_n), rows.map((r) => r.force_mean_n)],
    ),
    small("Evader", ["time [s]", "entries"], [rows.map((r) => r.evader_time_s), rows.map((r) => r.evader_entries)]),
    small(
      "Tracking RMS [mm, deg]",
      DOFS.map(([n]) => n),
      DOFS.map((_, k) => rows.map((r) => dof(r.tracking_rms, k))),
    ),
  ];
  content.replaceChildren(h("div.plots.five", null, plots.map((p) => p.fig)), h("div.scroll.short", null, table));
  for (const p of plots) p.plot.draw();
}
