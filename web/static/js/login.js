// #/login: the OAuth2 password form; on success the token goes to sessionStorage and the page asked
// for before login (or the patient list) opens.

import * as api from "./api.js";
import { clearBanner, field, h, showError } from "./dom.js";
import { forgetActiveSession, forgetConfig, takeNext } from "./state.js";

export function render(view) {
  const user = h("input#login-username", { name: "username", autocomplete: "username", required: true });
  const pass = h("input#login-password", {
    name: "password",
    type: "password",
    autocomplete: "current-password",
    required: true,
  });
  const submit = h("button#login-submit.primary", { type: "submit" }, "Log in");
  const form = h(
    "form#login-form.card",
    { "aria-labelledby": "login-title" },
    h("h1#login-title", null, "genu clinic dashboard"),
    h("p.muted", null, "Knee rehabilitation robot: patients, exercises, schedule and live sessions."),
    field("User name", user),
    field("Password", pass),
    submit,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    submit.disabled = true;
    try {
      await api.login(user.value.trim(), pass.value);
      clearBanner();
      forgetConfig();
      forgetActiveSession();
      location.hash = `#${takeNext()}`;
    } catch (exc) {
      showError(exc);
      pass.select();
    } finally {
      submit.disabled = false;
    }
  });
  view.append(h("div.login-wrap", null, form));
  user.focus();
}
