// The Schedules page: the schedules, their next fires and windows; adding and removing one.
import { ENGINEER, api, can, guarded, h, page, planName } from "./core.js";

export async function schedulesView(view) {
  const schedules = await api("/schedules");
  view.append(h("h2", {}, "Schedules"));
  const remove = (s) => guarded(async () => {
    await api(`/schedules/${s.id}`, { method: "DELETE" });
    page.route();
  });
  view.append(h("table", { class: "schedules" }, h("thead", {}, h("tr", {}, h("th", {}, "id"), h("th", {}, "plan"),
    h("th", {}, "trigger"), h("th", {}, "next fire"), h("th", {}, "windows"), h("th", {}, ""))),
  h("tbody", {}, schedules.map((s) => h("tr", { class: s.disabled_reason ? "disabled" : "" },
    h("td", {}, s.id), h("td", {}, planName(s.plan, s.plan_title)),
    h("td", {}, s.trigger ? s.trigger.cron || `every ${s.trigger.every_s} s` : "–"),
    h("td", {}, s.disabled_reason ? `disabled: ${s.disabled_reason}`
      : s.next_fire_at ? new Date(s.next_fire_at).toLocaleString() : "–"),
    h("td", {}, Array.isArray(s.windows)
      ? s.windows.map((w) => `${(w.days || []).join(",")} ${w.start}–${w.end}`).join("; ")
        + ` (${s.timezone})` : "–"),
    h("td", {}, can(ENGINEER) ? h("button", { type: "button", onclick: () => remove(s) },
      `Remove schedule ${s.id}`) : null))))));
  if (!can(ENGINEER)) return;
  const plans = (await api("/plans")).filter((p) => p.valid);
  const form = h("form", { class: "card" }, h("h3", {}, "Add a schedule"),
    h("label", {}, "Plan (its id) ", h("input", { name: "plan", list: "plan-ids", required: true })),
    h("datalist", { id: "plan-ids" },
      plans.map((p) => h("option", { value: p.id, label: `${p.id} — ${p.name}` }))),
    h("label", {}, "Cron (minute hour day month weekday) ",
      h("input", { name: "cron", value: "0 9 * * mon-fri", required: true })),
    h("label", {}, "Window from ", h("input", { name: "start", type: "time", value: "09:00" }),
      " to ", h("input", { name: "end", type: "time", value: "15:00" }), " on weekdays"),
    h("label", {}, "Time zone ", h("input", { name: "timezone", value: "UTC" })),
    h("label", {}, "Standing approval id ", h("input", { name: "approval_id", type: "number", required: true })),
    h("button", { type: "submit" }, "Add schedule"));
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    const f = new FormData(form);
    guarded(async () => {
      await api("/schedules", { method: "POST", body: {
        plan: f.get("plan"), trigger: { cron: f.get("cron") },
        windows: [{ start: f.get("start"), end: f.get("end") }],
        timezone: f.get("timezone"), approval_id: Number(f.get("approval_id")) } });
      page.route();
    });
  });
  view.append(form);
}

