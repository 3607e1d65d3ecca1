// The model catalog: every model fitted, with its drift from the last like model.
import { api, h, num, planName, when } from "./core.js";

function driftText(m) {
  const parts = [];
  if (m.drift) {
    parts.push(`gain ×${num(m.drift.gain_ratio, 3)}, deadtime ${num(m.drift.deadtime_change_s, 3)} s, `
      + `lag ${num(m.drift.lag_change_s, 3)} s (from model ${m.drift.previous_id})`);
  }
  if (m.unlike_previous) {
    parts.push(`not compared with model ${m.unlike_previous.previous_id}: ${m.unlike_previous.differs.join("; ")}`);
  }
  return parts.length ? parts.join(" · ") : "first of its pair";
}

export async function modelsView(view) {
  const models = await api("/models");
  view.append(h("h2", {}, "Models"), h("p", { class: "muted" },
    "Every model fitted, newest first, with its drift from the last model of the same pair, instance, structure and loop modes (a model fitted in other conditions is not compared: what differs is said)."),
  h("table", { class: "catalog" }, h("thead", {}, h("tr", {}, h("th", {}, "CV / MV"),
    h("th", { class: "wide" }, "plan"), h("th", {}, "type"),
    h("th", { class: "num" }, "gain"), h("th", { class: "num" }, "deadtime (s)"),
    h("th", { class: "num" }, "lag (s)"), h("th", {}, "grade"), h("th", { class: "wide" }, "drift"),
    h("th", { class: "wide" }, "fitted"))),
  h("tbody", {}, models.map((m) => h("tr", {}, h("td", {}, `${m.pv} / ${m.mv}`),
    h("td", { class: "wide" }, m.plan ? planName(m.plan, m.plan_title) : "–"),
    h("td", {}, m.type), h("td", { class: "num" }, num(m.gain)),
    h("td", { class: "num" }, num(m.deadtime_s)), h("td", { class: "num" }, num(m.lag_s)),
    h("td", {}, m.grade),
    h("td", { class: "wide" }, driftText(m)),
    h("td", { class: "wide" }, when(m.fitted_at)))))));
}
