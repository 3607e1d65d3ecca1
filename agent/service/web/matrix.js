// The model matrix: CVs × MVs then DVs, each cell the curve the export writes (from the
// API's /matrix, built by the export's own rules: the page computes nothing) with its
// 95 % band, gain with units, deadtime and grade; a zeroed cell grey, saying why. A cell
// links to its run and shows its model's row in the catalog below.
import { api, h, num } from "./core.js";

const SVG = "http://www.w3.org/2000/svg";
const W = 160, H = 72;

function svg(tag, attrs) {
  const el = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v));
  return el;
}

// The cell's curve from the step (t = 0, value 0) on, with its band where it has one.
function cellChart(cell, interval) {
  const y = [0, ...cell.response];
  const low = cell.low ? [0, ...cell.low] : null;
  const high = cell.high ? [0, ...cell.high] : null;
  const all = y.concat(low || [], high || []);
  const lo = Math.min(0, ...all), hi = Math.max(0, ...all);
  const span = hi - lo || 1;
  const n = y.length - 1 || 1;
  const px = (k) => ((k / n) * W).toFixed(1);
  const py = (v) => (H - 4 - ((v - lo) / span) * (H - 8)).toFixed(1);
  const chart = svg("svg", { viewBox: `0 0 ${W} ${H}`, class: "cell-chart", role: "img",
    "aria-label": `step response of ${cell.cv} to ${cell.independent}, ${num(n * interval / 60, 3)} min` });
  chart.append(svg("line", { x1: 0, x2: W, y1: py(0), y2: py(0), class: "zero" }));
  if (low && high) {
    const edge = high.map((v, k) => `${px(k)},${py(v)}`)
      .concat(low.map((v, k) => `${px(k)},${py(v)}`).reverse());
    chart.append(svg("polygon", { points: edge.join(" "), class: "band" }));
  }
  chart.append(svg("polyline", { points: y.map((v, k) => `${px(k)},${py(v)}`).join(" "),
    class: "curve" }));
  return chart;
}

function showModel(id) {
  const row = document.getElementById(`model-${id}`);
  if (!row) return;
  document.querySelectorAll("tr.picked").forEach((r) => r.classList.remove("picked"));
  row.classList.add("picked");
  row.scrollIntoView({ block: "center" });
}

function cellView(cell, interval) {
  const facts = cell.model_id == null ? [h("div", {}, "no model")] : [
    h("div", { class: "cell-gain" }, `K ${num(cell.include ? cell.gain : cell.fitted_gain)} ${cell.gain_units}`),
    h("div", {}, `θ ${num(cell.deadtime_s)} s · τ ${num(cell.lag_s)} s`),
    h("div", {}, `grade ${cell.grade}`),
  ];
  if (!cell.include) facts.push(h("div", { class: "cell-reason" }, `zeroed: ${cell.reason}`));
  if (cell.monitor) {
    // The model-quality monitoring's latest verdict: holds, drifting (with its figure), not excited.
    const m = cell.monitor;
    const said = m.verdict === "drifting" && m.figure ? `drifting: ${m.figure}` : m.verdict;
    facts.push(h("div", { class: `cell-monitor monitor-${m.verdict.replace(" ", "-")}`,
      title: `judged on ${m.window_start} .. ${m.window_end}` }, `monitor: ${said}`));
  }
  const links = cell.model_id == null ? null : h("div", { class: "cell-links" },
    h("button", { type: "button", class: "link", onclick: () => showModel(cell.model_id) },
      `model ${cell.model_id}`),
    " ", h("a", { href: `#/run/${cell.run_id}` }, `run ${cell.run_id.slice(0, 8)}`));
  return h("td", { class: cell.include ? "cell" : "cell zeroed", "data-cv": cell.cv,
    "data-independent": cell.independent, "data-model": cell.model_id },
  cell.model_id == null ? null : cellChart(cell, interval), facts, links);
}

// The matrix of ``query`` ({run} or {instance}) as a section of the Models view.
export async function matrixSection(query) {
  const m = await api(`/matrix?${new URLSearchParams(query)}`);
  const byCell = new Map(m.cells.map((c) => [`${c.cv}\u0000${c.independent}`, c]));
  const head = h("tr", {}, h("th", {}, "CV \\ input"), m.independents.map((i) =>
    h("th", { class: "ind" }, i.tag, h("div", { class: "muted" }, `${i.role.toUpperCase()}, ${i.units || "?"}`))));
  const rows = m.cvs.map((cv) => h("tr", {}, h("th", { class: "cv" }, cv.tag,
    h("div", { class: "muted" }, `${cv.units || "?"}${cv.ramp ? ", ramp" : ""}`)),
  m.independents.map((i) => cellView(byCell.get(`${cv.tag}\u0000${i.tag}`), m.interval_s))));
  return h("section", { class: "matrix-view" },
    h("p", { class: "muted" }, `${m.source}: ${m.n_coefficients} coefficients at ${num(m.interval_s)} s `
      + `(time to steady state ${num(m.time_to_steady_state_s / 60, 3)} min), each curve as the export writes it, `
      + "its 95 % band shaded; grey: zeroed (grade D, ungraded or no model), as the export zeroes it."),
    h("div", { class: "matrix-frame" }, h("table", { class: "matrix" }, h("thead", {}, head),
      h("tbody", {}, rows))),
    m.left_out.length ? h("p", { class: "muted left-out" }, `Left out: ${m.left_out.join("; ")}`) : null);
}
