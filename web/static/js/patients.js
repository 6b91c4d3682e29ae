// #/patients: search, the list (archive with a confirm step, restore), and the form to create a patient.

import * as api from "./api.js";
import { clipped, field, h, option, readOnlyCard, showBanner, showError } from "./dom.js";
import { canWrite } from "./state.js";

const SIDES = { left: "Left", right: "Right", both: "Both" };

export async function render(view, page) {
  const search = h("input#patient-search", {
    type: "search",
    placeholder: "Code or name",
    autocomplete: "off",
    "aria-controls": "patient-list",
  });
  const archived = h("input#patient-archived", { type: "checkbox" });
  const count = h("span#patient-count.muted", { "aria-live": "polite" });
  const body = h("tbody");
  const table = h(
    "table#patient-list.list",
    null,
    h(
      "thead",
      null,
      h(
        "tr",
        null,
        ["Code", "Name", "Date of birth", "Knee", "Status", ""].map((t) => h("th", { scope: "col" }, t)),
      ),
    ),
    body,
  );

  let seq = 0;
  async function load() {
    const mine = ++seq;
    try {
      const res = await api.get("/patients", { q: search.value.trim(), archived: archived.checked, limit: 200 });
      if (mine !== seq || !page.alive) return;
      body.replaceChildren(...res.data.map(row));
      if (!res.data.length) body.append(h("tr", null, h("td.muted", { colSpan: 6 }, "No patient matches.")));
      count.textContent = `${res.count} patient${res.count === 1 ? "" : "s"}`;
    } catch (exc) {
      showError(exc);
    }
  }

  function row(p) {
    const actions = h("td.actions");
    const tr = h(
      "tr",
      { dataset: { patientId: p.id }, class: p.archived ? "archived" : "" },
      h("td", null, h("a", { href: `#/patients/${p.id}` }, p.code)),
      h("td", null, clipped(p.name, 40)),
      h("td", null, p.date_of_birth),
      h("td", null, SIDES[p.side] || p.side),
      h("td", null, p.archived ? "archived" : "active"),
      actions,
    );
    const open = h("a.button.small", { href: `#/patients/${p.id}`, "aria-label": `Open ${p.code}` }, "Open");
    function idle() {
      const btn = p.archived
        ? h("button.small", { type: "button", onclick: restore, "aria-label": `Restore ${p.code}` }, "Restore")
        : h(
            "button.small.danger-quiet",
            { type: "button", onclick: ask, "aria-label": `Archive ${p.code}`, dataset: { testid: "archive" } },
            "Archive",
          );
      actions.replaceChildren(open);
      if (canWrite()) actions.append(btn);
      return btn;
    }
    function ask() {
      const yes = h(
        "button.small.danger",
        { type: "button", onclick: archive, dataset: { testid: "archive-confirm" } },
        `Yes, archive ${p.code}`,
      );
      const no = h("button.small", { type: "button", onclick: () => idle().focus() }, "Cancel");
      actions.replaceChildren(h("span.confirm", { role: "group", "aria-label": "Confirm archive" }, yes, no));
      yes.focus();
    }
    async function archive() {
      try {
        await api.del(`/patients/${p.id}`);
        showBanner("ok", `Patient ${p.code} archived (restore it with "Show archived").`);
        await load();
      } catch (exc) {
        showError(exc);
      }
    }
    async function restore() {
      try {
        await api.patch(`/patients/${p.id}`, { archived: false });
        showBanner("ok", `Patient ${p.code} restored.`);
        await load();
      } catch (exc) {
        showError(exc);
      }
    }
    idle();
    return tr;
  }

  let timer = 0;
  search.addEventListener("input", () => {
    clearTimeout(timer);
    timer = setTimeout(load, 200);
  });
  archived.addEventListener("change", load);
  page.onLeave(() => clearTimeout(timer));

  const listCard = h(
    "section.card.grow",
    { "aria-labelledby": "patients-title" },
    h("div.card-head", null, h("h1#patients-title", null, "Patients"), count),
    h(
      "div.toolbar",
      null,
      h("label.inline", { for: "patient-search" }, "Search"),
      search,
      h("label.inline.check", null, archived, "Show archived"),
    ),
    h("div.scroll", null, table),
  );
  const side = canWrite() ? createForm(load) : readOnlyCard("New patient", "create and archive patients");
  view.append(h("div.columns", null, listCard, side));
  search.focus();
  await load();
}

function createForm(reload) {
  const code = h("input#p-code", { required: true, maxLength: 32, pattern: "[A-Za-z0-9_\\-]+", autocomplete: "off" });
  const name = h("input#p-name", { required: true, maxLength: 128, autocomplete: "off" });
  const dob = h("input#p-dob", { type: "date", required: true, min: "1900-01-01" });
  const side = h(
    "select#p-side",
    { required: true },
    Object.entries(SIDES).map(([v, t]) => option(v, t)),
  );
  const notes = h("textarea#p-notes", { rows: 3, maxLength: 10000 });
  const submit = h("button#p-submit.primary", { type: "submit" }, "Create patient");
  const form = h(
    "form#patient-create.card.side",
    { "aria-labelledby": "patient-create-title" },
    h("h2#patient-create-title", null, "New patient"),
    field("Code (pseudonymous)", code, "Letters, digits, - and _"),
    field("Name", name),
    field("Date of birth", dob),
    field("Affected knee", side),
    field("Notes", notes),
    submit,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    submit.disabled = true;
    try {
      const p = await api.post("/patients", {
        code: code.value.trim(),
        name: name.value.trim(),
        date_of_birth: dob.value,
        side: side.value,
        notes: notes.value,
      });
      showBanner("ok", `Patient ${p.code} (${p.name}) created.`);
      form.reset();
      await reload();
      code.focus();
    } catch (exc) {
      showError(exc);
    } finally {
      submit.disabled = false;
    }
  });
  return form;
}
