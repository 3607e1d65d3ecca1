// The audit log (engineers and admins): who did what, when, with what answer and why,
// newest first; filtered by a run (its id typed, or #/audit/<run id> from a run's page),
// older rows a page at a time.
import { api, h, inPlace, title, when } from "./core.js";

const PAGE = 100; // rows a page

function rows(list) {
  const cell = (label, text, cls) => h("td", { class: cls, "data-label": label }, text);
  return list.map((r) => h("tr", { "data-id": r.id },
    cell("when", h("time", { datetime: r.at }, when(r.at))), cell("who", r.user),
    cell("what", r.action), cell("answer", r.status === 0 ? "the service acted" : String(r.status),
      r.status >= 400 ? "FAIL" : ""),
    cell("detail", r.detail || "–")));
}

export async function auditView(view, run) {
  title("Audit", run ? `run ${run.slice(0, 8)}` : "");
  const said = h("p", { class: "action-error", role: "alert", hidden: true });
  const body = h("tbody");
  const more = h("button", { type: "button", hidden: true }, "Older rows");
  let oldest = null;
  const load = async (append) => inPlace(said, async () => {
    const q = new URLSearchParams({ limit: String(PAGE) });
    if (run) q.set("run", run);
    if (append && oldest != null) q.set("before", String(oldest));
    const got = await api(`/audit?${q}`);
    if (!append) body.replaceChildren();
    body.append(...rows(got));
    oldest = got.length ? got[got.length - 1].id : oldest;
    more.hidden = got.length < PAGE;
    if (!append && !got.length) body.append(h("tr", {}, h("td", { colspan: 5 }, "No audit rows.")));
  });
  more.addEventListener("click", () => load(true));
  const filter = h("form", { class: "buttons filter" },
    h("label", {}, "Run id ", h("input", { name: "run", value: run || "", size: 34,
      placeholder: "all runs", pattern: "[0-9A-Za-z_-]{1,64}" })),
    h("button", { type: "submit" }, "Filter"));
  filter.addEventListener("submit", (ev) => {
    ev.preventDefault();
    const typed = new FormData(filter).get("run").trim();
    location.hash = typed ? `#/audit/${encodeURIComponent(typed)}` : "#/audit";
  });
  view.append(h("h2", {}, "Audit"),
    h("p", { class: "muted" }, "Every action on this instance, newest first: who, what, when (wall clock), the service's answer and the detail."),
    filter, said,
    h("table", { class: "audit cards" }, h("thead", {}, h("tr", {}, h("th", {}, "when"),
      h("th", {}, "who"), h("th", {}, "what"), h("th", {}, "answer"), h("th", {}, "detail"))), body),
    more);
  await load(false);
}
