// The Plans page: each plan's envelope, its gate, Check, Approve and Start; the approval dialog.
import { $, GATE, OPERATE, api, can, h, inPlace, minutes, num, page, planName, site, title, when,
  withUnits, zonedIso } from "./core.js";

const REFRESH_MS = 30_000; // the gates and approvals read again this often, and on focus

// ------------------------------------------------------------------ plans
// The envelope, every value with its engineering units (as the last check read them;
// "units not read yet" until a check has). Each cell carries its column's name, for the
// phone's cards (app.css).
function envelope(plan) {
  const known = [...plan.mvs, ...plan.cvs].some((t) => t.units != null);
  const cell = (label, text, cls) => h("td", { class: cls, "data-label": label }, text);
  return h("table", { class: "envelope" }, stopWhen(plan.stop_when, known),
    h("thead", {}, h("tr", {}, h("th", {}, "MV (node written)"), h("th", {}, "mode"),
      h("th", { class: "num" }, "low .. high"), h("th", { class: "num" }, "max move"),
      h("th", {}, "signal"))),
    h("tbody", {}, plan.mvs.map((m) => h("tr", {}, cell("MV", m.node), cell("mode", m.mode),
      cell("low .. high", withUnits(`${num(m.low)} .. ${num(m.high)}`, m.units), "num"),
      cell("max move", withUnits(num(m.max_move), m.units), "num"),
      cell("signal", withUnits(`${m.signal} ±${num(m.amplitude)}`, m.units))))),
    h("thead", {}, h("tr", {}, h("th", {}, "CV"), h("th", {}, ""),
      h("th", { class: "num" }, "abort outside"), h("th", { class: "num" }, "relieve outside"),
      h("th", {}))),
    h("tbody", {}, plan.cvs.map((c) => h("tr", {}, cell("CV", c.tag), h("td", { class: "empty" }),
      cell("abort outside", withUnits(`${num(c.low)} .. ${num(c.high)}`, c.units), "num"),
      c.soft_low == null && c.soft_high == null ? h("td", { class: "empty" }) :
        cell("relieve outside", withUnits(`${num(c.soft_low)} .. ${num(c.soft_high)}`, c.units), "num"),
      h("td", { class: "empty" })))));
}

// A check's units (tag -> units) put on the plan's MVs and CVs.
function withCheckedUnits(plan, units) {
  if (!units) return;
  for (const t of plan.mvs) if (units[t.node] != null) t.units = units[t.node];
  for (const t of plan.cvs) if (units[t.tag] != null) t.units = units[t.tag];
}

// A plan's stop_when in words: when the test may end early, and how long it may go on.
function stopWhen(stop, known = true) {
  const unread = known ? "" : " Engineering units are shown once a check has read them from the DCS.";
  if (!stop) return unread ? h("caption", { class: "stop-when" }, unread.trim()) : null;
  const longest = stop.max_duration_s ? `; if not met by its planned end it goes on up to ${minutes(stop.max_duration_s)} in all` : "";
  return h("caption", { class: "stop-when" },
    `Ends early once every gain is within ±${num(100 * stop.gain_ci95_rel, 3)} % and every response ` +
    `within ±${num(100 * stop.dynamics_ci95_rel, 3)} % (refit every ${stop.refit_every_s ? minutes(stop.refit_every_s) : "third of a settling time"}` +
    `${stop.count_return === false ? "" : ", judged on the record left once the MVs are back and the plant has settled"}` +
    `${stop.min_duration_s > 0 ? `, at least ${minutes(stop.min_duration_s)}` : ""})${longest}.${unread}`);
}

const VERDICT_WORDS = {
  GO: ": the plant may be tested",
  WAIT: ": nothing failed, but some checks were skipped for too little history",
  "NO-GO": ": the failing checks",
};

// A plan whose nodes the DCS does not have: no checks, the nodes named.
function unavailableResult(report) {
  return h("div", { class: "gate", "data-verdict": report.verdict },
    h("p", {}, "Last check (", h("time", { datetime: report.checked_at }, when(report.checked_at, { plant: true })), "): ",
      h("strong", { class: "state FAIL" }, "unavailable"),
      ` — ${report.unavailable}. This plan cannot be approved or started against this DCS.`));
}

function gateResult(report) {
  if (report.verdict === "UNAVAILABLE") return unavailableResult(report);
  const failing = report.results.filter((r) => r.status !== "PASS");
  const go = report.verdict === "GO";
  return h("div", { class: "gate", "data-verdict": report.verdict },
    h("p", {}, report.at_start ? "Gate at the start of the last run (" : "Last check (",
      h("time", { datetime: report.checked_at }, when(report.checked_at, { plant: true })), "): ",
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

export async function plansView(view) {
  title("Plans");
  const plans = await api("/plans");
  view.append(h("h2", {}, "Plans"));
  const cards = new Map(); // plan id -> its card's refresh
  for (const plan of plans) {
    if (!plan.valid) {
      view.append(h("div", { class: "card" }, h("h3", {}, planName(plan.id)),
        h("p", { class: "FAIL" }, `This plan cannot be used: ${plan.error}`)));
      continue;
    }
    const { card, refresh } = planCard(plan);
    cards.set(plan.id, refresh);
    view.append(card);
  }
  // The gates (another's check, a run's gate at its start) and the units, read again on a
  // modest interval and whenever the tab comes back into focus: never a stale GO.
  const again = async () => {
    let fresh;
    try { fresh = await api("/plans"); } catch { return; } // the connection line says so
    for (const p of fresh) if (p.valid && cards.has(p.id)) cards.get(p.id)(p);
  };
  const timer = setInterval(again, REFRESH_MS);
  const onFocus = () => { if (document.visibilityState === "visible") again(); };
  document.addEventListener("visibilitychange", onFocus);
  window.addEventListener("focus", onFocus);
  page.closeView = () => {
    clearInterval(timer);
    document.removeEventListener("visibilitychange", onFocus);
    window.removeEventListener("focus", onFocus);
  };
}

// One plan's card: its envelope, its gate, Check now, Approve and Start; ``refresh`` puts
// a fresh listing of the plan in it (not while a check is running).
function planCard(plan) {
  const gate = h("div", { "aria-live": "polite" });
  const showGate = () => gate.replaceChildren(plan.last_check ? gateResult(plan.last_check)
    : h("p", { class: "muted" }, "Not checked yet."));
  let shownEnvelope = envelope(plan);
  const newEnvelope = () => { const e = envelope(plan); shownEnvelope.replaceWith(e); shownEnvelope = e; };
  const said = h("p", { class: "action-error", role: "alert", hidden: true });
  const startButton = h("button", { type: "button", class: "primary", onclick: () => start() },
    "Start");
  const approveButton = h("button", { type: "button", onclick: () => openApprove(plan) },
    "Approve");
  let checking = false;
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
  showGate();
  const check = async () => inPlace(said, async () => {
    checking = true;
    gate.replaceChildren(h("p", { class: "muted" }, "Checking the plant…"));
    try {
      const report = await api(`/plans/${plan.id}/check`, { method: "POST" });
      gated(report);
      withCheckedUnits(plan, report.units);
      newEnvelope();
      showGate();
    } catch (e) {
      showGate();
      throw e;
    } finally { checking = false; }
  });
  const start = async () => inPlace(said, async () => {
    const got = await api("/runs", { method: "POST", body: { plan: plan.id } });
    location.hash = `#/run/${got.id}`;
  });
  const refresh = (fresh) => {
    if (checking) return;
    const unitsBefore = JSON.stringify([...plan.mvs, ...plan.cvs].map((t) => t.units));
    Object.assign(plan, fresh);
    gated(fresh.last_check);
    showGate();
    if (JSON.stringify([...plan.mvs, ...plan.cvs].map((t) => t.units)) !== unitsBefore) newEnvelope();
  };
  const card = h("div", { class: "card", "data-plan": plan.id },
    h("h3", {}, planName(plan.id, plan.name)), h("p", { class: "muted" }, plan.description || ""),
    shownEnvelope,
    h("p", {}, `Longest duration ${(plan.max_duration_s / 3600).toFixed(2)} h, scan `,
      `${num(plan.scan_s)} s. Plan hash `, h("code", {}, plan.file_sha256)),
    h("div", { class: "buttons" },
      can(GATE) ? h("button", { type: "button", onclick: check }, "Check now") : null,
      can(OPERATE) ? approveButton : null,
      can(OPERATE) ? startButton : null),
    said, gate);
  return { card, refresh };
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
      : `Valid for scheduled runs between the two dates above (${site.timezone}, plant time), at most the runs given.`;
  };
  form.oninput = until;
  until();
  dlg.showModal();
  form.password.focus();
}

export async function submitApprove(ev) {
  ev.preventDefault();
  const form = ev.target;
  const body = { password: form.password.value };
  if (form.kind.value === "manual") body.valid_for_h = Number(form.valid_for_h.value);
  else {
    body.scheduled = true;
    body.from = zonedIso(form.from.value); // typed in the site's zone, plant time
    body.until = zonedIso(form.until.value);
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
      when(got.until, { plant: true }),
      got.kind === "standing" ? ` for at most ${got.max_runs} scheduled runs.` : "."));
  });
}
