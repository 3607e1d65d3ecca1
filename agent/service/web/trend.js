// A run's trends, drawn with uPlot (vendored: ./vendor/uplot, MIT) from the service's
// GET /runs/{id}/trend: the recorded series from the baseline's start, downsampled by the
// service to the chart's width as min/max per pixel column (no move lost), on a plant-time
// axis with the zone said; each chart's value axis in its units, the limits drawn, the
// move instants marked, a closed loop's SP and PV on one chart, the return and the settle
// after it shaded. A gap in the record (null) stays a gap. Live, the trend is fetched again
// at a modest rate: at most every 2 s, and no more often than five times what its last
// read took (at most 30 s apart).
import uPlot from "./vendor/uplot/uPlot.esm.js";
import { api, h, num, site } from "./core.js";

const COLOURS = ["#0b5cad", "#b35900", "#2f7d32", "#7b3fa0"];
const HEIGHT = 220;

// A plant instant (ISO 8601 with its offset) as the plant's zone has it, the zone said.
export function plantTime(iso, zone = "UTC", withDate = false) {
  if (!iso) return "–";
  const d = new Date(iso);
  const opts = { timeZone: zone, hour12: false, hour: "2-digit", minute: "2-digit", second: "2-digit" };
  if (withDate) Object.assign(opts, { year: "numeric", month: "2-digit", day: "2-digit" });
  return `${d.toLocaleString("en-GB", opts)} ${zone}`;
}

const epoch = (iso) => Date.parse(iso) / 1000;

// The time axis' tick labels, 24 h, in the plant's zone: seconds when the ticks are less
// than a minute apart, the date on the first tick and where the day changes.
function timeTicks(zone) {
  const part = (opts) => new Intl.DateTimeFormat("en-GB", { timeZone: zone, hour12: false, ...opts });
  const hm = part({ hour: "2-digit", minute: "2-digit" });
  const hms = part({ hour: "2-digit", minute: "2-digit", second: "2-digit" });
  const day = part({ day: "2-digit", month: "2-digit", year: "numeric" });
  return (u, splits, _axis, _space, incr) => {
    let last = "";
    return splits.map((t) => {
      const d = new Date(t * 1000);
      const clock = (incr < 60 ? hms : hm).format(d);
      const date = day.format(d);
      const shown = date !== last ? `${clock}\n${date}` : clock;
      last = date;
      return shown;
    });
  };
}
const withUnits = (v, units) => (v == null ? "–" : `${num(v)}${units ? ` ${units}` : ""}`);

// The series of one trend grouped by chart, in the order the service gave them.
function charts(trend) {
  const out = new Map();
  for (const s of trend.series) {
    if (!out.has(s.chart)) out.set(s.chart, []);
    out.get(s.chart).push(s);
  }
  return [...out.entries()];
}

// One chart's data: the trend's times (epoch s) and each series' values; a written
// series (an MV, an SP) also takes its writes made off the rows' instants (the return's
// after the last row of an aborted run; a move inside a downsampled column), undefined
// in the others there: no gap made there, none bridged.
function chartData(trend, series) {
  const t0 = epoch(trend.start);
  const xs = trend.t_s.map((t) => t0 + t);
  const written = new Set(series.filter((s) => s.role === "MV" || s.role === "SP").map((s) => s.tag));
  const seen = new Set(xs); // a write on the scan grid is in its row already
  const extra = trend.moves.filter((m) => written.has(m.node) && m.value != null && !seen.has(epoch(m.time)));
  if (!extra.length) return [xs, ...series.map((s) => s.values)];
  const rows = xs.map((x, i) => [x, series.map((s) => s.values[i])]);
  for (const m of extra) rows.push([epoch(m.time), series.map((s) => (s.tag === m.node ? m.value : undefined))]);
  rows.sort((a, b) => a[0] - b[0]);
  return [rows.map((r) => r[0]), ...series.map((_, k) => rows.map((r) => r[1][k]))];
}

// The limits of a chart's series: [value, kind, label] (hard and soft).
function limits(series) {
  const out = [];
  for (const s of series) {
    if (s.low != null) out.push([s.low, "hard", `${s.tag} low`]);
    if (s.high != null) out.push([s.high, "hard", `${s.tag} high`]);
    if (s.soft_low != null) out.push([s.soft_low, "soft", `${s.tag} soft low`]);
    if (s.soft_high != null) out.push([s.soft_high, "soft", `${s.tag} soft high`]);
  }
  return out;
}

// Limits, the move instants, the return and the settle: drawn on the plot after the lines.
function marks(trend, lims) {
  const t0 = epoch(trend.start);
  const spans = [[trend.return, "rgba(11, 92, 173, 0.12)"], [trend.settle, "rgba(47, 125, 50, 0.12)"]];
  return (u) => {
    const { ctx, bbox } = u;
    ctx.save();
    for (const [span, fill] of spans) {
      if (!span) continue;
      const a = u.valToPos(t0 + span.from_s, "x", true);
      const b = Math.max(u.valToPos(t0 + span.to_s, "x", true), a + 3);
      ctx.fillStyle = fill;
      ctx.fillRect(a, bbox.top, b - a, bbox.height);
    }
    for (const m of trend.moves) {
      const x = u.valToPos(epoch(m.time), "x", true);
      ctx.strokeStyle = m.returning ? "#0b5cad" : "#8a8f98";
      ctx.setLineDash(m.returning ? [] : [2, 3]);
      ctx.beginPath(); ctx.moveTo(x, bbox.top); ctx.lineTo(x, bbox.top + bbox.height); ctx.stroke();
    }
    for (const [v, kind] of lims) {
      const y = u.valToPos(v, "y", true);
      ctx.strokeStyle = kind === "hard" ? "#b00020" : "#9a6700";
      ctx.setLineDash(kind === "hard" ? [6, 4] : [2, 4]);
      ctx.beginPath(); ctx.moveTo(bbox.left, y); ctx.lineTo(bbox.left + bbox.width, y); ctx.stroke();
    }
    ctx.restore();
  };
}

function chartOptions(trend, series, width, lims) {
  const units = [...new Set(series.map((s) => s.units).filter(Boolean))].join(", ");
  const bounds = lims.map((l) => l[0]);
  const t0 = epoch(trend.start);
  const ends = [trend.end_s ?? 0, ...trend.moves.map((m) => m.t_s ?? 0), trend.return?.to_s ?? 0];
  return {
    width, height: HEIGHT,
    tzDate: (ts) => uPlot.tzDate(new Date(ts * 1e3), trend.zone),
    scales: {
      x: { time: true, range: () => [t0, t0 + Math.max(...ends, 1)] },
      y: { range: (u, lo, hi) => {
        const all = [lo, hi, ...bounds].filter((v) => v != null && Number.isFinite(v));
        const a = Math.min(...all), b = Math.max(...all), pad = (b - a || Math.abs(a) || 1) * 0.05;
        return [a - pad, b + pad];
      } },
    },
    axes: [{ label: `plant time (${trend.zone})`, values: timeTicks(trend.zone) },
      { label: units || "value", size: 60 }],
    series: [{ label: "plant time" }, ...series.map((s, k) => ({
      label: `${s.tag} (${s.role})`, stroke: COLOURS[k % COLOURS.length], width: 1.5,
      spanGaps: false, points: { show: false },
      paths: s.role === "MV" || s.role === "SP" || s.role === "OP" ? uPlot.paths.stepped({ align: 1 }) : undefined,
    }))],
    hooks: { draw: [marks(trend, lims)] },
  };
}

// What the chart shows, in words (its caption, and its accessible name).
function caption(trend, series, lims) {
  const zone = trend.zone;
  const parts = series.map((s) => {
    const last = [...s.values].reverse().find((v) => v != null);
    const hard = s.low != null ? `, limits ${withUnits(s.low, s.units)} .. ${withUnits(s.high, s.units)}` : "";
    const soft = s.soft_low != null || s.soft_high != null
      ? ` (soft ${num(s.soft_low)} .. ${num(s.soft_high)})` : "";
    return `${s.tag} (${s.role}) ${withUnits(last, s.units)}${hard}${soft}`;
  });
  const tags = new Set(series.map((s) => s.tag));
  const moves = trend.moves.filter((m) => tags.has(m.node));
  const made = moves.filter((m) => !m.returning);
  const back = moves.filter((m) => m.returning);
  const unit = (m) => series.find((s) => s.tag === m.node)?.units;
  if (made.length) parts.push(`${made.length} moves, the last ${withUnits(made.at(-1).value, unit(made.at(-1)))} at ${plantTime(made.at(-1).time, zone)}`);
  if (back.length) parts.push(`returned to ${withUnits(back.at(-1).value, unit(back.at(-1)))} at ${plantTime(back.at(-1).time, zone)}`);
  else if (trend.return) parts.push(`the return began at ${plantTime(trend.return.from, zone)}`);
  if (trend.settle) parts.push(`settle recorded ${plantTime(trend.settle.from, zone)} – ${plantTime(trend.settle.to, zone)}`);
  if (lims.length === 0 && !made.length) parts.push("no limits");
  return parts.join("; ");
}

// The trends of run ``id`` in ``box``: load() fetches and draws them; refresh() again at a
// modest rate (live); each chart a <figure> saying in data-* what it holds.
export class Trends {
  constructor(box, id) {
    this.box = box;
    this.id = id;
    this.plots = [];
    this.busy = false;
    this.asked = 0;
    this.next = 0; // performance.now() before which no fetch is made again
  }

  width() { return Math.max(240, Math.min(4000, Math.floor(this.box.clientWidth || 800) - 8)); }

  async load() {
    const began = performance.now();
    const asked = ++this.asked; // a later load's answer is never drawn over by an earlier
    this.busy = true;
    let rows = 0;
    try {
      const trend = await api(`/runs/${this.id}/trend?width=${this.width()}`);
      trend.zone = site.timezone || trend.zone; // shown in the site's zone, as every time is
      rows = trend.rows;
      if (asked === this.asked) this.draw(trend);
    } finally {
      this.busy = false;
      // nothing recorded yet: again soon; else after 2 s, or five times what this read
      // took (a long record), at most 30 s
      const wait = rows ? Math.min(30_000, Math.max(2000, 5 * (performance.now() - began))) : 1000;
      this.next = performance.now() + wait;
    }
  }

  // A progress event: the trend fetched again unless one is under way or was just made.
  refresh() {
    if (this.busy || performance.now() < this.next) return;
    this.load().catch(() => {}); // a failed fetch: the next progress tries again
  }

  // The view closed: its charts gone, a fetch under way never drawn.
  close() { this.asked += 1; this.clear(); }

  clear() { for (const p of this.plots) p.destroy(); this.plots = []; }

  draw(trend) {
    this.clear();
    if (!trend.start) {
      this.box.replaceChildren(h("p", { class: "muted", id: "trend-empty" }, "Nothing recorded yet."));
      return;
    }
    const width = this.width();
    this.box.replaceChildren();
    for (const [key, series] of charts(trend)) {
      const lims = limits(series);
      const data = chartData(trend, series);
      const words = caption(trend, series, lims);
      const plot = h("div", { class: "plot", role: "img", "aria-label": `trend of ${words}` });
      const soft = lims.filter((l) => l[1] === "soft").map((l) => num(l[0])).join(" .. ");
      this.box.append(h("figure", {
        class: "trend chart", "data-chart": key, "data-first": new Date(data[0][0] * 1000).toISOString(),
        "data-start": trend.start, "data-points": data[0].length, "data-moves": trend.moves.length,
        "data-return": trend.return ? trend.return.from : "", "data-soft-limits": soft,
      }, plot, h("figcaption", {}, words)));
      this.plots.push(new uPlot(chartOptions(trend, series, width, lims), data, plot));
    }
  }
}
