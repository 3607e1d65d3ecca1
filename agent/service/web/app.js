// The operator's page: the service's own API, nothing else. This module routes between the
// views (one module each) and signs in.

import { $, api, guarded, page, signOut, watchHealth } from "./core.js";
import { modelsView } from "./models.js";
import { plansView, submitApprove } from "./plans.js";
import { runView, runsView } from "./run.js";
import { schedulesView } from "./schedules.js";

async function signIn(ev) {
  ev.preventDefault();
  const f = new FormData(ev.target);
  await guarded(async () => {
    const got = await api("/token", { method: "POST", form: f });
    page.session = { token: got.access_token, role: got.role, name: f.get("username") };
    sessionStorage.setItem("stepagent", JSON.stringify(page.session));
    ev.target.reset();
    route();
  });
}

// ------------------------------------------------------------------ routing
async function route() {
  page.closeView();
  page.closeView = () => {};
  const signedIn = Boolean(page.session);
  $("#sign-in").hidden = signedIn;
  $("#nav").hidden = !signedIn;
  const view = $("#view");
  view.replaceChildren();
  if (!signedIn) { $("#sign-in").username.focus(); return; }
  $("#who").textContent = `${page.session.name} (${page.session.role})`;
  const [, where, arg] = (location.hash || "#/plans").split("/");
  const views = { plans: plansView, runs: runsView, run: runView, models: modelsView,
    schedules: schedulesView };
  await guarded(() => (views[where] || plansView)(view, arg));
}

$("#sign-in").addEventListener("submit", signIn);
$("#sign-out").addEventListener("click", () => signOut(""));
$("#approve-form").addEventListener("submit", submitApprove);
$("#approve-cancel").addEventListener("click", () => $("#approve").close());
window.addEventListener("hashchange", route);
page.route = route;
route();
watchHealth();
