// #/profiles: the exercise profiles and the upload form; #/profiles/<id>: the preview of one profile (the
// four DOF, the force reference, |det J_D| and Omega_min with the singular stretches shaded) and its
// feasibility report.

import * as api from "./api.js";
import { DEG, clipped, dateTime, duration, field, h, num, option, readOnlyCard, showBanner } from "./dom.js";
import { COLORS, plotFigure } from "./plot.js";
import { canWrite, carryBanner, config } from "./state.js";

/** "12.3–14.5 s (rows 1231–1451)" for each singular stretch of report `f`. */
export function stretches(f) {
  return f.singular_rows.map(
    ([a, b], i) => `${num(f.singular_s[i][0], 1)}–${num(f.singular_s[i][1], 1)} s (rows ${a}–${b})`,
  );
}

/** The verdict of report `f` in a therapist's words: [tag class, short word, sentence]. */
export function verdictWords(f) {
  const n = f.singular_rows.length;
  if (f.verdict === "clear") return ["ok", "clear", "Within every limit, no singular stretch."];
  if (f.verdict === "evasion") {
    const what = `${n} singular stretch${n === 1 ? "" : "es"}`;
    return ["info", "evader", `Within every limit; the singularity evader will steer through ${what}.`];
  }
  return ["warn", "outside limits", "A row breaks the robot's limits: it cannot be booked."];
}

export async function render(view, page) {
  const body = h("tbody", null, h("tr", null, h("td.muted", { colSpan: 8 }, "Loading…")));
  const list = h(
    "section.card.grow",
    { "aria-labelledby": "profiles-title" },
    h("h1#profiles-title", null, "Exercise profiles"),
    h(
      "div.scroll",
      null,
      h(
        "table#profile-list.list",
        null,
        h(
          "thead",
          null,
          h(
            "tr",
            null,
            ["Name", "Version", "Rows", "Duration", "Force", "Feasibility", "Patient", ""].map((t) =>
              h("th", { scope: "col" }, t),
            ),
          ),
        ),
        body,
      ),
    ),
  );
  const [patients, cfg] = await Promise.all([api.get("/patients", { limit: 500 }), config()]);
  const codes = new Map(patients.data.map((p) => [p.id, p.code]));
  // a checked upload is previewed in place of the page, with Save (stores it) and Discard (back to the list)
  const onChecked = (c, data) => {
    const saveBtn = h("button#profile-save.primary", { type: "button" }, "Save");
    saveBtn.addEventListener("click", () => save(data, saveBtn));
    const discard = h("button#profile-discard.quiet", { type: "button" }, "Discard");
    discard.addEventListener("click", () => window.dispatchEvent(new HashChangeEvent("hashchange")));
    view.replaceChildren();
    view.className = "page-preview";
    showPreview(view, page, c, c.plot, cfg, [saveBtn, discard], "Not saved yet: check the plots, then Save.");
  };
  const side = canWrite() ? uploadForm(patients.data, onChecked) : readOnlyCard("Upload a profile", "upload profiles");
  view.append(h("div.columns", null, list, side));
  const res = await api.get("/profiles", { limit: 500 });
  if (!page.alive) return;
  const rows = [...res.data].sort((a, b) => b.id - a.id);
  body.replaceChildren(
    ...rows.map((p) =>
      h(
        "tr",
        { dataset: { profileId: p.id } },
        h("td", null, h("a", { href: `#/profiles/${p.id}` }, clipped(p.name, 40))),
        h("td", null, `v${p.version}`),
        h("td", null, p.rows),
        h("td", null, duration(p.duration_s)),
        h("td", null, p.has_force ? "yes" : "no"),
        h("td", null, verdictTag(p.feasibility)),
        h("td", null, p.patient_id === null ? "any" : codes.get(p.patient_id) || `#${p.patient_id}`),
        h(
          "td.actions",
          null,
          h("a.button.small", { href: `#/profiles/${p.id}` }, "Preview"),
          h("a.button.small", { href: `#/rehearse/${p.id}` }, "Rehearse"),
          canWrite() ? retireButton(p) : null,
        ),
      ),
    ),
  );
  if (!rows.length) body.append(h("tr", null, h("td.muted", { colSpan: 8 }, "No profile yet: upload one.")));
}

/** What the background rehearsal on the simulated robot predicts (backend.prediction), in mm and deg. */
function predictedText(pr) {
  if (!pr) return null;
  if (pr.status === "pending") return h("p#predicted", null, "Rehearsing on the simulated robot: reload to see it.");
  if (pr.status !== "done") return h("p#predicted", null, `Not rehearsed: ${pr.error}`);
  const dq = Math.max(...(pr.delta_q_max_m || [0])) * 1000;
  return h(
    "p#predicted",
    null,
    `On the simulated robot: singularity margin at least ${num(pr.omega_min_deg_min, 1)} deg, `,
    `limbs at most ${num(dq, 1)} mm off the plan, evader active ${num(pr.evader_active_total_s, 1)} s, `,
    pr.diverged ? `DIVERGED (${pr.diverged_reason || "no reason given"}).` : "stable.",
  );
}

function verdictTag(f) {
  const [cls, word, sentence] = verdictWords(f);
  return h(`span.tag.${cls}`, { title: sentence, dataset: { verdict: f.verdict } }, word);
}

/** Retire (DELETE): a second click confirms; the row goes, the profile stays for its sessions. */
function retireButton(p) {
  const b = h("button.small.danger-quiet", { type: "button", dataset: { testid: "retire" } }, "Retire");
  b.addEventListener("click", async () => {
    if (b.dataset.armed !== "yes") {
      b.dataset.armed = "yes";
      b.textContent = "Yes, retire it";
      return;
    }
    try {
      await api.del(`/profiles/${p.id}`);
      showBanner("ok", `${p.name} v${p.version} retired: hidden from lists and booking, kept for its sessions.`);
      b.closest("tr").remove();
    } catch (exc) {
      showBanner("error", exc.detail || String(exc));
    }
  });
  return b;
}

function uploadForm(patients, onChecked) {
  const name = h("input#profile-name", { required: true, maxLength: 128, autocomplete: "off" });
  const position = h("input#profile-position", { type: "file", required: true, accept: ".txt,.csv,.dat,text/*" });
  const force = h("input#profile-force", { type: "file", accept: ".txt,.csv,.dat,text/*" });
  const dt = h("input#profile-dt", {
    type: "number",
    value: "0.01",
    min: "0.0001",
    max: "1",
    step: "any",
    required: true,
  });
  const patient = h(
    "select#profile-patient",
    null,
    option("", "any patient"),
    patients.map((p) => option(p.id, `${p.code} · ${p.name}`)),
  );
  const submit = h("button#profile-submit.primary", { type: "submit" }, "Check");
  const form = h(
    "form#profile-upload.card.side",
    { "aria-labelledby": "upload-title" },
    h("h2#upload-title", null, "Upload a profile"),
    field("Name", name, "Uploading an existing name stores its next version"),
    field("Position table", position, "xm zm θ ψ per row [m m rad rad]: lab text or CSV"),
    field("Force table (optional)", force, "f_xm f_zm m_θ m_ψ [N N N·m N·m], same rows"),
    field("Control period dt [s]", dt),
    field("For patient (optional)", patient),
    submit,
  );
  position.addEventListener("change", () => {
    if (!name.value && position.files.length) name.value = position.files[0].name.replace(/\.[^.]+$/, "");
  });
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const data = new FormData();
    data.append("name", name.value.trim());
    data.append("position", position.files[0]);
    if (force.files.length) data.append("force", force.files[0]);
    data.append("dt_s", dt.value);
    if (patient.value) data.append("patient_id", patient.value);
    const check = new FormData();
    for (const k of ["position", "force", "dt_s"]) if (data.has(k)) check.append(k, data.get(k));
    submit.disabled = true;
    submit.textContent = "Checking…";
    try {
      const c = await api.postForm("/profiles/check", check);
      onChecked({ ...c, name: name.value.trim(), version: null, created_at: null }, data);
    } catch (exc) {
      showBanner("error", `Upload refused: ${exc.detail || exc}`);
    } finally {
      submit.disabled = false;
      submit.textContent = "Check";
    }
  });
  return form;
}

/** Store the checked upload (POST /profiles) and open its page. */
async function save(data, button) {
  button.disabled = true;
  try {
    const p = await api.postForm("/profiles", data);
    const [kind, , sentence] = verdictWords(p.feasibility);
    carryBanner(kind === "warn" ? "warn" : "ok", `Saved ${p.name} v${p.version} (${p.rows} rows): ${sentence}`);
    location.hash = `#/profiles/${p.id}`;
  } catch (exc) {
    showBanner("error", `Upload refused: ${exc.detail || exc}`);
    button.disabled = false;
  }
}

/** [first, last] 1-based rows to [t_first, t_last] in s. */
// the plot's series are cut to at most 2000 points: a row's time is (row - 1) * dt, not an index into t
function rowRanges(rows, dt) {
  return rows.map(([a, b]) => [(a - 1) * dt, (b - 1) * dt]);
}

export async function renderPreview(view, page, id) {
  const [p, d, cfg] = await Promise.all([api.get(`/profiles/${id}`), api.get(`/profiles/${id}/plot`), config()]);
  if (!page.alive) return;
  const buttons = [
    h("a.button", { href: `#/rehearse/${p.id}` }, "Rehearse on the simulator"),
    h("a.button", { href: "#/schedule" }, "Plan a session"),
    h("a.button.quiet", { href: "#/profiles" }, "All profiles"),
  ];
  showPreview(view, page, p, d, cfg, buttons, p.retired_at ? `Retired ${dateTime(p.retired_at)}.` : null);
}

/** The profile `p` (stored, or checked and not saved: version null) with its plot series `d`. */
function showPreview(view, page, p, d, cfg, buttons, note) {
  const omegaLim = cfg.omega_lim_deg;
  const detLim = cfg.det_jd_lim;
  const f = p.feasibility;
  const shaded = rowRanges(d.singular_rows, p.dt_s);
  const [cls, , sentence] = verdictWords(f);
  const report = h(
    "div#feasibility",
    { class: `report ${cls}`, role: "status", dataset: { verdict: f.verdict } },
    h("strong", null, { clear: "Clear", evasion: "Evader will steer", outside_limits: "Outside limits" }[f.verdict]),
    h("span", null, `: ${sentence}`),
    f.singular_rows.length ? h("ul#stretches", null, stretches(f).map((t) => h("li", null, t))) : null,
    f.within_limits ? null : h("ul", null, f.problems.map((t) => h("li", null, t))),
    predictedText(f.predicted),
  );
  const facts = h(
    "dl.facts",
    null,
    h("dt", null, "Rows"),
    h("dd", null, `${p.rows} at dt ${p.dt_s} s`),
    h("dt", null, "Duration"),
    h("dd", null, `${duration(p.duration_s)} (${num(p.duration_s, 1)} s)`),
    h("dt", null, "Force table"),
    h("dd", null, p.has_force ? "yes" : "no"),
    h("dt", null, "Min Ω_min"),
    h("dd#omega-min-min", null, `${num(f.omega_min_deg, 2)} deg (limit ${omegaLim})`),
    h("dt", null, "Min |det J_D|"),
    h("dd", null, `${num(f.det_jd_min, 4)} (limit ${detLim})`),
    h("dt", null, "Singular stretches"),
    h("dd", null, String(d.singular_rows.length)),
    h("dt", null, "Max speed"),
    h(
      "dd",
      null,
      `${num(f.max_speed[0], 3)}, ${num(f.max_speed[1], 3)} m/s; `,
      `${num(f.max_speed[2] * DEG, 1)}, ${num(f.max_speed[3] * DEG, 1)} deg/s`,
    ),
    p.created_at ? [h("dt", null, "Uploaded"), h("dd", null, dateTime(p.created_at))] : null,
  );
  const dofs = [
    ["xm", "xm", "mm", 1000],
    ["zm", "zm", "mm", 1000],
    ["theta", "θ", "deg", DEG],
    ["psi", "ψ", "deg", DEG],
  ].map(([k, sym, unit, scale], i) => {
    const series = [{ label: sym, color: COLORS[i] }];
    const fig = plotFigure(page, `plot-${k}`, { title: `${sym} [${unit}]`, series });
    fig.plot.set(0, d.t, d[k].map((v) => v * scale));
    return fig;
  });
  const force = plotFigure(page, "plot-force", {
    title: "Force reference [N, N·m]",
    series: ["f_xm", "f_zm", "m_θ", "m_ψ"].map((label) => ({ label })),
    emptyText: "no force table: position only",
  });
  if (d.force) ["f_xm", "f_zm", "m_theta", "m_psi"].forEach((k, i) => force.plot.set(i, d.t, d.force[k]));
  const det = plotFigure(page, "plot-det", {
    title: "|det J_D|",
    series: [{ label: "|det J_D|", color: "#2e7d32" }],
    limits: [{ value: detLim, label: `${detLim}` }],
    shadeLabel: "singular",
  });
  det.plot.set(0, d.t, d.det_jd.map((v) => Math.abs(v)));
  det.plot.shade(shaded);
  const omega = plotFigure(page, "plot-omega", {
    title: "Ω_min [deg]",
    series: [{ label: "Ω_min", color: "#7b3fa0" }],
    limits: [{ value: omegaLim, label: `${omegaLim} deg limit` }],
    shadeLabel: "singular stretch",
  });
  omega.plot.set(0, d.t, d.omega_min_deg);
  omega.plot.shade(shaded);
  omega.fig.classList.add("wide");
  view.append(
    h(
      "div.columns",
      null,
      h(
        "section.card.side",
        { "aria-labelledby": "preview-title" },
        h("h1#preview-title", null, p.version === null ? `${p.name} (new)` : `${p.name} v${p.version}`),
        note ? h("p#preview-note.note", null, note) : null,
        report,
        facts,
        h("p.buttons", null, buttons),
      ),
      h(
        "section.card.grow",
        { "aria-label": "Preview plots" },
        h("div.plots.three", null, dofs.map((x) => x.fig), force.fig, det.fig, omega.fig),
      ),
    ),
  );
  for (const x of [...dofs, force, det, omega]) x.plot.draw();
}
