// ttbi dashboard: plain JavaScript over the JSON API (/api/v1). The API token, when the server needs one, is
// entered once and kept in sessionStorage; every request sends it as a bearer token (never in a URL).
"use strict";

const API = "/api/v1";
const TOKEN_KEY = "ttbi-token";
const TERMINAL = ["succeeded", "failed", "cancelled"];

function authHeaders(extra = {}) {
  const token = sessionStorage.getItem(TOKEN_KEY);
  return token ? { ...extra, Authorization: `Bearer ${token}` } : extra;
}

class ApiError extends Error {}

async function api(path, options = {}) {
  const response = await fetch(API + path, { ...options, headers: authHeaders(options.headers || {}) });
  if (response.status === 401) {
    showLogin();
    throw new ApiError("this server needs an API token");
  }
  return response;
}

async function getJson(path, options) {
  const response = await api(path, options);
  const body = await response.json();
  if (!response.ok) throw new ApiError(body.detail || response.statusText);
  return body;
}

// A figure or a CSV file: fetched with the token, handed to the page as an object URL.
async function blobUrl(path) {
  const response = await api(path);
  if (!response.ok) {
    const body = await response.json().catch(() => ({}));
    throw new ApiError(body.detail || response.statusText);
  }
  return URL.createObjectURL(await response.blob());
}

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "class") node.className = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else if (value !== undefined && value !== null) node.setAttribute(key, value);
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

function say(text, isError = false) {
  const box = document.getElementById("message");
  if (!box) return;
  box.textContent = text;
  box.className = isError ? "error" : "muted";
}

function showLogin() {
  const box = document.getElementById("login");
  if (!box || box.childElementCount) return;
  const input = el("input", { id: "token", type: "password", autocomplete: "off", required: "" });
  box.append(
    el("h2", {}, "API token"),
    el("p", {}, "This server requires a token. It is kept in this browser tab only (session storage)."),
    el("form", {
      onsubmit: (event) => {
        event.preventDefault();
        sessionStorage.setItem(TOKEN_KEY, input.value.trim());
        location.reload();
      },
    }, el("label", { for: "token" }, "Token", input), el("button", { type: "submit" }, "Use token")),
  );
  box.hidden = false;
  input.focus();
}

// One timestamp format everywhere: the API sends ISO 8601 UTC; the page shows it in the browser's time zone as
// YYYY-MM-DD HH:MM:SS with the zone's offset, the UTC value in the tooltip and the datetime attribute.
function when(value) {
  if (!value) return "–";
  const moment = new Date(value);
  const pad = (n) => String(Math.abs(n)).padStart(2, "0");
  const offset = -moment.getTimezoneOffset();
  const zone = `UTC${offset < 0 ? "−" : "+"}${pad(Math.trunc(offset / 60))}:${pad(offset % 60)}`;
  const text = `${moment.getFullYear()}-${pad(moment.getMonth() + 1)}-${pad(moment.getDate())} ` +
    `${pad(moment.getHours())}:${pad(moment.getMinutes())}:${pad(moment.getSeconds())} ${zone}`;
  return el("time", { datetime: moment.toISOString(), title: moment.toISOString() }, text);
}

// ---------------------------------------------------------------- units
// Metric units come from the registry (GET /metrics): the same placeholders as solver/registry.py.
const PLACEHOLDER = { direction: "vertical|lateral", side: "left|right", point: "[A-Za-z0-9]+", i: "\\d+", k: "\\d+",
  n: "\\d+", adjacent: "(?:_prev|_next)?" };
let catalogue = null;

function metricCatalogue() {
  catalogue ??= getJson("/metrics").then((specs) => specs
    .sort((a, b) => (a.pattern.split("{").length - b.pattern.split("{").length) ||
      (Number(!a.pattern.includes("_wheel{k}")) - Number(!b.pattern.includes("_wheel{k}"))))
    .map((spec) => {
      const source = spec.pattern.replace(/[.*+?^$()|[\]\\]/g, "\\$&")
        .replace(/\{(\w+)\}/g, (_, key) => `(?<${key}>${PLACEHOLDER[key] || "[^_]+"})`);
      return { ...spec, regex: new RegExp(`^${source}$`) };
    }));
  return catalogue;
}

// The registry entry of a concrete name, its quantity with the placeholders filled in (as registry.describe does).
async function metricSpec(name) {
  for (const spec of await metricCatalogue()) {
    const match = spec.regex.exec(name);
    if (match) {
      const fill = (text) => text.replace(/\{(\w+)\}/g, (whole, key) => match.groups?.[key] ?? whole);
      return { ...spec, quantity: fill(spec.quantity), description: fill(spec.description) };
    }
  }
  return null;
}

// A stored SI value in its metric's display unit ("72.600 kN"); the unit is never left out.
function withUnit(spec, value) {
  if (value === null || value === undefined) return "–";
  if (!spec) return `${number(value)} (SI)`;
  const unit = spec.display_unit === "-" ? "(dimensionless)" : spec.display_unit;
  return `${number(value * spec.display_factor)} ${unit}`;
}

// Units of model paths (axes of a study) from the solver model's JSON schema: descriptions end in ", UNIT".
let modelSchema = null;

function unitOfDescription(description) {
  const tail = (description || "").split(", ").pop().split(" (")[0].trim();
  return /^[A-Za-zµμΩ°%·/²³⁴⁻¹-]{1,12}$/.test(tail) ? tail : null;
}

// The description and type of the field at a dotted path (through $ref, nullable anyOf and the vehicle kinds' oneOf).
function fieldAt(schema, node, parts) {
  if (!node) return null;
  if (!parts.length) {
    const types = [node.type, ...(node.anyOf || []).map((branch) => branch.type)];
    return node.description ? { description: node.description, integer: types.includes("integer") } : null;
  }
  if (node.$ref) return fieldAt(schema, schema.$defs[node.$ref.split("/").pop()], parts);
  for (const branch of [...(node.anyOf || []), ...(node.oneOf || []), ...(node.allOf || [])]) {
    const found = fieldAt(schema, branch, parts);
    if (found) return found;
  }
  const [head, ...rest] = parts;
  if (node.properties && node.properties[head]) return fieldAt(schema, node.properties[head], rest);
  if (node.items && /^\d+$/.test(head)) return fieldAt(schema, node.items, rest);
  return null;
}

async function pathUnit(path) {
  modelSchema ??= getJson("/model-schema").catch(() => ({}));
  const schema = await modelSchema;
  if (!schema.properties) return null;
  const field = fieldAt(schema, schema, path.split("."));
  if (!field) return null;
  const unit = unitOfDescription(field.description);
  return unit === "-" && field.integer ? "" : unit;  // a count or a train number: no "(dimensionless)"
}

// An axis label as the user wrote it, with the field's unit when the label is a bare number ("20 m/s", not "20").
async function paramText(path, label) {
  if (label === "" || !Number.isFinite(Number(label))) return label;
  const unit = await pathUnit(path);
  if (!unit) return label;  // no unit known (or an integer count)
  return unit === "-" ? `${label} (dimensionless)` : `${label} ${unit}`;
}

async function paramsText(params, skip = []) {
  const parts = [];
  for (const [path, label] of Object.entries(params)) {
    if (!skip.includes(path)) parts.push(`${path} = ${await paramText(path, label)}`);
  }
  return parts.join(", ") || "–";
}

// Result warnings: each row shows ⚠N with the message as tooltip; the distinct messages are listed once below.
function warningRegistry(list) {
  const numbers = new Map();
  list.replaceChildren();
  return (warnings) => (warnings || []).map((warning) => {
    let n = numbers.get(warning.message);
    if (n === undefined) {
      n = numbers.size + 1;
      numbers.set(warning.message, n);
      list.append(el("li", {}, el("span", { class: "warn" }, `⚠${n}`), " ", warning.message));
    }
    return el("span", { class: "warn", title: warning.message, "aria-label": `warning: ${warning.message}` }, `⚠${n}`);
  });
}

function eta(seconds) {
  if (seconds === null || seconds === undefined) return "–";
  if (seconds < 90) return `${Math.round(seconds)} s`;
  if (seconds < 5400) return `${Math.round(seconds / 60)} min`;
  return `${(seconds / 3600).toFixed(1)} h`;
}

function countsText(counts) {
  return Object.entries(counts).filter(([, n]) => n).map(([state, n]) => `${state} ${n}`).join(", ") || "no cases";
}

function progressCell(summary) {
  // Rounded down: 99.6 % is not done (the bar shows 100 only once every case is finished).
  const percent = Math.floor(100 * summary.progress);
  return el("span", {},
    el("progress", { max: "100", value: String(percent), "aria-label": `progress ${percent} %` }), ` ${percent} %`,
    el("div", { class: "counts" }, countsText(summary.counts)));
}

function number(value) {
  if (value === null || value === undefined) return "–";
  return Math.abs(value) >= 1e4 || (Math.abs(value) < 1e-2 && value !== 0) ? value.toExponential(3) : value.toFixed(3);
}

// Server-Sent Events over fetch (EventSource cannot send the token). Reconnects with Last-Event-ID after a drop.
async function followEvents(studyId, onEvent) {
  let lastId = null;
  for (;;) {
    try {
      const headers = lastId ? { "Last-Event-ID": lastId } : {};
      const response = await api(`/studies/${studyId}/events`, { headers });
      if (!response.ok) throw new ApiError(`events: ${response.status}`);
      const reader = response.body.getReader();
      const decoder = new TextDecoder();
      let buffer = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += decoder.decode(value, { stream: true });
        let split;
        while ((split = buffer.search(/\r?\n\r?\n/)) >= 0) {
          const block = buffer.slice(0, split);
          buffer = buffer.slice(split).replace(/^\r?\n\r?\n/, "");
          let kind = "message", data = "", id = null;
          for (const line of block.split(/\r?\n/)) {
            if (line.startsWith("event:")) kind = line.slice(6).trim();
            else if (line.startsWith("data:")) data += line.slice(5).trim();
            else if (line.startsWith("id:")) id = line.slice(3).trim();
          }
          if (id) lastId = id;
          if (data) Promise.resolve(onEvent(kind, JSON.parse(data))).catch((error) => say(error.message, true));
          if (kind === "end") return;
        }
      }
    } catch (error) {
      if (error instanceof ApiError && error.message.includes("token")) return;
    }
    say("connection lost, reconnecting…");
    await new Promise((resolve) => setTimeout(resolve, 1000));
  }
}

// ---------------------------------------------------------------- studies list
async function studiesPage() {
  const form = document.getElementById("filters");
  const params = new URLSearchParams(location.search);
  form.state.value = params.get("state") || "";
  form.name.value = params.get("name") || "";
  const query = new URLSearchParams({ limit: "20" });
  for (const key of ["state", "name", "cursor"]) if (params.get(key)) query.set(key, params.get(key));
  const body = await getJson(`/studies?${query}`);
  const rows = document.getElementById("studies");
  rows.replaceChildren(...body.items.map((s) => el("tr", {},
    el("td", {}, el("a", { href: `/studies/${s.id}` }, s.name),
      el("div", { class: "counts" }, el("code", { title: s.id }, s.id.slice(0, 8)), " · created ", when(s.created_at))),
    el("td", { class: "wide" }, s.owner || "–"),
    el("td", { class: `state ${s.state}` }, s.state),
    el("td", {}, progressCell(s)),
    el("td", { class: "wide" }, when(s.started_at)),
    el("td", {}, TERMINAL.includes(s.state) ? "–" : eta(s.eta_seconds)))));
  if (!body.items.length) rows.append(el("tr", {}, el("td", { colspan: "6" }, "No studies.")));
  const next = document.getElementById("next");
  next.hidden = !body.next_cursor;
  if (body.next_cursor) {
    const nextParams = new URLSearchParams(params);
    nextParams.set("cursor", body.next_cursor);
    next.href = `?${nextParams}`;
  }
  say(`${body.items.length} studies shown, newest first.`);
  if (body.items.some((s) => !TERMINAL.includes(s.state))) setTimeout(() => studiesPage().catch(() => {}), 3000);
}

// ---------------------------------------------------------------- the worker fleet (admin tokens only)
function seconds(value) {
  return value === null || value === undefined ? "–" : `${value < 10 ? value.toFixed(1) : Math.round(value)} s ago`;
}

function runningCase(c) {
  return el("div", {}, el("a", { href: `/cases/${c.id}` }, el("code", { title: c.id }, c.id.slice(0, 8))),
    ` ${Math.floor(100 * c.progress)} % · delivery ${c.deliveries} · heartbeat ${seconds(c.heartbeat_age_seconds)}`);
}

async function fleetPanel() {
  const response = await api("/workers");
  if (response.status === 403) return; // not an admin token: the panel stays hidden
  const body = await response.json();
  if (!response.ok) throw new ApiError(body.detail || response.statusText);
  const rows = document.getElementById("workers");
  rows.replaceChildren(...body.items.map((w) => el("tr", { "data-worker": w.name },
    el("td", {}, w.name, el("div", { class: "counts" }, `${w.host} · pid ${w.pid} · ${w.concurrency} at once`)),
    el("td", { class: `state ${w.state}` }, w.state),
    el("td", {}, seconds(w.heartbeat_age_seconds)),
    el("td", { class: "wide" }, w.version,
      el("div", { class: "counts" }, el("code", { title: w.solver_fingerprint || "" },
        (w.solver_fingerprint || "").slice(0, 12)))),
    el("td", {}, w.running_cases.length ? w.running_cases.map(runningCase) : "none"))));
  if (body.unattributed.length) {
    rows.append(el("tr", { "data-worker": "" }, el("td", {}, "no listed worker"), el("td", {}, "–"), el("td", {}, "–"),
      el("td", { class: "wide" }, "–"), el("td", {}, body.unattributed.map(runningCase))));
  }
  if (!rows.childElementCount) rows.append(el("tr", {}, el("td", { colspan: "5" }, "No worker and no running case.")));
  document.getElementById("reaper").textContent = body.reaper
    ? `Reaper: ${body.reaper} (lease until ${new Date(body.reaper_lease_expires_at).toISOString()})` : "Reaper: none";
  document.getElementById("fleet").hidden = false;
  setTimeout(() => fleetPanel().catch(() => {}), 3000);
}

// ---------------------------------------------------------------- one study
const sortState = { key: "amplification", descending: true };
const DEFECT_AXIS = "unsupported_sleepers";
const MAX_CASES_SHOWN = 2000;

function speedText(speed) {
  return `${Number(speed.toPrecision(6))} m/s`;
}

// Throughput over the study's real elapsed time: first start to its finish (or to now while it runs).
function throughputText(s) {
  if (!s.started_at) return "";
  const computed = s.counts.succeeded + s.counts.failed;
  const end = s.finished_at && TERMINAL.includes(s.state) ? new Date(s.finished_at) : new Date();
  const minutes = (end - new Date(s.started_at)) / 60000;
  if (!computed || minutes <= 0) return "";
  const reused = s.counts.reused ? ` (${s.counts.reused} reused results not counted)` : "";
  return `${(computed / minutes).toFixed(1)} cases/min: ${computed} cases computed in ${eta(minutes * 60)} ` +
    `since the first start${reused}`;
}

async function studyPage(studyId) {
  const metricSelect = document.getElementById("metric");
  let summary = await getJson(`/studies/${studyId}`);
  const definition = summary.definition || {};
  const hasBaselines = definition.baseline !== "none";
  const hasDefects = Boolean((definition.axes || {})[DEFECT_AXIS] || (definition.base || {})[DEFECT_AXIS]?.length);
  const hasHslm = JSON.stringify(definition).includes("hslm_a");

  function renderSummary(s) {
    document.getElementById("name").textContent = s.name;
    document.getElementById("ident").replaceChildren(
      "id ", el("code", {}, s.id), " · created ", when(s.created_at));
    const state = document.getElementById("state");
    state.textContent = s.state;
    state.className = `state ${s.state}`;
    document.getElementById("progress").replaceChildren(progressCell(s));
    document.getElementById("times").replaceChildren(
      "started ", when(s.started_at), " · finished ", when(s.finished_at),
      ` · ETA ${TERMINAL.includes(s.state) ? "–" : eta(s.eta_seconds)}`);
    document.getElementById("throughput").textContent = throughputText(s);
    document.getElementById("cancel").disabled = TERMINAL.includes(s.state);
    document.getElementById("retry").disabled = !(s.counts.failed || s.counts.cancelled);
  }

  async function allCases() {
    const items = [];
    let cursor = null;
    do {
      const query = new URLSearchParams({ limit: "1000" });
      if (cursor) query.set("cursor", cursor);
      const page = await getJson(`/studies/${studyId}/cases?${query}`);
      items.push(...page.items);
      cursor = page.next_cursor;
    } while (cursor && items.length < MAX_CASES_SHOWN);
    return { items, more: Boolean(cursor) };
  }

  async function renderCases() {
    const { items, more } = await allCases();
    const warn = warningRegistry(document.getElementById("case-warnings"));
    const rows = [];
    for (const c of items) {
      const progress = c.state === "running" ? ` ${Math.round(100 * c.progress)} %` : "";
      rows.push(el("tr", {},
        el("td", {}, el("a", { href: `/cases/${c.id}` }, c.id.slice(0, 8))),
        el("td", { class: "num" }, speedText(c.speed)), el("td", {}, c.defect),
        el("td", {}, await paramsText(c.params, ["train.speed", DEFECT_AXIS])),
        el("td", { class: `state ${c.state}` }, c.state + progress),
        el("td", { class: "num" }, c.wall_time === null ? "–" : `${c.wall_time.toFixed(2)} s`),
        el("td", {}, warn(c.warnings))));
    }
    document.getElementById("cases").replaceChildren(...rows);
    if (!items.length) document.getElementById("cases").append(el("tr", {}, el("td", { colspan: "7" }, "No cases.")));
    document.getElementById("cases-note").textContent = more
      ? `The first ${items.length} of ${summary.total} cases (GET /api/v1/studies/${studyId}/cases pages through all).`
      : `${items.length} cases, in study order (baselines first).`;
  }

  async function renderFailed() {
    const body = await getJson(`/studies/${studyId}/cases?state=failed&limit=200`);
    const rows = document.getElementById("failed");
    rows.replaceChildren(...body.items.map((c) => el("tr", {},
      el("td", {}, el("a", { href: `/cases/${c.id}` }, c.id.slice(0, 8))),
      el("td", { class: "num" }, speedText(c.speed)), el("td", {}, c.defect),
      el("td", { class: "error" }, c.error || ""))));
    document.getElementById("failed-section").hidden = !body.items.length;
  }

  // Why a factor table is empty: the study's layout, else the server's reason for a metric (when given).
  function noFactorsReason(reason = null) {
    if (!hasDefects) return `This study has no defect axis (${DEFECT_AXIS}): there are no defect/baseline pairs to compare.`;
    if (!hasBaselines) {
      return "This study has no intact baselines (baseline: none), so there is nothing to compare: see the cases above.";
    }
    return reason
      ? `No amplification factors of this metric: ${reason}.`
      : "No finished defect/baseline pairs yet: a row appears when a defect case and its intact baseline have " +
        "both finished.";
  }

  // The metric shown follows the study's governing one (the server's amplification summary, the same rule as
  // `ttbi run`) until the user picks another.
  let pickedByUser = false;
  async function renderMetrics(answer) {
    if (!metricSelect.options.length) {
      const done = await getJson(`/studies/${studyId}/cases?state=succeeded,reused&limit=1`);
      if (!done.items.length) return;
      const detail = await getJson(`/cases/${done.items[0].id}`);
      const names = Object.keys(detail.peaks).sort();
      metricSelect.replaceChildren(...names.map((n) => el("option", { value: n }, n)));
    }
    const names = [...metricSelect.options].map((option) => option.value);
    if (!pickedByUser && answer.metric && names.includes(answer.metric)) metricSelect.value = answer.metric;
  }

  function pickMetric(metric) {
    pickedByUser = true;
    metricSelect.value = metric;
    renderResults().catch((error) => say(error.message, true));
  }

  // Per quantity the worst factor over every span, point, side and void, and the governing one.
  async function renderWorst(answer) {
    const body = document.getElementById("worst");
    const warn = warningRegistry(document.getElementById("worst-warnings"));
    const rows = [];
    for (const r of answer.quantities) {
      const rowSpec = await metricSpec(r.metric);
      const unit = rowSpec ? ` (${rowSpec.display_unit})` : "";
      rows.push(el("tr", { class: r.metric === answer.governing?.metric ? "governing" : "" },
        el("td", {}, `${r.quantity}${unit}`),
        el("td", { class: "num" }, r.amplification === null ? "–" : r.amplification.toFixed(3)),
        el("td", {}, `${r.location ? r.location + " " : ""}`,
          el("button", { type: "button", class: "link", title: "show this metric's table and figures",
            onclick: () => pickMetric(r.metric) }, r.metric)),
        el("td", {}, el("a", { href: `/cases/${r.case_id}` }, `${r.defect} at ${speedText(r.speed)}`),
          " ", await paramsText(r.params, ["train.speed", DEFECT_AXIS]).then((t) => (t === "–" ? "" : `(${t})`))),
        el("td", { class: "num" }, withUnit(rowSpec, r.peak)),
        el("td", { class: "num" }, withUnit(rowSpec, r.baseline_peak)),
        el("td", {}, warn(r.warnings))));
    }
    body.replaceChildren(...rows);
    if (!rows.length) body.append(el("tr", {}, el("td", { colspan: "7", class: "empty" }, noFactorsReason())));
    document.getElementById("worst-caption").textContent = "Over every span, output point, side and void: the " +
      "largest defect peak / intact baseline peak of each quantity; a factor over an intact peak below " +
      `${Math.round(100 * answer.small_baseline_fraction)} % of the study's largest intact peak of its metric only ` +
      "when the quantity has no other. Pick a metric to see its table and figures.";
    const g = answer.governing;
    document.getElementById("governing").textContent = g
      ? `Governing: ${g.quantity[0].toLowerCase() + g.quantity.slice(1)}${g.location ? ", " + g.location : ""} ` +
        `(${g.metric}), ` +
        `${g.amplification.toFixed(3)} × the intact peak in ${g.defect} at ${speedText(g.speed)}.`
      : "";
    document.getElementById("without-factor").textContent = answer.without_factor.length
      ? `No factor (intact peaks 0 or not recorded): ${answer.without_factor.join(", ")}.` : "";
  }

  let rows = [];
  let emptyReason = null; // the server's reason when a metric has no amplification rows
  let spec = null;
  let paramCells = new Map();
  function renderTable() {
    const key = sortState.key;
    const value = (r) => (key === "speed" ? r.speed : key === "defect" ? r.defect : r[key]);
    rows.sort((a, b) => {
      const x = value(a), y = value(b);
      const order = typeof x === "string" ? x.localeCompare(y) : (x ?? -Infinity) - (y ?? -Infinity);
      return sortState.descending ? -order : order;
    });
    const body = document.getElementById("amplification");
    const warn = warningRegistry(document.getElementById("amplification-warnings"));
    body.replaceChildren(...rows.map((r) => el("tr", {},
      el("td", { class: "num" }, speedText(r.speed)), el("td", {}, el("a", { href: `/cases/${r.case_id}` }, r.defect)),
      el("td", {}, paramCells.get(r.case_id) || ""),
      el("td", { class: "num" }, withUnit(spec, r.peak)), el("td", { class: "num" }, withUnit(spec, r.baseline_peak)),
      el("td", { class: "num" }, r.amplification === null ? "–" : r.amplification.toFixed(3)),
      el("td", {}, warn(r.warnings)))));
    if (!rows.length) {
      body.append(el("tr", {}, el("td", { colspan: "7", class: "empty" }, noFactorsReason(emptyReason))));
    }
    for (const header of document.querySelectorAll("th[data-key]")) {
      const active = header.dataset.key === key;
      header.setAttribute("aria-sort", active ? (sortState.descending ? "descending" : "ascending") : "none");
    }
  }

  async function renderResults() {
    const answer = await getJson(`/studies/${studyId}/amplification-summary`);
    await Promise.all([renderMetrics(answer), renderWorst(answer)]);
    const metric = metricSelect.value;
    document.getElementById("results-section").hidden = false;
    document.getElementById("csv").disabled = !metric;
    if (!metric) {
      rows = [];
      emptyReason = null;
      renderTable();
      return;
    }
    spec = await metricSpec(metric);
    const unit = spec ? ` (${spec.display_unit})` : "";
    document.querySelector("th[data-key='peak'] button").textContent = `Peak${unit}`;
    document.querySelector("th[data-key='baseline_peak'] button").textContent = `Baseline peak${unit}`;
    const body = await getJson(`/studies/${studyId}/amplification?metric=${encodeURIComponent(metric)}`);
    paramCells = new Map();
    for (const r of body.items) paramCells.set(r.case_id, await paramsText(r.params, ["train.speed", DEFECT_AXIS]));
    rows = body.items;
    emptyReason = body.reason || null;
    renderTable();
    for (const [id, kind] of [["fig-heatmap", "heatmap"], ["fig-speed", "speed"], ["fig-sleepers", "sleepers"]]) {
      const img = document.getElementById(id);
      if (!rows.length) {
        img.parentElement.hidden = true;
        continue;
      }
      try {
        img.src = await blobUrl(`/studies/${studyId}/plots/${kind}?metric=${encodeURIComponent(metric)}`);
        img.alt = `${kind} plot of ${metric}`;
        img.parentElement.hidden = false;
      } catch (error) {
        img.parentElement.hidden = true;
      }
    }
  }

  const accel = (value) => (value === null || value === undefined ? "–" : `${value.toFixed(3)} m/s²`);
  const kmh = (speed) => `${(speed * 3.6).toFixed(1)} km/h (${speed.toFixed(2)} m/s)`;

  async function renderEn1991() {
    if (!hasHslm) return;
    const section = document.getElementById("en1991-section");
    section.hidden = false;
    const box = document.getElementById("en1991");
    const response = await api(`/studies/${studyId}/en1991`);
    const body = await response.json();
    if (!response.ok) {
      box.replaceChildren(el("p", { class: "muted" }, body.detail || response.statusText));
      return;
    }
    const parts = body.warnings.map((w) => el("p", { class: "warning" }, el("span", { class: "warn" }, "⚠"), " ", w));
    for (const v of body.variants) {
      const where = Object.keys(v.params).length ? await paramsText(v.params) : "";
      const trains = v.trains.map((t) => t.train);
      const bySpeed = new Map(v.trains.map((t) => [t.train, new Map(t.points.map((p) => [p.speed.toFixed(9), p]))]));
      const g = v.governing;
      parts.push(
        el("h3", {}, `${where ? where + ": " : ""}limit ${v.limit} m/s² (${v.deck_type}) — `,
          el("span", { class: v.ok ? "state succeeded" : "state failed" }, v.ok ? "pass" : "FAIL")),
        el("p", { class: "governing" }, `governing: ${g.train} at ${kmh(g.speed)}: ${accel(g.acceleration)} = ` +
          `${g.utilisation.toFixed(2)} × the limit` +
          [["max_dynamic_factor", "deflection"], ["max_dynamic_factor_moment", "moment/stress"]]
            .filter(([key]) => v[key])
            .map(([key, what]) => ` · max φ'_dyn (${what}) ${v[key].value.toFixed(3)} (-) (${v[key].train} at ` +
              `${kmh(v[key].speed)})`).join("")),
        el("div", { class: "scroll" }, el("table", { class: "en1991" },
          el("caption", { class: "muted" }, "Largest EN-filtered deck acceleration over the spans, per train and " +
            "over all trains (envelope), speed by speed"),
          el("thead", {}, el("tr", {}, el("th", { scope: "col", class: "num" }, "Speed"),
            ...trains.map((t) => el("th", { scope: "col", class: "num" }, `${t} (m/s²)`)),
            el("th", { scope: "col", class: "num" }, "Envelope (m/s²)"), el("th", { scope: "col" }, "Governing train"),
            el("th", { scope: "col" }, "Check"))),
          el("tbody", {}, ...v.envelope.map((p) => el("tr", {},
            el("td", { class: "num" }, kmh(p.speed)),
            ...trains.map((t) => el("td", { class: "num" }, accel(bySpeed.get(t).get(p.speed.toFixed(9))?.acceleration))),
            el("td", { class: "num" }, accel(p.acceleration)), el("td", {}, p.train),
            el("td", { class: p.acceleration <= v.limit ? "state succeeded" : "state failed" },
              p.acceleration <= v.limit ? "pass" : "FAIL")))),
          el("tfoot", {}, el("tr", {}, el("th", { scope: "row" }, "max over speeds"),
            ...v.trains.map((t) => el("td", { class: `num state ${t.ok ? "succeeded" : "failed"}` },
              `${accel(t.max_acceleration)} ${t.ok ? "pass" : "FAIL"}`)),
            el("td", { class: "num" }, accel(g.acceleration)), el("td", {}, g.train),
            el("td", { class: v.ok ? "state succeeded" : "state failed" }, v.ok ? "pass" : "FAIL"))))));
    }
    // The same summary drawn: envelope against speed with the limit line, and φ'_dyn against speed.
    const figures = el("div", { class: "figures" });
    for (const [kind, caption] of [
      ["en1991_envelope", "Deck acceleration against speed per train, envelope over all trains, limit of the deck type"],
      ["en1991_factor", "φ'_dyn of the deflection (solid) and of the bending moment (dashed) against speed"]]) {
      const img = el("img", { id: `fig-${kind}`, alt: caption });
      figures.append(el("figure", {}, img, el("figcaption", {}, caption)));
      blobUrl(`/studies/${studyId}/plots/${kind}`).then((url) => { img.src = url; })
        .catch((error) => say(error.message, true));
    }
    parts.push(figures);
    box.replaceChildren(...parts);
  }

  for (const header of document.querySelectorAll("th[data-key] button")) {
    header.addEventListener("click", () => {
      const key = header.parentElement.dataset.key;
      sortState.descending = sortState.key === key ? !sortState.descending : true;
      sortState.key = key;
      renderTable();
    });
  }
  const guarded = (handler) => () => handler().catch((error) => say(error.message, true));
  document.getElementById("csv").addEventListener("click", guarded(async () => {
    const metric = metricSelect.value;
    const link = el("a", {
      href: await blobUrl(`/studies/${studyId}/amplification?metric=${encodeURIComponent(metric)}&format=csv`),
      download: `amplification-${metric}.csv`,
    });
    document.body.append(link);
    link.click();
    link.remove();
  }));
  document.getElementById("cancel").addEventListener("click", guarded(async () => {
    if (!window.confirm("Cancel this study? Queued cases are cancelled now, running ones at their next check.")) return;
    await getJson(`/studies/${studyId}/cancel`, { method: "POST" });
    say("cancel requested");
  }));
  document.getElementById("retry").addEventListener("click", guarded(async () => {
    const body = await getJson(`/studies/${studyId}/retry`, { method: "POST" });
    say(`${body.requeued} case(s) queued again`);
    followEvents(studyId, onEvent);
  }));
  metricSelect.addEventListener("change", guarded(async () => {
    pickedByUser = true;
    await renderResults();
  }));

  // The case list follows every state change, at most once per 2 s (a progress event comes every 0.5 s).
  let casesDue = null;
  function refreshCases() {
    casesDue ??= setTimeout(() => {
      casesDue = null;
      renderCases().catch((error) => say(error.message, true));
    }, 2000);
  }

  let lastCounts = "";
  async function onEvent(kind, data) {
    if (data.state === "deleted") {
      say("this study has been deleted", true);
      return;
    }
    summary = { ...summary, ...data };
    renderSummary(summary);
    const counts = JSON.stringify(data.counts);
    if (data.counts.running) refreshCases();
    if (kind === "end" || counts !== lastCounts) {
      const results = (c) => c.succeeded + (c.reused || 0);
      const finishedMore = !lastCounts || results(JSON.parse(lastCounts)) !== results(data.counts);
      lastCounts = counts;
      await Promise.all([renderCases(), renderFailed(),
        ...(kind === "end" || finishedMore ? [renderResults(), renderEn1991()] : [])]);
    }
    if (kind === "end") say(`study ${data.state}`);
  }

  lastCounts = JSON.stringify(summary.counts);
  renderSummary(summary);
  await Promise.all([renderCases(), renderFailed(), renderResults(), renderEn1991()]);
  say("");
  followEvents(studyId, onEvent);
}

// ---------------------------------------------------------------- one case
async function casePage(caseId) {
  const c = await getJson(`/cases/${caseId}`);
  document.getElementById("name").textContent = `${c.defect} at ${speedText(c.speed)}`;
  document.getElementById("study").href = `/studies/${c.study_id}`;
  const state = document.getElementById("state");
  state.textContent = c.state + (c.error ? ` — ${c.error}` : "");
  state.className = `state ${c.state}`;
  const params = [];
  for (const [path, label] of Object.entries(c.params)) {
    params.push(el("tr", {}, el("th", { scope: "row" }, path), el("td", {}, await paramText(path, label))));
  }
  document.getElementById("params").replaceChildren(...params);
  document.getElementById("model").textContent = JSON.stringify(c.model, null, 2);
  document.getElementById("timing").replaceChildren(
    "started ", when(c.started_at), " · finished ", when(c.finished_at),
    ` · solver ${c.wall_time ? c.wall_time.toFixed(2) + " s" : "–"}`);
  const warn = warningRegistry(document.getElementById("case-warnings"));
  const warned = (name) => (c.warnings || []).filter((w) => !w.metrics.length ||
    w.metrics.some((pattern) => new RegExp(`^${pattern.replace(/[.+?^$()|[\]\\]/g, "\\$&").replace(/\*/g, ".*")
      .replace(/\{\w+\}/g, "[^_]+")}$`).test(name)));
  const peaks = [];
  for (const [name, value] of Object.entries(c.peaks).sort()) {
    const spec = await metricSpec(name);
    peaks.push(el("tr", {}, el("td", {}, name), el("td", {}, spec ? spec.quantity : ""),
      el("td", { class: "num" }, withUnit(spec, value)), el("td", {}, warn(warned(name)))));
  }
  document.getElementById("peaks").replaceChildren(...peaks);
  if (!peaks.length) {
    document.getElementById("peaks").append(el("tr", {}, el("td", { colspan: "4", class: "empty" },
      TERMINAL.includes(c.state) || c.state === "reused" ? "No peaks stored for this case." : "No peaks yet: the case has not finished.")));
  }
  // The stored channels are the study's `channels` when the model keeps series: no need to download the series.
  const study = await getJson(`/studies/${c.study_id}`);
  const keeps = c.model?.output?.keep_series !== false;
  const channels = keeps && c.result_case_id ? (study.definition?.channels || []) : [];
  const figures = document.getElementById("histories");
  if (!channels.length) {
    figures.append(el("p", { class: "muted" }, c.result_case_id
      ? "No time histories stored for this case (the study's channels list is empty or output.keep_series is false)."
      : "No time histories yet: the case has no result."));
  }
  for (const channel of channels) {
    const img = el("img", { alt: `${channel}: this case and its intact baseline` });
    figures.append(el("figure", {}, img, el("figcaption", {}, `${channel} (intact baseline overlaid)`)));
    const path = `/studies/${c.study_id}/plots/history?case=${caseId}&channel=${encodeURIComponent(channel)}` +
      `&metric=${encodeURIComponent(channel)}`;
    blobUrl(path).then((url) => { img.src = url; }).catch((error) => say(error.message, true));
  }
  say("");
}

function start(page, id) {
  const run = { studies: studiesPage, study: studyPage, case: casePage }[page];
  run(id).catch((error) => say(error.message, true));
  if (page === "studies") fleetPanel().catch(() => {});
}
