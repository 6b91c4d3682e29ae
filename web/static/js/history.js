// #/sessions/<id>: one session after the fact: its metadata, summary numbers, plots of the stored series
// and one-click exports (CSV, JSON, HDF5, HTML report) saved under the server's filename.

import * as api from "./api.js";
import { DEG, dateTime, duration, h, num, showBanner, showError, trueRuns } from "./dom.js";
import { plotFigure } from "./plot.js";
import { config } from "./state.js";

const EXPORTS = [
  ["csv", "CSV", "csv"],
  ["json", "JSON", "json"],
  ["hdf5", "HDF5", "h5"],
  ["report", "Report", "html"],
];
// [key in the API, display scale, display unit, symbol]
const DOFS = [
  ["xm", 1000, "mm", "xm"],
  ["zm", 1000, "mm", "zm"],
  ["theta", DEG, "deg", "θ"],
  ["psi", DEG, "deg", "ψ"],
];

export async function render(view, page, id) {
  const [rec, cfg] = await Promise.all([api.sessionRecords(id), config()]);
  const { session: s, schedule: sched, patient: pt, profile: pr } = rec;
  if (!page.alive) return;
  const pair = (k, v) => [h("dt", null, k), h("dd", null, v)];
  const meta = h(
    "dl#session-meta.facts",
    null,
    pair("Patient", h("a", { href: `#/patients/${pt.id}` }, `${pt.code} · ${pt.name}`)),
    pair("Profile", h("a", { href: `#/profiles/${pr.id}` }, `${pr.name} v${pr.version}`)),
    pair("Robot", s.robot),
    pair("State", s.state),
    pair("Outcome", s.outcome || "not ended"),
    pair("Fault", s.fault || "none"),
    pair("Started", dateTime(s.started_at)),
    pair("Ended", dateTime(s.ended_at)),
    pair("Admittance (how much the robot yields)", (sched.params.gain_adm || []).join(", ")),
  );
  const engineer = h(
    "details#engineer-details.more",
    null,
    h("summary", null, "Lab engineer details"),
    h("dl.facts", null, pair("Session key", s.session_key), pair("Ticks stored", String(s.ticks_stored))),
  );
  const exports = h(
    "div.buttons",
    { role: "group", "aria-label": "Export" },
    EXPORTS.map(([fmt, label, ext]) =>
      h(
        `button#export-${fmt}`,
        {
          type: "button",
          onclick: async (e) => {
            const b = e.currentTarget;
            b.disabled = true;
            try {
              const name = await api.download(`/sessions/${id}/export`, { format: fmt }, `genu-session-${id}.${ext}`);
              showBanner("ok", `Saved ${name}.`);
            } catch (exc) {
              showError(exc);
            } finally {
              b.disabled = false;
            }
          },
        },
        label,
      ),
    ),
  );
  const summary = h("div#session-summary", null, h("p.muted", null, "Loading the summary…"));
  const plots = h("div.plots.four", null);
  view.append(
    h(
      "div.columns",
      null,
      h(
        "section.card.side",
        { "aria-labelledby": "history-title" },
        h("h1#history-title", null, `Session #${s.id}`),
        s.outcome === null
          ? h("p.note", null, "Still running: ", h("a", { href: `#/live/${s.id}` }, "open the live view"), ".")
          : null,
        meta,
        engineer,
        h("h2", null, "Export"),
        exports,
      ),
      h(
        "section.card.grow",
        { "aria-label": "Summary and plots" },
        summary,
        plots,
      ),
    ),
  );
  await Promise.all([
    api
      .get(`/sessions/${id}/summary`)
      .then((sm) => page.alive && showSummary(summary, sm))
      .catch((exc) => {
        summary.replaceChildren(h("p.muted", null, `Summary unavailable: ${exc.detail || exc}`));
        showError(exc);
      }),
    api
      .get(`/sessions/${id}/series`, { points: 2000 })
      .then((sr) => page.alive && showSeries(page, plots, sr, cfg))
      .catch((exc) => {
        plots.replaceChildren(h("p.muted", null, `Series unavailable: ${exc.detail || exc}`));
        showError(exc);
      }),
  ]);
}

function showSummary(el, sm) {
  const cell = (v, d) => h("td", null, num(v, d));
  const rows = DOFS.map(([k, scale, unit, sym], i) => {
    const rom = (sm.rom && sm.rom[k]) || [null, null];
    const sc = (v) => (v === null || v === undefined ? null : v * scale);
    return h(
      "tr",
      null,
      h("th", { scope: "row" }, `${sym} [${unit}]`),
      cell(sc(rom[0]), 1),
      cell(sc(rom[1]), 1),
      cell(sc(sm.rom_range && sm.rom_range[i]), 1),
      cell(sc(sm.tracking_rms && sm.tracking_rms[i]), 2),
      cell(sc(sm.tracking_max && sm.tracking_max[i]), 2),
    );
  });
  const numbers = [
    ["Duration", `${duration(sm.duration_s)} (${num(sm.duration_s, 1)} s)`],
    ["Ticks", sm.ticks],
    ["Outcome", sm.outcome || "–"],
    ["Force |F| peak / mean", `${num(sm.force_peak_n, 1)} / ${num(sm.force_mean_n, 1)} N`],
    ["Torque peak", `${num(sm.torque_peak_nm, 2)} N·m`],
    ["Evader", `${num(sm.evader_time_s, 1)} s in ${sm.evader_entries ?? "–"} entries`],
    ["sing_pin", `${num(sm.sing_pin_time_s, 1)} s`],
    ["Min Ω_min", `${num(sm.omega_min_deg_min, 2)} deg`],
    ["Min |det J_D|", num(sm.det_jd_min, 4)],
  ];
  el.replaceChildren(
    h(
      "div.summary",
      null,
      h("dl.facts.compact", null, numbers.map(([k, v]) => [h("dt", null, k), h("dd", null, String(v))])),
      h(
        "table#rom-table.list.numeric",
        null,
        h(
          "thead",
          null,
          h(
            "tr",
            null,
            ["DOF", "min", "max", "range", "track RMS", "track max"].map((t) => h("th", { scope: "col" }, t)),
          ),
        ),
        h("tbody", null, rows),
      ),
    ),
  );
}

function showSeries(page, el, sr, cfg) {
  // Seconds since the session's first sample rather than the core's clock.
  const t0 = sr.t_s.length ? sr.t_s[0] : 0;
  const t = sr.t_s.map((v) => v - t0);
  const evaderRuns = trueRuns(sr.evader_active || []).map(([a, b]) => [t[a], t[b]]);
  const make = (id, options, columns) => {
    const f = plotFigure(page, id, options);
    columns.forEach((c, i) => f.plot.set(i, t, c));
    return f;
  };
  const scaled = (arr, k) => (arr || []).map((v) => (v === null ? null : v * k));
  const err = sr.tracking_err || [];
  const figs = [
    make(
      "h-plot-omega",
      {
        title: "Ω_min [deg]",
        series: [{ label: "Ω_min", color: "#7b3fa0" }],
        limits: [{ value: cfg.omega_lim_deg, label: `${cfg.omega_lim_deg} deg` }],
        shadeLabel: "evader",
      },
      [sr.omega_min_deg],
    ),
    make(
      "h-plot-det",
      {
        title: "|det J_D|",
        series: [{ label: "|det J_D|", color: "#2e7d32" }],
        limits: [{ value: cfg.det_jd_lim, label: `${cfg.det_jd_lim}` }],
        shadeLabel: "evader",
      },
      [sr.det_jd.map((v) => (v === null ? null : Math.abs(v)))],
    ),
    make("h-plot-force", { title: "Measured force |F| [N]", series: [{ label: "|F|" }] }, [sr.force_n]),
    make(
      "h-plot-err",
      {
        title: "Tracking error [mm, deg]",
        series: DOFS.map(([, , , sym]) => ({ label: sym })),
      },
      DOFS.map(([, scale], i) => err.map((row) => (row && row[i] !== null ? row[i] * scale : null))),
    ),
    ...DOFS.map(([k, scale, unit, sym]) =>
      make(
        `h-plot-${k}`,
        { title: `${sym} [${unit}]`, series: [{ label: "measured" }, { label: "reference", color: "#888" }] },
        [scaled(sr.y && sr.y[k], scale), scaled(sr.y_ref && sr.y_ref[k], scale)],
      ),
    ),
  ];
  figs[0].plot.shade(evaderRuns);
  figs[1].plot.shade(evaderRuns);
  el.replaceChildren(...figs.map((f) => f.fig));
  for (const f of figs) f.plot.draw();
}
