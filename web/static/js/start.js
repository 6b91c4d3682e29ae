// Starting a schedule's session on its robot, behind a confirmation: the robot moves the patient's leg as
// soon as the core starts.

import * as api from "./api.js";
import { dateTime, duration, h, showError } from "./dom.js";
import { setActiveSession } from "./state.js";

/** Ask, then POST /sessions for schedule `s` and open its live page. `label`: patient and profile. */
export function confirmStart(s, label) {
  const dialog = h("dialog#start-dialog", { "aria-labelledby": "start-dialog-title" });
  const go = h("button#start-confirm.primary", { type: "button" }, "Start now");
  const cancel = h("button.quiet", { type: "button", onclick: () => dialog.close() }, "Cancel");
  dialog.append(
    h("h2#start-dialog-title", null, "Start the session?"),
    h(
      "p",
      null,
      `${label} on robot ${s.robot}, planned ${dateTime(s.start)} for ${duration(s.duration_s)}. `,
      "The robot moves as soon as the session starts: check the patient is strapped in.",
    ),
    h("div.buttons", null, go, cancel),
  );
  dialog.addEventListener("close", () => dialog.remove());
  go.addEventListener("click", async () => {
    go.disabled = true;
    try {
      const session = await api.post("/sessions", { schedule_id: s.id });
      setActiveSession(session.id, session.robot);
      dialog.close();
      location.hash = `#/live/${session.id}`;
    } catch (exc) {
      dialog.close();
      showError(exc);
    }
  });
  document.body.append(dialog);
  dialog.showModal();
  go.focus();
}
