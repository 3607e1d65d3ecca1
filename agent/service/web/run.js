// A run's page: its state, progress, trends, STOP, the return and, at its end, the results.
import { $, API, ApiError, OPERATE, api, can, conn, h, minutes, num, page, planName, site, sleep, title, when } from "./core.js";
import { results } from "./results.js";
import { Trends, plantTime } from "./trend.js";

// Who or what ended a test early, in words (the cause codes as the run records them).
const CAUSE_WORDS = {
  operator_abort: "an operator's STOP",
  service_stopped: "the service stopped (SIGTERM)",
};

export async function runsView(view) {
  const runs = await api("/runs?limit=50");
  view.append(h("h2", {}, "Runs"), h("table", { class: "runs" },
    h("thead", {}, h("tr", {}, h("th", {}, "run"), h("th", {}, "plan"), h("th", {}, "state"),
      h("th", { class: "wide" }, "by"), h("th", { class: "wide" }, "started"))),
    h("tbody", {}, runs.map((r) => h("tr", {},
      h("td", {}, h("a", { href: `#/run/${r.id}` }, r.id.slice(0, 8))), h("td", {}, planName(r.plan, r.plan_title)),
      h("td", { class: `state ${r.state}` }, r.cause ? `${r.state} (${r.cause})` : r.state),
      h("td", { class: "wide" }, `${r.requested_by} (${r.trigger})`),
      h("td", { class: "wide" }, when(r.created_at)))))));
}

function limitsTable(progress) {
  const rows = [...progress.mvs.map((m) => ["MV", m]), ...progress.cvs.map((c) => ["CV", c])];
  return h("table", {}, h("thead", {}, h("tr", {}, h("th", {}, ""), h("th", {}, "tag"),
    h("th", { class: "num" }, "value"), h("th", { class: "num" }, "limits"))),
  h("tbody", {}, rows.map(([kind, t]) => h("tr", {}, h("td", {}, kind), h("td", {}, t.tag),
    h("td", { class: "num" }, num(t.value, 5)),
    h("td", { class: "num" }, `${num(t.low)} .. ${num(t.high)}${softText(t)}`)))));
}

// A CV's soft limits (the writer relieves it there instead of ending the test).
function softText(t) {
  if (t.soft_low == null && t.soft_high == null) return "";
  return ` (soft ${num(t.soft_low)} .. ${num(t.soft_high)})`;
}

// What happens next, and what happened: plant time now, the start and by whom, the last
// move and (while the test runs) the next, each in plant time with its zone.
function nextLine(run, p, ended) {
  const zone = site.timezone || p.zone || "UTC"; // the site's zone, as every time is shown
  const move = (m) => `${m.node} to ${num(m.value, 5)} at ${plantTime(m.time, zone)}`;
  return h("p", { id: "run-next" },
    h("span", { id: "run-now" }, `Plant time ${plantTime(p.now, zone, true)}`), " · ",
    h("span", { id: "run-started" }, `started ${plantTime(p.started_at, zone, true)} (plant time) by ${run.requested_by} (${run.trigger})`),
    " · ", h("span", { id: "run-last-move" }, p.last_move ? `last move ${move(p.last_move)}` : "no move yet"),
    ended ? "" : [" · ", h("span", { id: "run-next-move" }, p.next_move ? `next move ${move(p.next_move)}` : "no move left")]);
}

function pct(v) { return v == null ? "–" : `±${num(100 * v, 3)} %`; }

// The latest refit of the data so far (a plan with stop_when): each pair against the target.
function modelTable(model) {
  if (!model) return "";
  return h("div", { id: "run-model" },
    h("p", {}, model.sufficient ? "Models good enough: the test ends." : `Models not yet good enough: ${model.reason}`),
    h("table", {}, h("thead", {}, h("tr", {}, h("th", {}, "CV / MV"), h("th", { class: "num" }, "gain"),
      h("th", { class: "num" }, "gain 95 %"), h("th", { class: "num" }, "at planned end"),
      h("th", { class: "num" }, "response 95 %"),
      h("th", { class: "num", title: "gain / response 95 %, predicted once the MVs are back and the plant has settled" }, "once returned"),
      h("th", {}, "grade"), h("th", {}, "target"))),
    h("tbody", {}, model.pairs.map((m) => h("tr", {}, h("td", {}, `${m.pv} / ${m.mv}`),
      h("td", { class: "num" }, num(m.gain)), h("td", { class: "num" }, pct(m.gain_ci95_rel)),
      h("td", { class: "num" }, pct(m.gain_ci95_rel_at_end)),
      h("td", { class: "num" }, pct(m.dynamics_ci95_rel)),
      h("td", { class: "num returned" }, m.gain_ci95_rel_after_return == null ? "–" :
        `${pct(m.gain_ci95_rel_after_return)} / ${pct(m.dynamics_ci95_rel_after_return)}`),
      h("td", {}, m.grade),
      h("td", {}, m.met ? "met" : m.short))))));
}


export async function runView(view, id) {
  const run = await api(`/runs/${id}`);
  const head = h("p", { role: "status", "aria-live": "polite" });
  const progressBox = h("div", { class: "values" });
  const trendBox = h("div", { class: "trends charts values", id: "trends" });
  const trends = new Trends(trendBox, id);
  const returns = h("div");
  const resultBox = h("div");
  let lastProgress = null;
  let ended = !run.live;
  const stopSaid = h("span", { id: "stop-said", role: "alert" });
  // STOP: its request first, nothing awaited or computed before it; the page never
  // blocks it, even with the connection lost (it is tried, and says if it failed).
  const stop = async () => {
    try {
      await api(`/runs/${id}/stop`, { method: "POST" });
      stopSaid.textContent = "";
      head.append(" — stopping: the MVs are being walked back.");
    } catch (e) {
      stopSaid.textContent = conn.lostAt
        ? `STOP cannot reach the service (${e.message}) — the DCS watchdog (or the agent's return) brings the MVs back; press STOP again once it answers.`
        : e.message;
    }
  };
  const stopButton = can(OPERATE) ? h("button", { type: "button", class: "stop", onclick: stop },
    "STOP") : null;
  const onConnection = (lost) => {
    if (!stopButton) return;
    stopSaid.textContent = lost ? " STOP cannot reach the service now: pressed, it is still tried." : "";
  };
  conn.listeners.add(onConnection);
  if (conn.lostAt) onConnection(true);
  const runHead = $("#run-head");
  view.append(h("h2", {}, `Run ${id.slice(0, 8)} — `, planName(run.plan, run.plan_title)), head,
    stopButton ? h("p", { class: "stop-line" }, stopButton, stopSaid) : null, progressBox, trendBox,
    returns, resultBox);

  const showState = (state, reason, cause) => {
    head.replaceChildren("State ", h("span", { class: `state ${state}`, id: "run-state" }, state),
      reason ? ` — ${reason}` : "",
      cause ? h("span", { id: "run-cause" }, ` (cause: ${CAUSE_WORDS[cause] || cause})`) : "");
    runHead.replaceChildren(`Run ${id.slice(0, 8)} (${run.plan}): `,
      h("span", { class: `state ${state}`, id: "head-state" }, state));
    runHead.hidden = false;
    title(`Run ${id.slice(0, 8)} ${state}`);
  };
  const showProgress = (p) => {
    lastProgress = p;
    const done = `${minutes(p.elapsed_s)} done`;
    progressBox.replaceChildren(
      h("p", { id: "run-progress", "data-moves": p.moves_done },
        ended ? `${done}, ` : `${done}, ${minutes(p.remaining_s)} left, `,
        `move ${p.moves_done}/${p.moves_total}`),
      nextLine(run, p, ended), limitsTable(p), modelTable(p.model));
    if (!ended) trends.refresh();
  };
  const noTrend = (e) => trendBox.replaceChildren(h("p", { class: "muted" }, `No trend: ${e.message}`));
  const showEnd = async (end) => {
    ended = true;
    showState(end.state, end.reason, end.cause);
    if (stopButton) { stopButton.remove(); stopSaid.remove(); conn.listeners.delete(onConnection); }
    if (lastProgress) showProgress(lastProgress); // time left and the next move gone
    returns.replaceChildren(h("h3", {}, "Each MV after the test"), h("ul", { id: "returns" },
      (end.returns || []).map((r) => h("li", { class: r.status }, `${r.node}: ${r.status} — ${r.message}`))));
    await trends.load().catch(noTrend); // the whole record, its return and settle
    await results({ id }, resultBox);  // every end: an aborted run's data and journal too
  };
  // After a reconnection: the run as the service has it now (a state fetch).
  const reload = async () => {
    const now = await api(`/runs/${id}`);
    showState(now.state, now.reason, now.cause);
    if (now.progress && now.progress.mvs) showProgress(now.progress);
    if (!now.live) { await showEnd(now); return false; }
    return true;
  };

  showState(run.state, run.reason, run.cause);
  if (run.progress && run.progress.mvs) showProgress(run.progress);
  // From the baseline's start, after a reload too; not awaited: the events are followed
  // while a long record is read.
  if (run.live) trends.load().catch(noTrend);
  const ctl = new AbortController();
  page.closeView = () => {
    ctl.abort();
    trends.close();
    conn.listeners.delete(onConnection);
    conn.streamDown = false;
    runHead.hidden = true;
  };
  if (!run.live) { await showEnd(run); return; }
  await follow(id, ctl.signal, { state: showState, progress: showProgress, end: showEnd, reload });
}

// A live run's events, reconnected with backoff (0.5 s doubling to 10 s) whenever the
// stream breaks; each reconnection reloads the run's state first.
async function follow(id, signal, on) {
  let delay = 500;
  let broken = false;
  while (!signal.aborted) {
    try {
      if (broken) { // back: the run as the service has it now, before its events
        const live = await on.reload();
        conn.streamDown = false;
        conn.ok();
        if (!live) break; // it ended meanwhile: shown
      }
      // fetch, not EventSource: it carries the bearer token
      const r = await fetch(`${API}/runs/${id}/events`,
        { headers: { Authorization: `Bearer ${page.session.token}` }, signal });
      if (!r.ok) throw new Error(`events answered ${r.status}`);
      conn.streamDown = false;
      conn.ok();
      delay = 500;
      if (await readEvents(r, on)) break; // its end came
    } catch (e) {
      if (signal.aborted) break;
      if (e instanceof ApiError && e.message === "signed out") break;
    }
    if (signal.aborted) break;
    broken = true;
    conn.streamDown = true;
    conn.lost();
    await sleep(delay, signal);
    delay = Math.min(2 * delay, 10_000);
  }
}

// One event stream read to its close; true when it carried the run's end.
async function readEvents(r, on) {
  const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return false;
    buffer += value;
    let cut;
    while ((cut = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, cut);
      buffer = buffer.slice(cut + 2);
      const kind = (block.match(/^event: (.*)$/m) || [])[1];
      const data = JSON.parse((block.match(/^data: (.*)$/m) || [, "{}"])[1]);
      if (kind === "state") on.state(data.state, data.reason);
      else if (kind === "progress") on.progress(data);
      else if (kind === "end") { await on.end(data); return true; }
    }
  }
}

