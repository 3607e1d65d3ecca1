// The model catalog: the model matrix (of an instance's models approved for use, or of one
// run), and every model fitted with its drift from the last like model, its run, and its
// approval for use (an engineer approves or withdraws it).
import { ENGINEER, api, can, h, inPlace, num, page, planName, when } from "./core.js";
import { matrixSection } from "./matrix.js";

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

// A closed-loop model beside the open-loop model of its pair: what its intervals miss.
function openLoopText(m) {
  const c = m.open_loop;
  if (!c) return null;
  return h("div", { class: c.misses.length ? "open-loop warn" : "open-loop muted" }, c.misses.length
    ? `against open-loop model ${c.model_id}: ${c.misses.join("; ")}`
    : `agrees with open-loop model ${c.model_id} within its intervals`);
}

function useCell(m) {
  const said = m.current ? `current, approved by ${m.approved_by} at ${when(m.approved_at)}`
    : m.approved ? `approved by ${m.approved_by} at ${when(m.approved_at)}, superseded`
      : m.withdrawn_by ? `withdrawn by ${m.withdrawn_by} at ${when(m.withdrawn_at)}`
        : "not approved";
  const cell = h("td", { class: m.current ? "use current" : "use" }, h("div", { class: "use-state" }, said));
  if (can(ENGINEER)) {
    const error = h("div", { class: "action-error", hidden: true });
    const act = async (what) => {
      const done = await inPlace(error, () => api(`/models/${m.id}/${what}`, { method: "POST" }));
      if (done) await page.route();
    };
    cell.append(h("div", { class: "buttons" }, m.current ? null : h("button", { type: "button",
      onclick: () => act("approve") }, "Approve for use"), m.approved
      ? h("button", { type: "button", onclick: () => act("withdraw") }, "Withdraw") : null), error);
  }
  return cell;
}

// What the matrix shows: the hash's run=ID or instance=U, else the current models of the
// first instance that has one, else the newest model's run.
function matrixQuery(arg, models) {
  const [key, value] = (arg || "").split("=");
  if ((key === "run" || key === "instance") && value) return { [key]: decodeURIComponent(value) };
  const current = models.find((m) => m.current);
  if (current) return { instance: current.instance };
  return models.length ? { run: models[0].run_id } : null;
}

function matrixChooser(models, query) {
  const options = [];
  for (const u of [...new Set(models.filter((m) => m.approved).map((m) => m.instance))]) {
    options.push([`instance=${encodeURIComponent(u)}`, `approved models of ${u}`]);
  }
  for (const r of [...new Set(models.map((m) => m.run_id))]) {
    options.push([`run=${encodeURIComponent(r)}`, `run ${r}`]);
  }
  const chosen = query ? Object.entries(query).map(([k, v]) => `${k}=${encodeURIComponent(v)}`)[0] : "";
  const select = h("select", { id: "matrix-source",
    onchange: (ev) => { location.hash = `#/models/${ev.target.value}`; } },
  options.map(([value, text]) => h("option", { value, selected: value === chosen }, text)));
  return h("label", {}, "Model matrix of ", select);
}

export async function modelsView(view, arg) {
  const models = await api("/models");
  const query = matrixQuery(arg, models);
  view.append(h("h2", {}, "Models"));
  if (query) {
    const where = h("div", { class: "action-error", hidden: true });
    view.append(matrixChooser(models, query), where);
    const section = await inPlace(where, () => matrixSection(query));
    if (section) view.append(section);
  }
  view.append(h("p", { class: "muted" },
    "Every model fitted, newest first, with its drift from the last model of the same pair, instance, structure and loop modes (a model fitted in other conditions is not compared: what differs is said). An engineer approves a model for use: it is then its pair's current model, the one the matrix and the export take."),
  h("table", { class: "catalog" }, h("thead", {}, h("tr", {}, h("th", {}, "CV / MV"),
    h("th", { class: "wide" }, "plan"), h("th", {}, "run"), h("th", {}, "type"),
    h("th", { class: "num" }, "gain"), h("th", { class: "num" }, "deadtime (s)"),
    h("th", { class: "num" }, "lag (s)"), h("th", {}, "grade"), h("th", {}, "use"),
    h("th", { class: "wide" }, "drift"), h("th", { class: "wide" }, "fitted"))),
  h("tbody", {}, models.map((m) => h("tr", { id: `model-${m.id}`, "data-model": m.id },
    h("td", {}, `${m.pv} / ${m.mv}`, h("div", { class: "muted" }, `model ${m.id}, ${m.instance}`)),
    h("td", { class: "wide" }, m.plan ? planName(m.plan, m.plan_title) : "–"),
    h("td", {}, h("a", { href: `#/run/${m.run_id}`, class: "run-link" }, m.run_id.slice(0, 8))),
    h("td", {}, m.type), h("td", { class: "num" }, num(m.gain)),
    h("td", { class: "num" }, num(m.deadtime_s)), h("td", { class: "num" }, num(m.lag_s)),
    h("td", {}, m.grade), useCell(m),
    h("td", { class: "wide" }, driftText(m), openLoopText(m)),
    h("td", { class: "wide" }, when(m.fitted_at)))))));
}
