// The page's common parts: elements, numbers, the API and the link to the service, the
// signed-in session. Every value from the API is put in the page as text (never as HTML).
// Roles decide which buttons exist; the API refuses the same actions by itself.
export const API = "/api/v1";
export const OPERATE = new Set(["operator", "admin"]);
export const GATE = new Set(["operator", "engineer", "admin"]);
export const ENGINEER = new Set(["engineer", "admin"]);
export const $ = (sel) => document.querySelector(sel);
// The page's state: the signed-in session, the current view's closing, the router (set by
// app.js, so a signing-out here can route without importing it).
export const page = {
  session: JSON.parse(sessionStorage.getItem("stepagent") || "null"),
  closeView: () => {}, // ends the current view's event stream
  route: async () => {},
};

// ------------------------------------------------------------------ helpers
export function h(tag, attrs = {}, ...children) {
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
export function planName(id, title) {
  return h("span", { class: "plan-name" }, h("code", { class: "plan-id" }, id),
    title ? [" ", h("span", { class: "plan-title" }, title)] : null);
}

export function num(v, digits = 4) {
  if (v == null || Number.isNaN(v)) return "–";
  return Number(v).toPrecision(digits).replace(/\.?0+(e|$)/, "$1");
}

export function minutes(s) { return s == null ? "–" : `${(s / 60).toFixed(1)} min`; }
// A model's warning: {code, message, numbers}; a catalog of older runs holds "code: text".
export function warningText(w) { return typeof w === "string" ? w : `${w.code}: ${w.message}`; }

export function say(message) {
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

export class ApiError extends Error {}

// ------------------------------------------------------------------ connection
// The page's link to the service is part of what it shows: the event stream and the API's
// answers. Lost, the values are greyed and the page says since when, and what brings the
// MVs back without it; it reconnects by itself.
export const conn = {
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

export function clockTime(d) {
  return d.toLocaleTimeString("en-GB", { hour12: false });
}

export function sleep(ms, signal) {
  return new Promise((resolve) => {
    const t = setTimeout(resolve, ms);
    signal?.addEventListener("abort", () => { clearTimeout(t); resolve(); }, { once: true });
  });
}

// The API's health, every few seconds: a loss seen even with no stream open.
export async function watchHealth() {
  for (;;) {
    try {
      const r = await fetch(`${API}/health`, { cache: "no-store" });
      if (!r.ok) throw new Error(String(r.status));
      if (!conn.streamDown) conn.ok();
    } catch { conn.lost(); }
    await sleep(conn.lostAt ? 2000 : 5000);
  }
}

export async function api(path, { method = "GET", body, form, raw = false } = {}) {
  const headers = {};
  if (page.session) headers.Authorization = `Bearer ${page.session.token}`;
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
  if (r.status === 401 && page.session && !path.endsWith("/approvals")) {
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

export async function guarded(work) {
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
export async function inPlace(where, work) {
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

export async function blobUrl(path) {
  const r = await api(path, { raw: true });
  return URL.createObjectURL(await r.blob());
}

export function can(roles) { return page.session && roles.has(page.session.role); }

// ------------------------------------------------------------------ sign in / out
export function signOut(message) {
  page.session = null;
  sessionStorage.removeItem("stepagent");
  say(message || "");
  page.route();
}

// ------------------------------------------------------------------ times, units, titles
// The site's time zone (GET /site, a setting, default UTC): every absolute time is shown
// in it, with its zone, and said to be plant time (the plant's clock: the gate, the
// approvals) or wall clock (runs, models, schedules) — the two differ in a simulation.
export const site = { timezone: "UTC", loaded: false };

export async function loadSite() {
  if (site.loaded) return;
  try {
    const got = await api("/site");
    site.timezone = got.timezone || "UTC";
    site.loaded = true;
  } catch { /* the zone stays UTC, still said beside every time */ }
}

// An absolute time (ISO 8601, or a Date) as "2026-01-05 08:00:00 Europe/Amsterdam, plant
// time": in ``zone`` (default the site's), its zone named, its clock said.
export function when(iso, { plant = false, zone } = {}) {
  if (iso == null || iso === "") return "–";
  const d = iso instanceof Date ? iso : new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  const tz = zone || site.timezone || "UTC";
  let parts;
  try {
    parts = Object.fromEntries(new Intl.DateTimeFormat("en-GB", {
      timeZone: tz, year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit",
      minute: "2-digit", second: "2-digit", hourCycle: "h23",
    }).formatToParts(d).map((p) => [p.type, p.value]));
  } catch { return `${d.toISOString()} (UTC; no zone ${tz} in this browser)`; }
  const text = `${parts.year}-${parts.month}-${parts.day} ${parts.hour}:${parts.minute}:${parts.second} ${tz}`;
  return `${text}, ${plant ? "plant time" : "wall clock"}`;
}

// A value with its engineering units ("350.2 °C"), or the value alone when none are known.
export function withUnits(text, units) {
  return units ? `${text} ${units}` : text;
}

// The tab's title: the view, and what matters in it (a run's state).
export function title(...what) {
  document.title = [...what.filter(Boolean), "stepagent"].join(" — ");
}

// Plural words: "1 model", "2 models".
export function plural(n, word, many = `${word}s`) {
  return `${n} ${n === 1 ? word : many}`;
}

// A question asked in a dialog of the page (not window.confirm): resolves true on yes.
export function ask(question, yes = "Yes", no = "Cancel") {
  return new Promise((resolve) => {
    const dlg = h("dialog", { class: "ask", "aria-label": question });
    const answer = (v) => { dlg.close(); dlg.remove(); resolve(v); };
    dlg.append(h("p", {}, question), h("p", { class: "buttons" },
      h("button", { type: "button", class: "primary", onclick: () => answer(true) }, yes),
      h("button", { type: "button", onclick: () => answer(false) }, no)));
    dlg.addEventListener("cancel", () => answer(false));
    document.body.append(dlg);
    dlg.showModal();
  });
}

// A wall time typed in a form ("2026-01-04T09:00", a datetime-local's value) read in
// ``zone`` (default the site's), as ISO 8601 UTC: the browser's own zone plays no part.
export function zonedIso(local, zone) {
  if (!local) return null;
  const tz = zone || site.timezone || "UTC";
  const [date, time = "00:00"] = local.split("T");
  const [y, mo, d] = date.split("-").map(Number);
  const [hh, mm, ss = 0] = time.split(":").map(Number);
  const asUtc = Date.UTC(y, mo - 1, d, hh, mm, ss);
  const offset = (t) => { // the zone's offset from UTC at instant t, ms
    const p = Object.fromEntries(new Intl.DateTimeFormat("en-GB", { timeZone: tz, hourCycle: "h23",
      year: "numeric", month: "2-digit", day: "2-digit", hour: "2-digit", minute: "2-digit",
      second: "2-digit" }).formatToParts(new Date(t)).map((x) => [x.type, Number(x.value)]));
    return Date.UTC(p.year, p.month - 1, p.day, p.hour, p.minute, p.second) - t;
  };
  let t = asUtc - offset(asUtc);
  t = asUtc - offset(t); // once more, across a change of offset
  return new Date(t).toISOString();
}
