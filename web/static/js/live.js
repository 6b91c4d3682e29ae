// #/live/<session_id>: a running session. The robot's state stream (SSE over fetch) feeds four plots of the
// last 30 s (Omega_min, |det J_D|, |F|, tracking error), the readouts, the evader and sing_pin lights and
// the progress bar; pause/resume/stop go to the session, the header's E-STOP to the robot. Plots redraw
// once per animation frame that has new data; the achieved rates show in #live-rate.

import * as api from "./api.js";
import { DEG, clearBanner, duration, h, num, showBanner, showError } from "./dom.js";
import { plotFigure } from "./plot.js";
import { confirmStart } from "./start.js";
import { ENDED_STATES, canWrite, config, endActiveSession, setActiveSession } from "./state.js";

const WINDOW_S = 30;
const RETRY_S = 1;
const SILENT_S = 2;
// Messages of another (or no) session before the page concludes its session is not on the robot.
const NOT_OURS_ENDS = 10;
const OUTCOME_POLLS = 15;
const VIEWER_HIDDEN_KEY = "genu.viewer.hidden";
// viser's URL parameters for the embed. Its box (about 400x300) is below viser's mobile breakpoint, where the
// panel is a sheet over the bottom right of the scene. This camera, the server's side view from 1.3 times as far
// and aimed 1 m to the right of and 0.3 m below the robot's centre, puts the robot in the free part on the left.
const EMBED_CAMERA = {
  initialCameraPosition: "-0.65,-2.47,1.52",
  initialCameraLookAt: "0.94,-0.37,0.09",
  initialCameraUp: "0,0,1",
};
// On a software WebGL renderer a frame's cost grows with its pixels: at half resolution (a quarter of the
// pixels) the embed painted ~35 frames/s alone instead of ~22 at the 3/4 where viser's adaptive resolution stops.
const SOFTWARE_DPR = "0.5";
let software = null; // probed once per page load

/** Whether this browser's WebGL draws on the CPU (the renderer names viser's own notice looks for). */
function softwareWebGL() {
  if (software !== null) return software;
  const gl = document.createElement("canvas").getContext("webgl");
  const info = gl?.getExtension("WEBGL_debug_renderer_info");
  const renderer = gl ? String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER)) : "";
  gl?.getExtension("WEBGL_lose_context")?.loseContext();
  software = /swiftshader|llvmpipe|softpipe|software/i.test(renderer);
  return software;
}

function embedUrl(url) {
  const u = new URL(url);
  for (const [k, v] of Object.entries(EMBED_CAMERA)) u.searchParams.set(k, v);
  if (softwareWebGL()) u.searchParams.set("fixedDpr", SOFTWARE_DPR);
  return u.href;
}

/** Columns of the last WINDOW_S seconds in typed arrays, appended at the end and trimmed at the front. */
class Recent {
  constructor(names, capacity = 8192) {
    this.cap = capacity;
    this.t = new Float64Array(capacity);
    this.c = Object.fromEntries(names.map((n) => [n, new Float64Array(capacity)]));
    this.lo = 0;
    this.hi = 0;
  }

  push(t, values) {
    if (this.hi === this.cap) this._compact();
    this.t[this.hi] = t;
    for (const k in values) this.c[k][this.hi] = values[k];
    this.hi++;
  }

  // A clock that jumped back (a restarted core) would leave the columns out of order: start afresh.
  trim(tMin, tNow) {
    if (this.hi > this.lo && this.t[this.hi - 1] > tNow + 1) this.lo = this.hi;
    while (this.lo < this.hi && this.t[this.lo] < tMin) this.lo++;
  }

  _compact() {
    const keep = Math.min(this.hi - this.lo, this.cap >> 1);
    const from = this.hi - keep;
    this.t.copyWithin(0, from, this.hi);
    for (const k in this.c) this.c[k].copyWithin(0, from, this.hi);
    this.lo = 0;
    this.hi = keep;
  }

  x() {
    return this.t.subarray(this.lo, this.hi);
  }

  col(k) {
    return this.c[k].subarray(this.lo, this.hi);
  }

  /** [t0, t1] stretches where column k is non-zero. */
  runs(k) {
    const out = [];
    const v = this.c[k];
    let start = -1;
    for (let i = this.lo; i < this.hi; i++) {
      if (v[i] && start < 0) start = i;
      if (!v[i] && start >= 0) {
        out.push([this.t[start], this.t[i - 1]]);
        start = -1;
      }
    }
    if (start >= 0) out.push([this.t[start], this.t[this.hi - 1]]);
    return out;
  }
}

const finite = (v) => (v === null || v === undefined ? Number.NaN : v);

function light(id, label) {
  const stateText = h("span.light-state", null, "off");
  return h(`span#${id}.light`, { dataset: { on: "false" }, role: "status" }, label, " ", stateText);
}

function setLight(el, on) {
  const v = on ? "true" : "false";
  if (el.dataset.on === v) return;
  el.dataset.on = v;
  el.lastChild.textContent = on ? "ON" : "off";
}

/**
 * The embedded 3D view, or a note when the server has none. The clinician may hide it (remembered on
 * this screen): a software-rendered WebGL view can take the CPU the plots need on a weak computer.
 */
function viewerBox(url) {
  const frame = h("iframe#viewer-frame", { title: "3D view of the robot", hidden: true });
  if (!url) {
    const note = h("p.note", null, "3D view not configured on this server (viewer_url is null).");
    return h("div.viewer", null, frame, note);
  }
  const toggle = h("button#viewer-toggle.small", { type: "button", "aria-controls": "viewer-frame" });
  const src = embedUrl(url);
  const show = (visible) => {
    frame.hidden = !visible;
    frame.src = visible ? src : "about:blank";
    toggle.textContent = visible ? "Hide 3D view" : "Show 3D view";
    localStorage.setItem(VIEWER_HIDDEN_KEY, visible ? "" : "1");
  };
  toggle.addEventListener("click", () => show(frame.hidden));
  show(localStorage.getItem(VIEWER_HIDDEN_KEY) !== "1");
  return h("div.viewer", null, h("div.viewer-head", null, h("span.r-label", null, "3D view"), toggle), frame);
}

export async function render(view, page, id) {
  const [rec, cfg] = await Promise.all([api.sessionRecords(id), config()]);
  const { session: s, schedule: sched, patient: pt, profile: pr } = rec;
  if (!page.alive) return;
  const omegaLim = cfg.omega_lim_deg;
  const detLim = cfg.det_jd_lim;
  let ended = s.outcome !== null || ENDED_STATES.has(s.state);
  let seenOurs = false;
  let notOurs = 0;
  if (!ended) setActiveSession(s.id, s.robot);

  // ---- page
  const el = (spec, text = "–") => h(spec, null, text);
  const state = el("strong#core-state", s.state);
  const fault = el("span#fault-text.fault", s.fault || "");
  const progress = h("progress#progress", { max: 1, value: 0, "aria-labelledby": "progress-label" });
  const progressPct = el("span#progress-pct", "0 %");
  const timeLeft = el("span#time-left");
  const omegaValue = el("span#omega-min-value");
  const detValue = el("span#det-jd-value");
  const forceValue = el("span#force-value");
  const errValue = el("span#track-value");
  const pairValue = el("span#pair-value");
  const loopValue = el("span#loop-value");
  const evaderLight = light("evader-light", "Evader");
  const pinLight = light("singpin-light", "Singularity hold");
  pinLight.title = "sing_pin: the robot holds its pose at a singularity until the evader has steered away";
  evaderLight.title = "The singularity evader: steers the robot away from a singular pose";
  const rate = h("p#live-rate.rate", { dataset: { fps: "0", mps: "0" } }, "waiting for the stream…");
  const other = h("p#other-session.note", { hidden: true });
  const endPanel = h("div#ended.report", { hidden: true, role: "status" });

  const btn = (idv, label, verb, cls = "") =>
    h(`button#${idv}${cls}`, { type: "button", disabled: true, onclick: () => command(verb) }, label);
  const pauseBtn = btn("btn-pause", "Pause", "pause");
  const resumeBtn = btn("btn-resume", "Resume", "resume");
  const stopBtn = btn("btn-stop", "Stop", "stop", ".warn-btn");
  // one booking is one run: a repeat is a new booking (same patient, profile, robot and settings, from the
  // soonest whole minute), then started behind the usual confirmation
  const repeat = async () => {
    const soon = new Date(Math.ceil((Date.now() + 60_000) / 60_000) * 60_000);
    try {
      const again = await api.post("/schedules", {
        patient_id: sched.patient_id,
        profile_id: sched.profile_id,
        robot: sched.robot,
        start: soon.toISOString(),
        params: sched.params,
      });
      confirmStart(again, `${pt.code} · ${pr.name} v${pr.version}`);
    } catch (exc) {
      showError(exc);
    }
  };
  const startBtn = h(
    "button#btn-start",
    { type: "button", disabled: true, title: "Book the same exercise again and start it", onclick: repeat },
    "Book a repeat",
  );

  const plots = {
    omega: plotFigure(page, "plot-live-omega", {
      title: "Singularity margin Ω_min [deg]",
      series: [{ label: "Ω_min", color: "#7b3fa0" }],
      limits: [{ value: omegaLim, label: `${omegaLim} deg` }],
      shadeLabel: "evader",
    }),
    det: plotFigure(page, "plot-live-det", {
      title: "Singularity distance |det J_D|",
      series: [{ label: "|det J_D|", color: "#2e7d32" }],
      limits: [{ value: detLim, label: `${detLim}` }],
      shadeLabel: "evader",
    }),
    force: plotFigure(page, "plot-live-force", {
      title: "Measured force |F| [N]",
      series: [{ label: "|F|", color: "#1f5fbf" }],
    }),
    err: plotFigure(page, "plot-live-err", {
      title: "Distance from the planned movement |y − y_ref|",
      series: [
        { label: "xm, zm [mm]", color: "#b35900" },
        { label: "θ, ψ [deg]", color: "#00838f" },
      ],
    }),
  };

  const viewer = viewerBox(cfg.viewer_url);

  // the therapist's words, the engineering name in the tooltip
  const readout = (label, value, unit, cls = "", tech = "") =>
    h(
      `div.readout${cls}`,
      { title: tech || null },
      h("span.r-label", null, label),
      value,
      h("span.unit", null, unit),
    );
  view.append(
    h(
      "div.live-top.card",
      null,
      h(
        "div.live-title",
        null,
        h("h1", null, `Session #${s.id}`),
        h("span.muted", null, `${pt.code} · ${pt.name} · ${pr.name} v${pr.version} · robot ${s.robot}`),
      ),
      h("div.buttons", null, pauseBtn, resumeBtn, stopBtn, startBtn),
      h(
        "div.live-progress",
        null,
        h("label#progress-label", { for: "progress" }, "Exercise"),
        progress,
        progressPct,
        timeLeft,
      ),
      h("div.live-state", null, "State ", state, " ", fault),
    ),
    other,
    endPanel,
    h(
      "div.live-main",
      null,
      h("div.plots.two.live-plots", null, Object.values(plots).map((p) => p.fig)),
      h(
        "aside.card.live-side",
        { "aria-label": "Live values" },
        h(
          "div.readouts",
          null,
          readout("Singularity margin", omegaValue, "deg", "", "Ω_min: the smallest angle between limb pairs"),
          readout("Singularity distance", detValue, "", "", "|det J_D|: 0 at a Type II singularity"),
          readout("Force on the leg", forceValue, "N", "", "|F|: the measured interaction force"),
          readout("Closest limbs", pairValue, "", "", "The limb pair that sets Ω_min"),
          readout("Off the planned movement", errValue, "", ".wide", "Tracking error |y − y_ref|"),
        ),
        h("div.lights", null, evaderLight, pinLight),
        h(
          "details#engineer-details.more",
          null,
          h("summary", null, "Lab engineer details"),
          readout("Control loop", loopValue, "", ".wide", "period ± jitter · overruns of the 100 Hz loop"),
        ),
        viewer,
        rate,
      ),
    ),
  );

  // st: the core's state word (data-state, for the styles); text may qualify it; the buttons follow it
  // only when the robot is on this page's session.
  function showState(st, text = st, ours = true) {
    state.textContent = text;
    state.dataset.state = st;
    setButtons(ours ? st : "");
  }

  function setButtons(st) {
    const live = !ended && canWrite();
    pauseBtn.disabled = !(live && (st === "running" || st === "approaching"));
    resumeBtn.disabled = !(live && st === "paused");
    stopBtn.disabled = !(live && (st === "running" || st === "paused" || st === "approaching"));
    startBtn.disabled = !(ended && canWrite());
  }
  showState(s.state);

  async function markEnded() {
    if (!endPanel.hidden) return;
    ended = true;
    endActiveSession(s.id);
    setButtons("");
    endPanel.hidden = false;
    const outcome = h("span#ended-outcome", null, "Storing its record…");
    endPanel.replaceChildren(
      h("strong", null, "Session ended."),
      outcome,
      h("a.button", { href: `#/sessions/${s.id}` }, "Open the history"),
    );
    // The backend stores the outcome once it has ingested the core's whole log: ask until it is there.
    for (let i = 0; i < OUTCOME_POLLS && page.alive; i++) {
      try {
        const fresh = await api.get(`/sessions/${s.id}`);
        if (fresh.outcome !== null) {
          const why = fresh.outcome === "interrupted" && fresh.record_note ? ` (${fresh.record_note})` : "";
          outcome.textContent = `Outcome: ${fresh.outcome}${fresh.fault ? `, fault: ${fresh.fault}` : ""}${why}.`;
          return;
        }
      } catch (exc) {
        showError(exc);
        return;
      }
      await new Promise((r) => setTimeout(r, 1000));
    }
    outcome.textContent = "Its outcome is not stored yet: see the history later.";
  }
  if (ended) markEnded();

  // A core that is gone sends nothing more: the backend marks its session interrupted within 2 s of the
  // core's liveliness token vanishing. While the stream is silent, ask for the session (one request at a time).
  let asking = false;
  async function checkInterrupted() {
    if (asking || ended) return;
    asking = true;
    try {
      const fresh = await api.get(`/sessions/${s.id}`);
      if (fresh.outcome === "interrupted" && page.alive) {
        showState("interrupted", "interrupted: the core is lost");
        fault.textContent = fresh.record_note || "";
        markEnded();
      }
    } catch {
      // the stream's own banner says what is wrong
    } finally {
      asking = false;
    }
  }

  async function command(verb) {
    try {
      const r = await api.post(`/sessions/${s.id}/${verb}`);
      showState(r.reply.state);
    } catch (exc) {
      showError(exc);
    }
  }
  const onEstop = (e) => {
    if (e.detail.session.id !== s.id && e.detail.session.robot !== s.robot) return;
    showState(e.detail.reply.state);
  };
  document.addEventListener("genu:estop", onEstop);
  page.onLeave(() => document.removeEventListener("genu:estop", onEstop));

  // ---- data
  const buf = new Recent(["omega", "det", "force", "errPos", "errAng", "evader"]);
  let last = null;
  let dirty = false;
  let received = 0;
  let frames = 0;
  let lastMsgAt = 0;

  function onMessage(m) {
    received++;
    lastMsgAt = performance.now();
    last = m;
    const w = m.wrench || [];
    let errPos = Number.NaN;
    let errAng = Number.NaN;
    if (m.y_ref && m.y) {
      errPos = Math.hypot(m.y[0] - m.y_ref[0], m.y[1] - m.y_ref[1]) * 1000;
      errAng = Math.hypot(m.y[2] - m.y_ref[2], m.y[3] - m.y_ref[3]) * DEG;
    }
    buf.push(m.t_s, {
      omega: finite(m.omega_min_deg),
      det: Math.abs(finite(m.det_jd)),
      force: Math.hypot(finite(w[0]), finite(w[1]), finite(w[2])),
      errPos,
      errAng,
      evader: m.evader_active ? 1 : 0,
    });
    if (m.session === s.session_key) {
      seenOurs = true;
      if (ENDED_STATES.has(m.state) && !ended) markEnded();
    } else if (!ended && (seenOurs || ++notOurs > NOT_OURS_ENDS)) {
      markEnded();
    }
    dirty = true;
  }

  function paint() {
    if (!page.alive) return;
    requestAnimationFrame(paint);
    if (!dirty || !last) return;
    dirty = false;
    frames++;
    const m = last;
    const tNow = m.t_s;
    buf.trim(tNow - WINDOW_S, tNow);
    const x = buf.x();
    const evader = buf.runs("evader");
    plots.omega.plot.set(0, x, buf.col("omega"));
    plots.omega.plot.shade(evader);
    plots.det.plot.set(0, x, buf.col("det"));
    plots.det.plot.shade(evader);
    plots.force.plot.set(0, x, buf.col("force"));
    plots.err.plot.set(0, x, buf.col("errPos"));
    plots.err.plot.set(1, x, buf.col("errAng"));
    for (const p of Object.values(plots)) {
      p.plot.window(tNow - WINDOW_S, tNow, tNow);
      p.plot.draw();
    }
    const ours = m.session === s.session_key;
    other.hidden = ours || m.session === null;
    if (!other.hidden) other.textContent = `Robot ${s.robot} is running another session (${m.session}).`;
    const text = ours || m.session === null ? m.state : `${m.state} (other session)`;
    if (state.textContent !== text) showState(m.state, text, ours);
    fault.textContent = m.fault ? `Fault: ${m.fault}` : "";
    if (ours) {
      progress.value = m.progress;
      progressPct.textContent = `${Math.round(m.progress * 100)} %`;
      timeLeft.textContent = Number.isFinite(m.time_left_s) ? `${duration(m.time_left_s)} left` : "";
    }
    omegaValue.textContent = num(m.omega_min_deg, 2);
    omegaValue.classList.toggle("alarm", Number.isFinite(m.omega_min_deg) && m.omega_min_deg < omegaLim);
    detValue.textContent = num(Math.abs(finite(m.det_jd)), 4);
    detValue.classList.toggle("alarm", Math.abs(finite(m.det_jd)) < detLim);
    const k = buf.hi - 1;
    forceValue.textContent = num(buf.c.force[k], 1);
    errValue.textContent = `${num(buf.c.errPos[k], 1)} mm · ${num(buf.c.errAng[k], 2)}°`;
    pairValue.textContent = m.pair ? `${m.pair[0]}–${m.pair[1]}` : "–";
    loopValue.textContent = `${num(m.period_ms, 1)} ms ± ${num(m.jitter_ms, 2)} ms · ${m.overruns} overruns`;
    setLight(evaderLight, m.evader_active);
    setLight(pinLight, m.sing_pin);
  }
  requestAnimationFrame(paint);

  let rateFrom = performance.now();
  const rateTimer = setInterval(() => {
    const now = performance.now();
    const dt = (now - rateFrom) / 1000;
    const fps = frames / dt;
    const mps = received / dt;
    frames = 0;
    received = 0;
    rateFrom = now;
    rate.dataset.fps = fps.toFixed(1);
    rate.dataset.mps = mps.toFixed(1);
    const silent = lastMsgAt && (now - lastMsgAt) / 1000 > SILENT_S;
    rate.textContent = `plots ${fps.toFixed(1)} fps · stream ${mps.toFixed(1)} msg/s${silent ? " · core silent" : ""}`;
    rate.classList.toggle("stale", Boolean(silent));
    if (silent) checkInterrupted();
  }, 1000);
  page.onLeave(() => clearInterval(rateTimer));

  const abort = new AbortController();
  page.onLeave(() => abort.abort());
  // A trouble banner goes away with the first message after the stream is back (unless replaced).
  let trouble = null;
  const receive = (m) => {
    if (trouble !== null) {
      if (document.getElementById("banner").textContent.startsWith(trouble)) clearBanner();
      trouble = null;
    }
    onMessage(m);
  };
  (async () => {
    while (page.alive) {
      try {
        await api.stream(`/robots/${encodeURIComponent(s.robot)}/live`, receive, abort.signal);
        trouble = "The live stream closed; reconnecting…";
        if (page.alive) showBanner("warn", trouble);
      } catch (exc) {
        if (!page.alive || exc.name === "AbortError") return;
        trouble = `Live stream: ${exc.detail || exc.message}; retrying…`;
        showBanner("error", trouble);
      }
      await new Promise((r) => setTimeout(r, RETRY_S * 1000));
    }
  })();
}
