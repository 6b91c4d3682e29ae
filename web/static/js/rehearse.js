// #/rehearse/<profile_id>: run the profile on the simulated robot with a chosen simulated patient, follow
// the run's place in the queue and progress (polled every 0.5 s) and show its result and its Omega_min, |det J_D| and evader
// series.

import * as api from "./api.js";
import { field, fill, h, num, showBanner, showError, trueRuns } from "./dom.js";
import { plotFigure } from "./plot.js";
import { canWrite, config } from "./state.js";

const POLL_MS = 500;
const PATIENTS = [
  ["leg", "Relaxed leg (passive stiffness and damping)"],
  ["none", "No patient (free robot)"],
  ["push", "Custom push spec"],
];

export async function render(view, page, id) {
  const [p, cfg] = await Promise.all([api.get(`/profiles/${id}`), config()]);
  if (!page.alive) return;
  const radios = PATIENTS.map(([v, label], i) =>
    h(
      "label.check",
      null,
      h("input", { type: "radio", name: "r-patient", id: `r-patient-${v}`, value: v, checked: i === 0 }),
      label,
    ),
  );
  const spec = h("input#r-push", { placeholder: "leg,push:psi=20@5-65", autocomplete: "off" });
  const evader = h("input#r-evader", { type: "checkbox", checked: true });
  const seed = h("input#r-seed", { type: "number", value: "0", min: "0", step: "1", required: true });
  const submit = h("button#r-submit.primary", { type: "submit", disabled: !canWrite() }, "Run rehearsal");
  const progress = h("progress#r-progress", { max: 1, value: 0, "aria-label": "Rehearsal progress" });
  const status = h(
    "p#r-status.muted",
    { "aria-live": "polite" },
    canWrite() ? "Not started." : "Only therapists run rehearsals.",
  );
  const results = h("div#r-results");
  const form = h(
    "form#rehearse-form.card.side",
    { "aria-labelledby": "rehearse-title" },
    h("h1#rehearse-title", null, `Rehearse ${p.name} v${p.version}`),
    h("p.muted", null, "The profile runs on the simulated robot, faster than real time; nothing moves."),
    h("fieldset", null, h("legend", null, "Simulated patient"), radios),
    field("Push spec", spec, "Comma-separated none, leg, push:DOF=PEAK@START-END (N or N·m, s)"),
    h("label.check", null, evader, "Singularity evader on"),
    field("Noise seed", seed),
    submit,
    h("div.field", null, progress, status),
  );
  const patientValue = () => {
    const v = form.querySelector("input[name=r-patient]:checked").value;
    return v === "push" ? spec.value.trim() : v;
  };
  spec.addEventListener("input", () => {
    form.querySelector("#r-patient-push").checked = true;
  });

  let timer = 0;
  page.onLeave(() => clearTimeout(timer));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    submit.disabled = true;
    results.replaceChildren();
    try {
      const r = await api.post(`/profiles/${id}/rehearsals`, {
        patient: patientValue(),
        evader: evader.checked,
        seed: Number(seed.value),
      });
      poll(r.id);
    } catch (exc) {
      showError(exc);
      submit.disabled = false;
    }
  });

  async function poll(rid) {
    if (!page.alive) return;
    try {
      const r = await api.get(`/rehearsals/${rid}`);
      if (!page.alive) return;
      progress.value = r.progress;
      status.dataset.status = r.status;
      if (r.status === "queued") {
        status.textContent = r.place ? `Queued: place ${r.place} in line, waiting for its turn` : "Queued";
      } else {
        const word = { running: "Running", done: "Done", failed: "Failed" }[r.status] || r.status;
        status.textContent = `${word}: ${Math.round(r.progress * 100)} %`;
      }
      if (r.status === "queued" || r.status === "running") {
        timer = setTimeout(() => poll(rid), POLL_MS);
        return;
      }
      submit.disabled = false;
      if (r.status === "failed") {
        showBanner("error", `Rehearsal failed: ${r.error || "no reason given"}`);
        return;
      }
      showResult(r);
    } catch (exc) {
      submit.disabled = false;
      showError(exc);
    }
  }

  function showResult(r) {
    const res = r.result || {};
    if (res.diverged) showBanner("warn", `The rehearsal diverged: ${res.diverged_reason || "no reason given"}.`);
    else showBanner("ok", "Rehearsal done: the simulated run completed.");
    const known = [
      ["Diverged", res.diverged ? `yes: ${res.diverged_reason || ""}` : "no"],
      ["Min Ω_min", `${num(res.omega_min_deg_min, 2)} deg (limit ${cfg.omega_lim_deg})`],
      ["Min |det J_D|", `${num(res.det_jd_min, 4)} (limit ${cfg.det_jd_lim})`],
      ["Evader active", `${num(res.evader_active_total_s, 2)} s in total`],
      ["Ticks", res.ticks ?? "–"],
    ];
    const shown = new Set([
      "diverged",
      "diverged_reason",
      "omega_min_deg_min",
      "det_jd_min",
      "evader_active_total_s",
      "ticks",
    ]);
    const fmt = (v) => (typeof v === "number" ? (Number.isInteger(v) ? String(v) : num(v, 4)) : String(v));
    const more = [];
    for (const [k, v] of Object.entries(res)) {
      if (shown.has(k) || v === null || (typeof v === "object" && !Array.isArray(v))) continue;
      more.push([k, Array.isArray(v) ? v.map(fmt).join(", ") : fmt(v)]);
    }
    const pairs = (list) => list.map(([k, v]) => [h("dt", null, k), h("dd", null, String(v))]);
    const dl = h("dl#r-numbers.facts.pairs", null, pairs(known));
    const details = h(
      "details.more",
      null,
      h("summary", null, `All result numbers (${more.length} more)`),
      h("dl.facts.pairs", null, pairs(more)),
    );
    const sr = r.series;
    const figs = [];
    if (sr) {
      const evaderRuns = trueRuns(sr.evader_active).map(([a, b]) => [sr.t_s[a], sr.t_s[b]]);
      const omega = plotFigure(page, "r-plot-omega", {
        title: "Ω_min [deg]",
        series: [{ label: "Ω_min", color: "#7b3fa0" }],
        limits: [{ value: cfg.omega_lim_deg, label: `${cfg.omega_lim_deg} deg` }],
        shadeLabel: "evader active",
      });
      omega.plot.set(0, sr.t_s, sr.omega_min_deg);
      omega.plot.shade(evaderRuns);
      const det = plotFigure(page, "r-plot-det", {
        title: "|det J_D|",
        series: [{ label: "|det J_D|", color: "#2e7d32" }],
        limits: [{ value: cfg.det_jd_lim, label: `${cfg.det_jd_lim}` }],
      });
      det.plot.set(0, sr.t_s, sr.det_jd.map((v) => (v === null ? null : Math.abs(v))));
      const ev = plotFigure(page, "r-plot-evader", {
        title: "Evader active",
        series: [{ label: "active (1) / off (0)", color: "#b35900", step: true }],
        yMin: -0.1,
        yMax: 1.1,
        yTicks: [0, 1],
        yDigits: 0,
      });
      ev.plot.set(0, sr.t_s, sr.evader_active.map((v) => (v ? 1 : 0)));
      figs.push(omega, det, ev);
    }
    fill(
      results,
      h("h2", null, "Result"),
      dl,
      more.length ? details : null,
      h(
        "div.plots.one.r-plots",
        null,
        figs.map((f) => f.fig),
      ),
    );
    for (const f of figs) f.plot.draw();
  }

  view.append(h("div.columns", null, form, h("section.card.grow", { "aria-label": "Rehearsal result" }, results)));
  results.append(h("p.muted", null, "The result and its plots appear here when the run is done."));
}
