// The operator's page: the service's own API, nothing else. Every value from the API is
// put in the page as text (never as HTML). Roles decide which buttons exist; the API
// refuses the same actions by itself.

const API = "/api/v1";
const OPERATE = new Set(["operator", "admin"]);
const GATE = new Set(["operator", "engineer", "admin"]);
const ENGINEER = new Set(["engineer", "admin"]);
const $ = (sel) => document.querySelector(sel);
let session = JSON.parse(sessionStorage.getItem("stepagent") || "null");
let closeView = () => {}; // ends the current view's event stream

// ------------------------------------------------------------------ helpers
function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === false || v == null) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else el.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c == null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

// A plan by its one name, its id (the file stem the API takes), its title beside it.
function planName(id, title) {
  return h("span", { class: "plan-name" }, h("code", { class: "plan-id" }, id),
    title ? [" ", h("span", { class: "plan-title" }, title)] : null);
}

function num(v, digits = 4) {
  if (v == null || Number.isNaN(v)) return "–";
  return Number(v).toPrecision(digits).replace(/\.?0+(e|$)/, "$1");
}

function minutes(s) { return s == null ? "–" : `${(s / 60).toFixed(1)} min`; }
// A model's warning: {code, message, numbers}; a catalog of older runs holds "code: text".
function warningText(w) { return typeof w === "string" ? w : `${w.code}: ${w.message}`; }

function say(message) {
  const el = $("#error");
  el.textContent = message || "";
  el.hidden = !message;
}

const STATUS_WORDS = {
  401: "You are not signed in, or the password is wrong.",
  403: "Your role does not allow that.",
  404: "There is no such thing here.",
  409: "That is not possible now.",
  422: "Some of what was entered is not valid.",
};

class ApiError extends Error {}

// ------------------------------------------------------------------ connection
// The page's link to the service is part of what it shows: the event stream and the API's
// answers. Lost, the values are greyed and the page says since when, and what brings the
// MVs back without it; it reconnects by itself.
const conn = {
  lostAt: null,
  streamDown: false, // a run's event stream is down: only its reconnection clears the loss
  lost() {
    if (this.lostAt) return;
    this.lostAt = new Date();
    const el = $("#connection");
    el.textContent = `connection lost at ${clockTime(this.lostAt)} — values stale. ` +
      "The DCS watchdog (or the agent's return) brings the MVs back; reconnecting…";
    el.hidden = false;
    document.body.classList.add("stale");
    for (const f of this.listeners) f(true);
  },
  ok() {
    if (!this.lostAt) return;
    this.lostAt = null;
    $("#connection").hidden = true;
    document.body.classList.remove("stale");
    for (const f of this.listeners) f(false);
  },
  listeners: new Set(),
};

function clockTime(d) {
  return d.toLocaleTimeString("en-GB", { hour12: false });
}

function sleep(ms, signal) {
  return new Promise((resolve) => {
    const t = setTimeout(resolve, ms);
    signal?.addEventListener("abort", () => { clearTimeout(t); resolve(); }, { once: true });
  });
}

// The API's health, every few seconds: a loss seen even with no stream open.
async function watchHealth() {
  for (;;) {
    try {
      const r = await fetch(`${API}/health`, { cache: "no-store" });
      if (!r.ok) throw new Error(String(r.status));
      if (!conn.streamDown) conn.ok();
    } catch { conn.lost(); }
    await sleep(conn.lostAt ? 2000 : 5000);
  }
}

async function api(path, { method = "GET", body, form, raw = false } = {}) {
  const headers = {};
  if (session) headers.Authorization = `Bearer ${session.token}`;
  let payload;
  if (form) payload = new URLSearchParams(form);
  else if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  let r;
  try {
    r = await fetch(API + path, { method, headers, body: payload });
  } catch (e) {
    conn.lost();
    throw new ApiError(`The page cannot reach the service (${e.message}).`);
  }
  if (!conn.streamDown) conn.ok();
  if (r.status === 401 && session && !path.endsWith("/approvals")) {
    signOut("Your sign-in has expired: sign in again.");
    throw new ApiError("signed out");
  }
  if (!r.ok) {
    let detail = "";
    try { detail = (await r.json()).detail; } catch { /* not JSON */ }
    if (Array.isArray(detail)) { // FastAPI's field errors: the first one, in words
      const e = detail[0];
      detail = `${(e.loc || []).slice(1).join(".") || "input"}: ${e.msg}`;
    }
    throw new ApiError(detail || STATUS_WORDS[r.status] || `The service answered ${r.status}.`);
  }
  if (raw) return r;
  return r.status === 204 ? null : r.json();
}

async function guarded(work) {
  try {
    say("");
    return await work();
  } catch (e) {
    if (e instanceof ApiError) { if (e.message !== "signed out") say(e.message); }
    else say(`Something went wrong in the page: ${e.message}`);
    return undefined;
  }
}

// An action's error beside the button pressed (``where``), not at the top of the page.
async function inPlace(where, work) {
  where.textContent = "";
  where.hidden = true;
  try {
    return await work();
  } catch (e) {
    if (e instanceof ApiError && e.message === "signed out") return undefined;
    where.textContent = e instanceof ApiError ? e.message : `The page failed: ${e.message}`;
    where.hidden = false;
    return undefined;
  }
}

async function blobUrl(path) {
  const r = await api(path, { raw: true });
  return URL.createObjectURL(await r.blob());
}

function can(roles) { return session && roles.has(session.role); }

// ------------------------------------------------------------------ sign in / out
function signOut(message) {
  session = null;
  sessionStorage.removeItem("stepagent");
  say(message || "");
  route();
}

async function signIn(ev) {
  ev.preventDefault();
  const f = new FormData(ev.target);
  await guarded(async () => {
    const got = await api("/token", { method: "POST", form: f });
    session = { token: got.access_token, role: got.role, name: f.get("username") };
    sessionStorage.setItem("stepagent", JSON.stringify(session));
    ev.target.reset();
    route();
  });
}

// ------------------------------------------------------------------ plans
function envelope(plan) {
  return h("table", {}, stopWhen(plan.stop_when),
    h("thead", {}, h("tr", {}, h("th", {}, "MV (node written)"), h("th", {}, "mode"),
      h("th", { class: "num" }, "low .. high"), h("th", { class: "num" }, "max move"),
      h("th", {}, "signal"))),
    h("tbody", {}, plan.mvs.map((m) => h("tr", {}, h("td", {}, m.node), h("td", {}, m.mode),
      h("td", { class: "num" }, `${num(m.low)} .. ${num(m.high)}`),
      h("td", { class: "num" }, num(m.max_move)),
      h("td", {}, `${m.signal} ±${num(m.amplitude)}`)))),
    h("thead", {}, h("tr", {}, h("th", {}, "CV"), h("th", {}, ""),
      h("th", { class: "num" }, "abort outside"), h("th", { class: "num" }, "relieve outside"),
      h("th", {}))),
    h("tbody", {}, plan.cvs.map((c) => h("tr", {}, h("td", {}, c.tag), h("td", {}),
      h("td", { class: "num" }, `${num(c.low)} .. ${num(c.high)}`),
      h("td", { class: "num" }, c.soft_low == null && c.soft_high == null ? "" :
        `${num(c.soft_low)} .. ${num(c.soft_high)}`), h("td", {})))));
}

// A plan's stop_when in words: when the test may end early, and how long it may go on.
function stopWhen(stop) {
  if (!stop) return null;
  const longest = stop.max_duration_s ? `; if not met by its planned end it goes on up to ${minutes(stop.max_duration_s)} in all` : "";
  return h("caption", { class: "stop-when" },
    `Ends early once every gain is within ±${num(100 * stop.gain_ci95_rel, 3)} % and every response ` +
    `within ±${num(100 * stop.dynamics_ci95_rel, 3)} % (refit every ${stop.refit_every_s ? minutes(stop.refit_every_s) : "third of a settling time"}` +
    `${stop.count_return === false ? "" : ", judged on the record left once the MVs are back and the plant has settled"}` +
    `${stop.min_duration_s > 0 ? `, at least ${minutes(stop.min_duration_s)}` : ""})${longest}.`);
}

const VERDICT_WORDS = {
  GO: ": the plant may be tested",
  WAIT: ": nothing failed, but some checks were skipped for too little history",
  "NO-GO": ": the failing checks",
};

// A plan whose nodes the DCS does not have: no checks, the nodes named.
function unavailableResult(report) {
  return h("div", { class: "gate", "data-verdict": report.verdict },
    h("p", {}, "Last check (", new Date(report.checked_at).toLocaleString(), " plant time): ",
      h("strong", { class: "state FAIL" }, "unavailable"),
      ` — ${report.unavailable}. This plan cannot be approved or started against this DCS.`));
}

function gateResult(report) {
  if (report.verdict === "UNAVAILABLE") return unavailableResult(report);
  const failing = report.results.filter((r) => r.status !== "PASS");
  const go = report.verdict === "GO";
  return h("div", { class: "gate", "data-verdict": report.verdict },
    h("p", {}, report.at_start ? "Gate at the start of the last run (" : "Last check (",
      new Date(report.checked_at).toLocaleString(), " plant time): ",
      h("strong", { class: go ? "state DONE" : "state FAIL" }, report.verdict),
      VERDICT_WORDS[report.verdict] || ""),
    failing.length ? h("ul", {}, failing.map((r) =>
      h("li", { class: r.status }, `${r.status === "SKIP" ? "skipped" : r.status} ${r.check} ${r.tag}: ${r.message}`))) : null);
}

// Why a plan's last gate should give its approver pause, or "" (fresh and GO).
function gateWarning(report) {
  if (!report) return "This plan has not been checked against the plant yet: Check now first.";
  if (report.verdict === "NO-GO") return "The last check of the plant said NO-GO: a start is refused until a check says otherwise.";
  if (report.age_s > 3600) return `The last check of the plant is ${(report.age_s / 3600).toFixed(1)} h old: check again before starting.`;
  if (report.verdict === "WAIT") return "The last check skipped some checks for too little history (WAIT).";
  return "";
}

async function plansView(view) {
  const plans = await api("/plans");
  view.append(h("h2", {}, "Plans"));
  for (const plan of plans) {
    if (!plan.valid) {
      view.append(h("div", { class: "card" }, h("h3", {}, planName(plan.id)),
        h("p", { class: "FAIL" }, `This plan cannot be used: ${plan.error}`)));
      continue;
    }
    const gate = h("div", { "aria-live": "polite" },
      plan.last_check ? gateResult(plan.last_check) : h("p", { class: "muted" }, "Not checked yet."));
    const said = h("p", { class: "action-error", role: "alert", hidden: true });
    const startButton = h("button", { type: "button", class: "primary", onclick: () => start() },
      "Start");
    const approveButton = h("button", { type: "button", onclick: () => openApprove(plan) },
      "Approve");
    const gated = (report) => { // Start refused on a NO-GO, as the API refuses it
      plan.last_check = report;
      const noGo = report?.verdict === "NO-GO";
      const unavailable = report?.verdict === "UNAVAILABLE"; // nodes the DCS does not have
      startButton.disabled = noGo || unavailable;
      approveButton.disabled = unavailable;
      startButton.title = unavailable ? report.unavailable
        : noGo ? "The last check said NO-GO: check the plant again first" : "";
      approveButton.title = unavailable ? report.unavailable : "";
    };
    gated(plan.last_check);
    const check = async () => inPlace(said, async () => {
      gate.replaceChildren(h("p", { class: "muted" }, "Checking the plant…"));
      try {
        const report = await api(`/plans/${plan.id}/check`, { method: "POST" });
        gated(report);
        gate.replaceChildren(gateResult(report));
      } catch (e) {
        gate.replaceChildren(plan.last_check ? gateResult(plan.last_check) : "");
        throw e;
      }
    });
    const start = async () => inPlace(said, async () => {
      const got = await api("/runs", { method: "POST", body: { plan: plan.id } });
      location.hash = `#/run/${got.id}`;
    });
    view.append(h("div", { class: "card", "data-plan": plan.id },
      h("h3", {}, planName(plan.id, plan.name)), h("p", { class: "muted" }, plan.description || ""),
      envelope(plan),
      h("p", {}, `Longest duration ${(plan.max_duration_s / 3600).toFixed(2)} h, scan `,
        `${num(plan.scan_s)} s. Plan hash `, h("code", {}, plan.file_sha256)),
      h("div", { class: "buttons" },
        can(GATE) ? h("button", { type: "button", onclick: check }, "Check now") : null,
        can(OPERATE) ? approveButton : null,
        can(OPERATE) ? startButton : null),
      said, gate));
  }
}

// ------------------------------------------------------------------ approve
let approving = null;

function openApprove(plan) {
  approving = plan;
  const dlg = $("#approve");
  const form = $("#approve-form");
  form.reset();
  $("#approve-title").textContent = `Approve ${plan.name}`;
  const warn = gateWarning(plan.last_check);
  $("#approve-warn").textContent = warn;
  $("#approve-warn").hidden = !warn;
  $("#approve-error").hidden = true;
  $("#approve-what").replaceChildren(
    h("p", {}, "You sign for the MVs to move only within these limits:"), envelope(plan),
    h("p", {}, "Plan hash ", h("code", {}, plan.file_sha256)));
  const until = () => {
    const hours = Number(form.valid_for_h.value);
    const kind = form.kind.value;
    $("#approve-until").textContent = kind === "manual"
      ? `Valid for one start within ${hours} h of signing (the plant's clock).`
      : "Valid for scheduled runs between the two dates above, at most the runs given.";
  };
  form.oninput = until;
  until();
  dlg.showModal();
  form.password.focus();
}

async function submitApprove(ev) {
  ev.preventDefault();
  const form = ev.target;
  const body = { password: form.password.value };
  if (form.kind.value === "manual") body.valid_for_h = Number(form.valid_for_h.value);
  else {
    body.scheduled = true;
    body.from = form.from.value ? new Date(form.from.value).toISOString() : null;
    body.until = form.until.value ? new Date(form.until.value).toISOString() : null;
    body.max_runs = Number(form.max_runs.value);
  }
  const plan = approving;
  form.password.value = "";
  await inPlace($("#approve-error"), async () => { // an error stays in the open dialog
    const got = await api(`/plans/${plan.id}/approvals`, { method: "POST", body });
    $("#approve").close();
    const card = document.querySelector(`[data-plan="${CSS.escape(plan.id)}"]`);
    if (card) card.append(h("p", { class: "approved", role: "status" },
      `Approval ${got.id} (${got.kind}) signed by ${got.approved_by}, valid until `,
      `${new Date(got.until).toLocaleString()}`,
      got.kind === "standing" ? ` for at most ${got.max_runs} scheduled runs.` : "."));
  });
}

// ------------------------------------------------------------------ runs
// Who or what ended a test early, in words (the cause codes as the run records them).
const CAUSE_WORDS = {
  operator_abort: "an operator's STOP",
  service_stopped: "the service stopped (SIGTERM)",
};

async function runsView(view) {
  const runs = await api("/runs?limit=50");
  view.append(h("h2", {}, "Runs"), h("table", { class: "runs" },
    h("thead", {}, h("tr", {}, h("th", {}, "run"), h("th", {}, "plan"), h("th", {}, "state"),
      h("th", { class: "wide" }, "by"), h("th", { class: "wide" }, "started"))),
    h("tbody", {}, runs.map((r) => h("tr", {},
      h("td", {}, h("a", { href: `#/run/${r.id}` }, r.id.slice(0, 8))), h("td", {}, planName(r.plan, r.plan_title)),
      h("td", { class: `state ${r.state}` }, r.cause ? `${r.state} (${r.cause})` : r.state),
      h("td", { class: "wide" }, `${r.requested_by} (${r.trigger})`),
      h("td", { class: "wide" }, new Date(r.created_at).toLocaleString()))))));
}

function trendSvg(points, low, high, label, soft = [null, null]) {
  const ns = "http://www.w3.org/2000/svg";
  const svg = document.createElementNS(ns, "svg");
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", label);
  svg.setAttribute("viewBox", "0 0 400 160");
  svg.setAttribute("preserveAspectRatio", "none");
  const values = points.map((p) => p[1]).concat([low, high]).filter((v) => v != null);
  // a soft limit lies inside the hard ones: it needs no room of its own
  const lo = Math.min(...values), hi = Math.max(...values);
  const span = hi - lo || 1;
  const t0 = points.length ? points[0][0] : 0;
  const t1 = points.length ? Math.max(points[points.length - 1][0], t0 + 1) : 1;
  const x = (t) => ((t - t0) / (t1 - t0)) * 400;
  const y = (v) => 150 - ((v - lo) / span) * 140;
  for (const [lim, cls] of [[low, "limit"], [high, "limit"], [soft[0], "soft-limit"], [soft[1], "soft-limit"]]) {
    if (lim == null) continue;
    const l = document.createElementNS(ns, "line");
    for (const [k, v] of Object.entries({ x1: 0, x2: 400, y1: y(lim), y2: y(lim) })) {
      l.setAttribute(k, v);
    }
    l.setAttribute("class", cls);
    svg.append(l);
  }
  const path = document.createElementNS(ns, "polyline");
  path.setAttribute("class", "line");
  path.setAttribute("points", points.map(([t, v]) => `${x(t)},${y(v)}`).join(" "));
  svg.append(path);
  return svg;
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

// An interval "[lo, hi]" of a models.json ci95 entry, or nothing.
function ci(pair) {
  return pair && pair.length === 2 ? ` [${num(pair[0])}, ${num(pair[1])}]` : "";
}

// A grade as an engineer reads it: "-" is a model not graded (its warnings say why).
function gradeText(grade) {
  return grade === "-" ? "not graded (see warnings)" : (grade || "");
}

async function results(run, box) {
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
  if (!present.some((f) => f.name === "models.json")) return;
  let models;
  try { models = await api(`/runs/${run.id}/files/models.json`); } catch { return; }
  box.append(h("table", { class: "models" },
    h("thead", {}, h("tr", {}, h("th", {}, "CV / MV"), h("th", {}, "type"),
      h("th", { class: "num" }, "gain [95 %]"), h("th", { class: "num" }, "deadtime (s) [95 %]"),
      h("th", { class: "num" }, "lag (s) [95 %]"), h("th", {}, "grade"), h("th", {}, "warnings"))),
    h("tbody", {}, models.models.map((m) => h("tr", {}, h("td", {}, `${m.pv} / ${m.mv}`),
      h("td", {}, m.type),
      h("td", { class: "num" }, `${num(m.gain)}${ci(m.ci95?.gain)}`),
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

async function runView(view, id) {
  const run = await api(`/runs/${id}`);
  const head = h("p", { role: "status", "aria-live": "polite" });
  const progressBox = h("div", { class: "values" });
  const trends = h("div", { class: "trends values" });
  const returns = h("div");
  const resultBox = h("div");
  const history = new Map(); // tag -> [[elapsed_s, value]]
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
    stopButton ? h("p", { class: "stop-line" }, stopButton, stopSaid) : null, progressBox, trends,
    returns, resultBox);

  const showState = (state, reason, cause) => {
    head.replaceChildren("State ", h("span", { class: `state ${state}`, id: "run-state" }, state),
      reason ? ` — ${reason}` : "",
      cause ? h("span", { id: "run-cause" }, ` (cause: ${CAUSE_WORDS[cause] || cause})`) : "");
    runHead.replaceChildren(`Run ${id.slice(0, 8)} (${run.plan}): `,
      h("span", { class: `state ${state}`, id: "head-state" }, state));
    runHead.hidden = false;
  };
  const showProgress = (p) => {
    progressBox.replaceChildren(
      h("p", { id: "run-progress", "data-moves": p.moves_done }, `${minutes(p.elapsed_s)} done, ${minutes(p.remaining_s)} left, `,
        `move ${p.moves_done}/${p.moves_total}`),
      limitsTable(p), modelTable(p.model));
    trends.replaceChildren(...[...p.mvs, ...p.cvs].map((t) => {
      const pts = history.get(t.tag) || [];
      if (t.value != null) pts.push([p.elapsed_s, t.value]);
      history.set(t.tag, pts.slice(-2000));
      const words = `trend of ${t.tag} against its limits ${num(t.low)} .. ${num(t.high)}${softText(t)}`;
      return h("figure", { class: "trend" }, trendSvg(pts, t.low, t.high, words, [t.soft_low, t.soft_high]),
        h("figcaption", {}, `${t.tag}: ${num(t.value, 5)} (limits ${num(t.low)} .. ${num(t.high)})${softText(t)}`));
    }));
  };
  const showEnd = async (end) => {
    showState(end.state, end.reason, end.cause);
    if (stopButton) { stopButton.remove(); stopSaid.remove(); conn.listeners.delete(onConnection); }
    returns.replaceChildren(h("h3", {}, "Each MV after the test"), h("ul", { id: "returns" },
      (end.returns || []).map((r) => h("li", { class: r.status }, `${r.node}: ${r.status} — ${r.message}`))));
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
  const ctl = new AbortController();
  closeView = () => {
    ctl.abort();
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
        { headers: { Authorization: `Bearer ${session.token}` }, signal });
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

// ------------------------------------------------------------------ models, schedules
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

async function modelsView(view) {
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
    h("td", { class: "wide" }, new Date(m.fitted_at).toLocaleString()))))));
}

async function schedulesView(view) {
  const schedules = await api("/schedules");
  view.append(h("h2", {}, "Schedules"));
  const remove = (s) => guarded(async () => {
    await api(`/schedules/${s.id}`, { method: "DELETE" });
    route();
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
      route();
    });
  });
  view.append(form);
}

// ------------------------------------------------------------------ routing
async function route() {
  closeView();
  closeView = () => {};
  const signedIn = Boolean(session);
  $("#sign-in").hidden = signedIn;
  $("#nav").hidden = !signedIn;
  const view = $("#view");
  view.replaceChildren();
  if (!signedIn) { $("#sign-in").username.focus(); return; }
  $("#who").textContent = `${session.name} (${session.role})`;
  const [, page, arg] = (location.hash || "#/plans").split("/");
  const views = { plans: plansView, runs: runsView, run: runView, models: modelsView,
    schedules: schedulesView };
  await guarded(() => (views[page] || plansView)(view, arg));
}

$("#sign-in").addEventListener("submit", signIn);
$("#sign-out").addEventListener("click", () => signOut(""));
$("#approve-form").addEventListener("submit", submitApprove);
$("#approve-cancel").addEventListener("click", () => $("#approve").close());
window.addEventListener("hashchange", route);
route();
watchHealth();
