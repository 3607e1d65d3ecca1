// The Schedules page: the schedules, their next fires (in each schedule's own zone) and
// windows, the last result of each (its last run, linked); adding one (a plan picked, one
// of its usable standing approvals picked) and removing one (asked first).
import { ENGINEER, api, ask, can, guarded, h, inPlace, page, planName, site, title, when } from "./core.js";

function lastResult(s) {
  if (s.last_run) {
    return [h("a", { href: `#/run/${s.last_run.id}` }, `run ${s.last_run.id.slice(0, 8)}`), " ",
      h("span", { class: `state ${s.last_run.state}` }, s.last_run.state)];
  }
  return s.last_result || "not fired yet";
}

function scheduleRows(schedules, remove) {
  const cell = (label, ...content) => h("td", { "data-label": label }, ...content);
  return schedules.map((s) => h("tr", { class: s.disabled_reason ? "disabled" : "", "data-schedule": s.id },
    cell("id", String(s.id)), cell("plan", planName(s.plan, s.plan_title)),
    cell("trigger", s.trigger ? s.trigger.cron || `every ${s.trigger.every_s} s` : "–"),
    cell("next fire", s.disabled_reason ? `disabled: ${s.disabled_reason}`
      : s.next_fire_at ? h("time", { datetime: s.next_fire_at }, when(s.next_fire_at, { zone: s.timezone })) : "–"),
    cell("windows", Array.isArray(s.windows)
      ? s.windows.map((w) => `${(w.days || []).join(",")} ${w.start}–${w.end}`).join("; ")
        + ` (${s.timezone})` : "–"),
    cell("last result", lastResult(s)),
    h("td", {}, can(ENGINEER) ? h("button", { type: "button", onclick: () => remove(s) },
      `Remove schedule ${s.id}`) : null)));
}

export async function schedulesView(view) {
  title("Schedules");
  const schedules = await api("/schedules");
  view.append(h("h2", {}, "Schedules"));
  const remove = async (s) => {
    const sure = await ask(`Remove schedule ${s.id} (${s.plan})? It fires no more; its runs and approval stay.`,
      `Remove schedule ${s.id}`, "Keep it");
    if (!sure) return;
    await guarded(async () => {
      await api(`/schedules/${s.id}`, { method: "DELETE" });
      page.route();
    });
  };
  view.append(h("table", { class: "schedules cards" }, h("thead", {}, h("tr", {}, h("th", {}, "id"),
    h("th", {}, "plan"), h("th", {}, "trigger"), h("th", {}, "next fire"), h("th", {}, "windows"),
    h("th", {}, "last result"), h("th", {}, ""))),
  h("tbody", {}, schedules.length ? scheduleRows(schedules, remove)
    : h("tr", {}, h("td", { colspan: 7 }, "No schedules yet.")))));
  if (!can(ENGINEER)) return;
  view.append(await addForm());
}

// The add form: the plan from a list (id and title), then one of its standing approvals
// that a schedule may still use (read for the plan picked).
async function addForm() {
  const plans = (await api("/plans")).filter((p) => p.valid);
  const said = h("p", { class: "action-error", role: "alert", hidden: true });
  const approvals = h("select", { name: "approval_id", required: true, "aria-label": "Standing approval" });
  const planPick = h("select", { name: "plan", required: true, "aria-label": "Plan" },
    plans.map((p) => h("option", { value: p.id }, `${p.id} — ${p.name}`)));
  const fillApprovals = () => inPlace(said, async () => {
    approvals.replaceChildren(h("option", { value: "" }, "reading…"));
    const got = planPick.value ? await api(`/plans/${planPick.value}/approvals/standing`) : [];
    approvals.replaceChildren(...(got.length ? got.map((a) => h("option", { value: String(a.id) },
      `#${a.id} by ${a.approved_by}, ${when(a.from, { plant: true })} – ${when(a.until, { plant: true })}, ` +
      `${a.runs_left} of ${a.max_runs} runs left`))
      : [h("option", { value: "" }, "none: an operator signs a standing approval on Plans")]));
  });
  planPick.addEventListener("change", fillApprovals);
  const form = h("form", { class: "card" }, h("h3", {}, "Add a schedule"),
    h("label", {}, "Plan ", planPick),
    h("label", {}, "Cron (minute hour day month weekday) ",
      h("input", { name: "cron", value: "0 9 * * mon-fri", required: true })),
    h("p", {}, "Window from ", h("input", { name: "start", type: "time", value: "09:00", "aria-label": "window start" }),
      " to ", h("input", { name: "end", type: "time", value: "15:00", "aria-label": "window end" }), " on weekdays"),
    h("label", {}, "Time zone ", h("input", { name: "timezone", value: site.timezone })),
    h("label", {}, "Standing approval ", approvals),
    h("button", { type: "submit" }, "Add schedule"), said);
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    const f = new FormData(form);
    inPlace(said, async () => {
      await api("/schedules", { method: "POST", body: {
        plan: f.get("plan"), trigger: { cron: f.get("cron") },
        windows: [{ start: f.get("start"), end: f.get("end") }],
        timezone: f.get("timezone"), approval_id: Number(f.get("approval_id")) } });
      page.route();
    });
  });
  await fillApprovals();
  return form;
}
