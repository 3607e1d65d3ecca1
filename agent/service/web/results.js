// A finished (or aborted) run's results: its files, its models with their intervals, the report.
import { ENGINEER, api, blobUrl, can, guarded, h, num, warningText, withUnits } from "./core.js";

// An interval "[lo, hi]" of a models.json ci95 entry, or nothing.
function ci(pair) {
  return pair && pair.length === 2 ? ` [${num(pair[0])}, ${num(pair[1])}]` : "";
}

// A grade as an engineer reads it: "-" is a model not graded (its warnings say why).
function gradeText(grade) {
  return grade === "-" ? "not graded (see warnings)" : (grade || "");
}

export async function results(run, box) {
  box.replaceChildren(h("h3", {}, "Results and the run's files"));
  const files = h("p", { class: "buttons", id: "run-files" });
  let present = [];
  try { present = await api(`/runs/${run.id}/files`); } catch { /* no directory */ }
  for (const { name } of present) {  // every file there is, an aborted run's too
    const saved = `${run.id}-${name}`;  // many runs' files in one folder
    files.append(h("button", { type: "button", "data-file": saved, onclick: () => guarded(async () => {
      const a = h("a", { href: await blobUrl(`/runs/${run.id}/files/${name}`), download: saved });
      document.body.append(a); a.click(); a.remove();
    }) }, `Download ${name}`));
  }
  box.append(files);
  if (can(ENGINEER)) {
    box.append(h("p", {}, h("a", { href: `#/audit/${run.id}`, id: "run-audit" }, "This run in the audit log")));
  }
  if (!present.some((f) => f.name === "models.json")) return;
  let models;
  try { models = await api(`/runs/${run.id}/files/models.json`); } catch { return; }
  // each tag's engineering units as the run read them at its start (tags.json)
  let tags = {};
  if (present.some((f) => f.name === "tags.json")) {
    try { tags = await api(`/runs/${run.id}/files/tags.json`); } catch { /* shown without */ }
  }
  const units = (tag) => tags[tag]?.units || "";
  const gainUnits = (m) => (units(m.pv) || units(m.mv) ? `${units(m.pv) || "?"}/${units(m.mv) || "?"}` : "");
  box.append(h("table", { class: "models" },
    h("thead", {}, h("tr", {}, h("th", {}, "CV / MV"), h("th", {}, "type"),
      h("th", { class: "num" }, "gain [95 %]"), h("th", { class: "num" }, "deadtime (s) [95 %]"),
      h("th", { class: "num" }, "lag (s) [95 %]"), h("th", {}, "grade"), h("th", {}, "warnings"))),
    h("tbody", {}, models.models.map((m) => h("tr", {}, h("td", {}, `${m.pv} / ${m.mv}`),
      h("td", {}, m.type),
      h("td", { class: "num gain" }, withUnits(`${num(m.gain)}${ci(m.ci95?.gain)}`, gainUnits(m))),
      h("td", { class: "num" }, `${num(m.deadtime_s)}${ci(m.ci95?.deadtime_s)}`),
      h("td", { class: "num" }, `${num(m.lag_s)}${ci(m.ci95?.lag_s)}`),
      h("td", {}, gradeText(m.grade)), h("td", {}, (m.warnings || []).map(warningText).join("; ")))))));
  try {
    const report = h("img", { class: "report", alt: "the report: data, model, residuals and step responses",
      title: "click to enlarge", src: await blobUrl(`/runs/${run.id}/files/report.png`) });
    report.addEventListener("click", () => report.classList.toggle("enlarged"));
    box.append(h("div", { class: "report-frame" }, report));
  } catch { /* no report for this run */ }
}
