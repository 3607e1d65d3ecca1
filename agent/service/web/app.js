// The operator's page: the service's own API, nothing else. This module routes between the
// views (one module each) and signs in.

import { $, ENGINEER, api, can, guarded, loadSite, page, signOut, title, watchHealth } from "./core.js";
import { auditView } from "./audit.js";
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
  if (!signedIn) { title("Sign in"); $("#sign-in").username.focus(); return; }
  $("#who").textContent = `${page.session.name} (${page.session.role})`;
  $("#nav-audit").hidden = !can(ENGINEER); // the audit log is the engineers' and admins'
  await loadSite();
  const [, where, arg] = (location.hash || "#/plans").split("/");
  const views = { plans: plansView, runs: runsView, run: runView, models: modelsView,
    schedules: schedulesView, audit: auditView };
  const named = views[where] ? where : "plans";
  title(named === "run" ? `Run ${(arg || "").slice(0, 8)}` : named[0].toUpperCase() + named.slice(1));
  await guarded(() => (views[where] || plansView)(view, arg));
}

// ------------------------------------------------------------------ phone
// Each table cell named by its column's head (data-label), so that on a phone the tables
// reflow into cards that say what each value is (app.css); the views' tables as drawn.
function labelTables(root) {
  for (const table of root.querySelectorAll("table")) {
    let heads = [];
    for (const part of table.children) {
      if (part.tagName === "THEAD") heads = [...part.querySelectorAll("th")].map((th) => th.textContent.trim());
      if (part.tagName !== "TBODY") continue;
      for (const tr of part.children) {
        [...tr.children].forEach((td, i) => {
          if (td.tagName === "TD" && !td.hasAttribute("data-label") && heads[i]) td.dataset.label = heads[i];
        });
      }
    }
  }
}
new MutationObserver(() => labelTables(document.body))
  .observe(document.body, { childList: true, subtree: true });
// The sticky header's height, for what sticks below it (a run's STOP).
new ResizeObserver(([e]) => document.documentElement.style.setProperty("--header-h",
  `${Math.ceil(e.target.getBoundingClientRect().height)}px`)).observe(document.querySelector("header"));

$("#sign-in").addEventListener("submit", signIn);
$("#sign-out").addEventListener("click", () => signOut(""));
$("#approve-form").addEventListener("submit", submitApprove);
$("#approve-cancel").addEventListener("click", () => $("#approve").close());
window.addEventListener("hashchange", route);
page.route = route;
route();
watchHealth();
