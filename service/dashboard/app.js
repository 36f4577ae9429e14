// windfarm-mfbo dashboard: a study list and a study page that poll the REST API.
//
// Every few seconds a page asks only for what changed (`/dashboard/studies/{id}/poll?after=N`)
// and updates its plots in place (Plotly.extendTraces for the growing series, table rows
// updated by id), so a study of a thousand evaluations costs no more per poll than a new one.
"use strict";

const API = "/api/v1";
const POLL_MS = Number(new URLSearchParams(location.search).get("poll_ms")) || 2000;
const FINAL = new Set(["succeeded", "failed"]);
const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"];
const PLOT_CONFIG = { displaylogo: false, responsive: true };
const $ = (sel, root = document) => root.querySelector(sel);

// -- API access (the key, if any, stays in this browser and goes in a header) -------------------
function authHeaders() {
  const key = localStorage.getItem("mfbo.apiKey");
  return key ? { Authorization: `Bearer ${key}` } : {};
}

async function api(path, options = {}) {
  const response = await fetch(API + path, {
    ...options,
    headers: { ...authHeaders(), ...(options.headers || {}) },
  });
  const text = await response.text();
  const body = text ? JSON.parse(text) : null;
  if (!response.ok) {
    const problems = (body && body.problems) || [];
    const message = (body && body.message) || response.statusText;
    const detail = problems
      .map((p) => `  ${p.path}: ${p.message}`)
      .filter((line) => !message.includes(line.trim().split(": ").slice(1).join(": ")))
      .join("\n");
    const hint = response.status === 401 ? "\nPaste an API key into the field at the top right: it is kept in this browser only." : "";
    throw new Error(`${message}${detail ? "\n" + detail : ""}${hint}`);
  }
  return body;
}

function showError(error) {
  const box = $("#message");
  box.textContent = error ? String(error.message || error) : "";
  box.hidden = !error;
}

// -- formatting ---------------------------------------------------------------------------------
const fmt = (v, digits = 4) => (v === null || v === undefined ? "–" : Number(v).toFixed(digits));
const coreHours = (s) => (s / 3600).toPrecision(3);

// What a running evaluation reports of its progress (an LES run's status.json, or an external
// evaluator's heartbeat): phase and percentage, time left, the gain SE against its target.
function progressText(p) {
  if (!p) return "";
  const parts = [];
  const phase = p.phase ? `${p.phase} ` : "";
  if (typeof p.fraction === "number") parts.push(`${phase}${(100 * p.fraction).toFixed(0)} %`);
  else if (p.phase) parts.push(p.phase);
  if (typeof p.eta_s === "number") {
    const left = p.eta_s >= 5400 ? `${(p.eta_s / 3600).toFixed(1)} h` : `${Math.round(p.eta_s / 60)} min`;
    parts.push(`${p.eta_is_upper_bound ? "at most " : ""}${left} left`);
  }
  if (typeof p.worst_gain_se_relative === "number") {
    const target = typeof p.target_se === "number" ? ` (target ${(100 * p.target_se).toFixed(2)} %)` : "";
    parts.push(`gain SE ${(100 * p.worst_gain_se_relative).toFixed(2)} %${target}`);
  }
  return parts.join(", ");
}
function el(tag, attrs = {}, text) {
  const node = document.createElement(tag);
  Object.assign(node, attrs);
  if (text !== undefined) node.textContent = text;
  return node;
}
function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}

function viridis(t) {
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = Math.min(Math.max(t, 0), 1) * (stops.length - 1);
  const i = Math.min(Math.floor(x), stops.length - 2);
  const f = x - i;
  const c = stops[i].map((a, k) => Math.round(a + f * (stops[i + 1][k] - a)));
  return `rgb(${c.join(",")})`;
}

// -- routing and the poll loop ------------------------------------------------------------------
let generation = 0; // bumps on every route change: an old page's poll loop then stops

function route() {
  generation += 1;
  showError(null);
  const match = location.hash.match(/^#\/study\/(\d+)/);
  const view = $("#view");
  view.replaceChildren();
  const page = match ? new StudyPage(view, Number(match[1]), generation) : new ListPage(view, generation);
  page.start().catch(showError);
}

async function loop(page) {
  while (page.generation === generation) {
    try {
      await page.poll();
      document.body.dataset.polls = String(Number(document.body.dataset.polls || 0) + 1);
    } catch (error) {
      if (page.generation === generation) showError(error);
    }
    await new Promise((resolve) => setTimeout(resolve, POLL_MS));
  }
}

async function studyAction(id, action) {
  try {
    await api(`/studies/${id}/${action}`, { method: "POST" });
    showError(null);
  } catch (error) {
    showError(error);
  }
}

function actionButtons(container, id, onDone) {
  const buttons = {};
  for (const action of ["pause", "resume", "cancel"]) {
    const button = el("button", { type: "button", className: `action-${action}` }, action);
    button.addEventListener("click", async () => {
      if (action === "cancel" && !confirm(`Cancel study ${id} for good?`)) return;
      button.disabled = true;
      await studyAction(id, action);
      onDone();
    });
    container.append(button);
    buttons[action] = button;
  }
  return (status) => {
    buttons.pause.disabled = status !== "running";
    buttons.resume.disabled = status !== "paused";
    buttons.cancel.disabled = !["running", "paused", "created"].includes(status);
  };
}

// The study's JSON export (what `POST /studies/import` reads back), saved as a file: fetched with
// the key in its header, so the download is a blob, not a link that would need the key in it.
async function exportStudy(id) {
  const response = await fetch(`${API}/studies/${id}/export?format=json`, { headers: authHeaders() });
  if (!response.ok) throw new Error(`export of study ${id}: ${response.status} ${response.statusText}`);
  const url = URL.createObjectURL(await response.blob());
  const link = el("a", { href: url, download: `study-${id}.json` });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

// -- study list -----------------------------------------------------------------------------------
class ListPage {
  constructor(root, gen) {
    this.root = root;
    this.generation = gen;
    this.rows = new Map();
  }

  async start() {
    this.root.append($("#list-template").content.cloneNode(true));
    this.setupForm().catch(showError);
    this.setupImport();
    loop(this);
  }

  async poll() {
    const studies = await api("/dashboard/studies");
    if (this.generation !== generation) return;
    $("#no-studies").hidden = studies.length > 0;
    const tbody = $("#studies tbody");
    studies.forEach((s, index) => {
      let row = this.rows.get(s.id);
      if (!row) {
        row = this.makeRow(s);
        this.rows.set(s.id, row);
      }
      if (tbody.children[index] !== row.tr) tbody.insertBefore(row.tr, tbody.children[index] || null);
      this.updateRow(row, s);
    });
  }

  makeRow(s) {
    const tr = el("tr", { className: "study-row" });
    tr.dataset.id = s.id;
    const cells = {};
    for (const name of ["id", "name", "status", "progress", "best", "gain", "fidelities", "actions"]) {
      cells[name] = el("td", { className: `c-${name}` });
      tr.append(cells[name]);
    }
    cells.name.append(el("a", { href: `#/study/${s.id}` }, s.name));
    cells.id.textContent = s.id;
    const bar = el("span");
    cells.progress.append(el("span", { className: "progress" }), el("span", { className: "progress-text" }));
    cells.progress.firstChild.append(bar);
    const setButtons = actionButtons(cells.actions, s.id, () => this.poll());
    return { tr, cells, bar, setButtons };
  }

  updateRow(row, s) {
    const { cells } = row;
    if (!cells.status.firstChild) cells.status.append(el("span"));
    setText(cells.status.firstChild, s.status);
    cells.status.firstChild.className = `status ${s.status}`;
    const { succeeded, budget } = s.progress;
    row.bar.style.width = budget ? `${Math.min(100, (100 * succeeded) / budget)}%` : "0";
    setText(cells.progress.lastChild, budget ? ` ${succeeded} / ${budget}` : ` ${succeeded}`);
    setText(cells.best, fmt(s.best && s.best.efficiency));
    setText(cells.gain, s.gain_percent === null ? "–" : `${s.gain_percent.toFixed(2)} %`);
    setText(
      cells.fidelities,
      s.fidelities
        .map((f) => `${f.name}: ${f.succeeded} / ${f.running} / ${f.queued}, ${coreHours(f.core_seconds)} h`)
        .join("; "),
    );
    row.setButtons(s.status);
  }

  async setupForm() {
    const cases = await api("/dashboard/cases");
    const select = $("#case-select");
    for (const c of cases) select.append(el("option", { value: c.file }, `${c.file} (${c.name})`));
    const fill = () => {
      const c = cases.find((x) => x.file === select.value);
      if (!c) return;
      $("#f-spec").value = JSON.stringify(c.spec, null, 2);
      $("#f-name").value = c.spec.name;
      $("#f-seed").value = c.spec.seed ?? 0;
      const opt = c.spec.optimizer || {};
      $("#f-mode").value = opt.mode || "sequential";
      $("#f-beta").value = opt.beta ?? 1;
      $("#f-tolerance").value = opt.tolerance_deg ?? 0.5;
    };
    select.addEventListener("change", fill);
    const preferred = cases.find((c) => c.file === "two_turbines_mf.yaml");
    if (preferred) select.value = preferred.file;
    fill();
    $("#create-form").addEventListener("submit", async (event) => {
      event.preventDefault();
      const result = $("#create-result");
      try {
        const spec = JSON.parse($("#f-spec").value);
        spec.name = $("#f-name").value;
        spec.seed = Number($("#f-seed").value);
        spec.optimizer = {
          ...(spec.optimizer || {}),
          mode: $("#f-mode").value,
          beta: Number($("#f-beta").value),
          tolerance_deg: Number($("#f-tolerance").value),
        };
        const study = await api("/studies", {
          method: "POST",
          headers: { "Content-Type": "application/json" },
          body: JSON.stringify(spec),
        });
        result.className = "";
        result.replaceChildren("Created ", el("a", { href: `#/study/${study.id}` }, `study ${study.id}`));
        this.poll();
      } catch (error) {
        result.className = "err";
        result.textContent = String(error.message || error);
      }
    });
  }

  setupImport() {
    $("#import-form").addEventListener("submit", async (event) => {
      event.preventDefault();
      const result = $("#import-result");
      try {
        const file = $("#import-file").files[0];
        const study = await api("/studies/import", {
          method: "POST",
          headers: { "Content-Type": "application/json" },
          body: await file.text(),
        });
        result.className = "";
        result.replaceChildren(
          "Imported as ",
          el("a", { href: `#/study/${study.id}` }, `study ${study.id}`),
          ` (${study.status}${study.status === "paused" ? ": resume it to go on" : ""})`,
        );
        this.poll();
      } catch (error) {
        result.className = "err";
        result.textContent = String(error.message || error);
      }
    });
  }
}

// -- study page -----------------------------------------------------------------------------------
class StudyPage {
  constructor(root, id, gen) {
    this.root = root;
    this.id = id;
    this.generation = gen;
    this.cursor = 0;
    this.state = null;
    this.summary = null;
    this.evaluations = new Map(); // id -> evaluation
    this.ordinal = new Map(); // id -> 1-based position in creation order
    this.plotted = new Set(); // ids of succeeded evaluations already in the convergence plot
    this.rows = new Map(); // id -> <tr>
    this.runningBest = {};
    this.cumulativeCost = {};
    this.bestShown = null;
    this.surrogateKey = null;
    this.bestKey = null;
  }

  async start() {
    this.root.append($("#study-template").content.cloneNode(true));
    const study = await api(`/studies/${this.id}`);
    this.spec = study.spec;
    this.names = this.spec.fidelities.map((f) => f.name);
    this.top = this.names.length - 1;
    this.setButtons = actionButtons($("#s-actions"), this.id, () => this.poll());
    const exportButton = el("button", { type: "button", className: "action-export" }, "export JSON");
    exportButton.title = "download this study as JSON (mfbo import, or the list page's Import, reads it back)";
    exportButton.addEventListener("click", () => exportStudy(this.id).catch(showError));
    $("#s-actions").append(exportButton);
    this.initPlots();
    const select = $("#slice-turbine");
    this.spec.controls.turbines.forEach((t, k) => select.append(el("option", { value: k }, `T${t + 1}`)));
    $("#slice-turbine-label").hidden = this.spec.controls.turbines.length < 2;
    select.addEventListener("change", () => {
      this.surrogateKey = null;
      this.pollSurrogate();
    });
    loop(this);
  }

  initPlots() {
    const names = this.names;
    // Convergence: per fidelity a marker trace (eta of each evaluation) and a best-so-far line.
    const traces = [];
    names.forEach((name, m) => {
      traces.push({ x: [], y: [], mode: "markers", type: "scatter", name: `${name}`, marker: { color: COLORS[m], size: 6 } });
      traces.push({ x: [], y: [], mode: "lines", type: "scatter", name: `${name} best so far`, line: { color: COLORS[m], shape: "hv" } });
    });
    Plotly.newPlot("plot-convergence", traces, {
      margin: { t: 10, r: 10, b: 40, l: 60 },
      xaxis: { title: { text: "evaluation" } },
      yaxis: { title: { text: "η = P / P(0) at " + names[this.top] } },
      legend: { orientation: "h" },
    }, PLOT_CONFIG);
    // Cost: cumulative core-hours per fidelity, and the all-highest-fidelity estimate.
    const costTraces = names.map((name, m) => ({ x: [], y: [], mode: "lines", name, line: { color: COLORS[m] } }));
    costTraces.push({ x: [0, 0], y: [0, 0], mode: "lines", name: `all at ${names[this.top]} (estimate)`, line: { dash: "dash", color: "#444" } });
    Plotly.newPlot("plot-cost", costTraces, {
      margin: { t: 10, r: 10, b: 40, l: 60 },
      xaxis: { title: { text: "evaluation" } },
      yaxis: { title: { text: "cumulative core-hours" } },
      legend: { orientation: "h" },
    }, PLOT_CONFIG);
  }

  async poll() {
    let more = true;
    while (more && this.generation === generation) {
      const delta = await api(`/dashboard/studies/${this.id}/poll?after=${this.cursor}&state=${encodeURIComponent(this.state || "")}`);
      if (this.generation !== generation) return;
      if (delta.summary) this.applySummary(delta.summary);
      this.state = delta.state;
      this.applyEvaluations(delta.evaluations, delta.convergence);
      this.cursor = delta.cursor;
      more = delta.more;
    }
    await Promise.all([this.pollSurrogate(), this.pollBest(), this.pollRecommendation()]);
  }

  applySummary(s) {
    this.summary = s;
    setText($("#s-name"), `${s.name} (study ${s.id})`);
    const status = $("#s-status");
    setText(status, s.status);
    status.className = `status ${s.status}`;
    const facts = [
      `best η ${fmt(s.best && s.best.efficiency)}`,
      `gain ${s.gain_percent === null ? "–" : s.gain_percent.toFixed(2) + " %"}`,
      `${s.n_evaluations} evaluations`,
      s.mode ? `mode ${s.mode}` : null,
      s.stop_reason ? `stopped: ${s.stop_reason}` : null,
    ];
    setText($("#s-facts"), facts.filter(Boolean).join(" · "));
    this.setButtons(s.status);
    this.renderQueue(s);
    this.renderCostEstimate(s);
    if (s.baseline_power) this.replotDeferred();
    const bestId = s.best ? s.best.evaluation_id : null;
    if (bestId !== this.bestShown) this.bestShown = null; // redraw the best-yaw plots
  }

  // eta of any fidelity: its farm power over the zero-yaw power at the highest fidelity
  eta(e) {
    if (e.efficiency !== null && e.efficiency !== undefined) return e.efficiency;
    const base = this.summary && this.summary.baseline_power;
    return base && e.farm_power !== null ? e.farm_power / base : null;
  }

  applyEvaluations(list, convergence) {
    const add = { x: [], y: [], traces: [] }; // one extendTraces call for all new points
    const addTo = (trace, x, y) => {
      let k = add.traces.indexOf(trace);
      if (k < 0) {
        add.traces.push(trace);
        add.x.push([]);
        add.y.push([]);
        k = add.traces.length - 1;
      }
      add.x[k].push(x);
      add.y[k].push(y);
    };
    const cost = { x: [], y: [], traces: [] };
    const costTo = (trace, x, y) => {
      let k = cost.traces.indexOf(trace);
      if (k < 0) {
        cost.traces.push(trace);
        cost.x.push([]);
        cost.y.push([]);
        k = cost.traces.length - 1;
      }
      cost.x[k].push(x);
      cost.y[k].push(y);
    };
    const hfBest = new Map(convergence.map((p) => [p.evaluation_id, p.best_efficiency]));
    let deferred = false;
    for (const e of list) {
      if (!this.ordinal.has(e.id)) this.ordinal.set(e.id, this.ordinal.size + 1);
      this.evaluations.set(e.id, e);
      this.upsertRow(e);
      if (e.status !== "succeeded" || this.plotted.has(e.id)) continue;
      const eta = this.eta(e);
      if (eta === null) {
        deferred = true; // the baseline is not in yet: plotted when it is
        continue;
      }
      this.plotted.add(e.id);
      const m = e.fidelity_index;
      const n = this.ordinal.get(e.id);
      addTo(2 * m, n, eta);
      const best = m === this.top && hfBest.has(e.id) ? hfBest.get(e.id) : Math.max(this.runningBest[m] ?? -Infinity, eta);
      this.runningBest[m] = best;
      addTo(2 * m + 1, n, best);
      this.cumulativeCost[m] = (this.cumulativeCost[m] || 0) + (e.core_seconds || 0) / 3600;
      costTo(m, n, this.cumulativeCost[m]);
    }
    if (add.traces.length) Plotly.extendTraces("plot-convergence", { x: add.x, y: add.y }, add.traces);
    if (cost.traces.length) Plotly.extendTraces("plot-cost", { x: cost.x, y: cost.y }, cost.traces);
    if (deferred && this.summary && this.summary.baseline_power) this.replotDeferred();
    setText($("#eval-count"), `(${this.evaluations.size})`);
    this.renderWorkers();
  }

  replotDeferred() {
    const pending = [...this.evaluations.values()].filter((e) => e.status === "succeeded" && !this.plotted.has(e.id));
    if (pending.length) this.applyEvaluations(pending, []);
  }

  upsertRow(e) {
    let tr = this.rows.get(e.id);
    if (!tr) {
      tr = el("tr");
      tr.dataset.id = e.id;
      for (let i = 0; i < 10; i += 1) tr.append(el("td"));
      const tbody = $("#evaluations tbody");
      tbody.insertBefore(tr, tbody.firstChild); // newest first
      this.rows.set(e.id, tr);
    }
    const duration = e.wall_time === null ? "" : e.wall_time.toFixed(3);
    const values = [
      String(e.id),
      e.fidelity,
      e.source,
      e.status,
      e.x.map((v) => v.toFixed(1)).join(", "),
      e.status === "succeeded" ? fmt(this.eta(e)) : "",
      e.worker || (e.repeat_of != null ? `${e.repeat_mirrored ? "mirror" : "repeat"} of ${e.repeat_of}` : ""),
      String(e.attempts),
      duration,
      e.error || "",
    ];
    values.forEach((v, i) => setText(tr.children[i], v));
    tr.className = `ev-${e.status}`;
  }

  renderQueue(s) {
    const tbody = $("#queue tbody");
    tbody.replaceChildren(
      ...s.fidelities.map((f) => {
        const tr = el("tr");
        for (const v of [f.name, f.queued, f.running, f.succeeded, f.failed, coreHours(f.core_seconds)]) tr.append(el("td", {}, String(v)));
        if ((f.precursor_realisations || 0) > 1) {
          // runs on several realisations of one precursor key: their gains do not compare to their SE
          tr.title = `runs on ${f.precursor_realisations} realisations of the precursor: gains compare to about 0.2-0.5 points`;
          tr.children[0].textContent = `${f.name} (${f.precursor_realisations} precursor realisations)`;
        }
        return tr;
      }),
    );
  }

  renderWorkers() {
    const now = Date.now();
    const items = [...this.evaluations.values()]
      .filter((e) => e.status === "running")
      .map((e) => {
        const left = e.lease_expires_at ? (Date.parse(e.lease_expires_at) - now) / 1000 : null;
        const lease = left === null ? "" : left > 0 ? `lease ${left.toFixed(0)} s left` : "lease EXPIRED";
        const progress = progressText(e.progress);
        return el("li", { className: "worker-run" }, `${e.worker || "?"}: evaluation ${e.id} (${e.fidelity}) ${lease}${progress ? ` · ${progress}` : ""}`);
      });
    $("#workers").replaceChildren(...(items.length ? items : [el("li", {}, "none running")]));
  }

  renderCostEstimate(s) {
    const c = s.cost;
    const estimate = c.single_fidelity_core_seconds;
    const n = Math.max(c.finished_evaluations, 1);
    Plotly.restyle("plot-cost", { x: [[0, n]], y: [[0, estimate === null ? 0 : estimate / 3600]] }, [this.names.length]);
    setText(
      $("#cost-note"),
      `${coreHours(c.core_seconds)} core-hours so far; the same ${c.finished_evaluations} evaluations all at ` +
        `${c.highest_fidelity}: ${estimate === null ? "–" : coreHours(estimate)} core-hours ` +
        `(mean ${c.highest_core_seconds_per_run === null ? "–" : c.highest_core_seconds_per_run.toPrecision(3)} core-s per run).`,
    );
  }

  // -- the yaw set to use: the surrogate's pick among noisy runs (background-computed) ---------
  async pollRecommendation() {
    const answer = await api(`/dashboard/studies/${this.id}/recommendation`);
    if (!answer.ready) return; // the previous answer stays until the new one is computed
    const r = answer.data;
    let text = "";
    if (r && r.method === "posterior") {
      const at = (x) => `[${x.map((v) => v.toFixed(2)).join(", ")}]°`;
      text =
        `recommended ${at(r.x)}: surrogate η ${r.efficiency.toFixed(5)} ± ${r.efficiency_std.toFixed(5)}` +
        ` (measured ${r.observed_efficiency.toFixed(5)}; the largest run, ${at(r.best_observed.x)}` +
        ` at η ${r.best_observed.efficiency.toFixed(5)}, is biased up by being the largest)`;
    }
    setText($("#s-recommend"), text);
  }

  // -- surrogate slice (background-computed on the server, once per BO step) --------------------
  async pollSurrogate() {
    const turbine = Number($("#slice-turbine").value || 0);
    const answer = await api(`/dashboard/studies/${this.id}/surrogate?turbine=${turbine}`);
    if (this.generation !== generation || !answer.data) return;
    const key = `${turbine}:${answer.state}:${answer.ready}`;
    if (key === this.surrogateKey) return;
    this.surrogateKey = answer.ready ? key : null;
    const d = answer.data;
    const div = $("#plot-surrogate");
    if (d.error) {
      div.replaceChildren(el("p", { className: "err" }, d.error));
      return;
    }
    const base = (this.summary && this.summary.baseline_power) || 1e6;
    const unit = this.summary && this.summary.baseline_power ? "η" : "MW";
    const traces = [];
    d.levels.forEach((level, m) => {
      const mean = level.mean.map((v) => v / base);
      const upper = level.mean.map((v, i) => (v + 2 * level.std[i]) / base);
      const lower = level.mean.map((v, i) => (v - 2 * level.std[i]) / base);
      traces.push({ x: d.x, y: upper, mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "skip", type: "scatter" });
      traces.push({ x: d.x, y: lower, mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: COLORS[m] + "33", name: `${level.name} ±2σ`, type: "scatter" });
      traces.push({ x: d.x, y: mean, mode: "lines", line: { color: COLORS[m] }, name: `${level.name} mean`, type: "scatter" });
    });
    const obs = d.observations || [];
    this.names.forEach((name, m) => {
      const mine = obs.filter((o) => o.fidelity === name);
      if (mine.length) traces.push({ x: mine.map((o) => o.x), y: mine.map((o) => o.y / base), mode: "markers", marker: { color: COLORS[m], symbol: "circle-open", size: 8 }, name: `${name} data`, type: "scatter" });
    });
    traces.push({ x: d.x, y: d.acquisition.map((v) => v / base), mode: "lines", line: { color: "#222" }, name: d.acquisition_kind, yaxis: "y2", type: "scatter" });
    const shapes = [];
    if (d.next) {
      const xn = d.next.x[d.turbine];
      shapes.push({ type: "line", x0: xn, x1: xn, yref: "paper", y0: 0, y1: 1, line: { color: "#d62728", dash: "dot" } });
      traces.push({ x: [xn], y: [Math.max(...d.acquisition) / base], mode: "markers", marker: { color: "#d62728", size: 11, symbol: "star" }, name: `next (${d.next.fidelity})`, yaxis: "y2", type: "scatter" });
    }
    Plotly.react(div, traces, {
      margin: { t: 24, r: 10, b: 40, l: 60 },
      title: { text: `step ${d.iteration}${answer.ready ? "" : " (updating…)"}`, font: { size: 12 } },
      xaxis: { title: { text: `yaw of turbine ${d.turbine_index + 1} [deg]` } },
      yaxis: { title: { text: `surrogate [${unit}]` }, domain: [0.42, 1] },
      yaxis2: { title: { text: `acquisition [${unit}]` }, domain: [0, 0.34] },
      shapes,
      legend: { orientation: "h", y: -0.2 },
    }, PLOT_CONFIG);
  }

  // -- best configuration: layout, yaw bars, per-turbine efficiency, flow field ----------------
  async pollBest() {
    const s = this.summary;
    if (!s || !s.best) return;
    if (this.bestShown === null) this.drawBestYaw(s.best, null);
    const answer = await api(`/dashboard/studies/${this.id}/best`);
    if (this.generation !== generation || !answer.data || !answer.ready) return;
    const key = answer.state;
    if (key === this.bestKey && this.bestShown !== null) return;
    this.bestKey = key;
    if (answer.data.error) {
      $("#plot-flow").replaceChildren(el("p", { className: "err" }, answer.data.error));
      return;
    }
    this.drawBestYaw(s.best, answer.data);
    this.drawTurbineEfficiency(answer.data);
    this.drawFlow(answer.data);
  }

  // Rotors are drawn `rotorScale` times their diameter where the farm is many rotors across.
  get rotorScale() {
    const { layout_x: xs, layout_y: ys } = this.spec.farm;
    const extent = Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys));
    return Math.max(1, Math.round(extent / (30 * 126)));
  }

  rotors(yaw, diameter, scale = 1) {
    const { layout_x: xs, layout_y: ys } = this.spec.farm;
    const r = (scale * diameter) / 2;
    return xs.map((x, i) => {
      const g = (yaw[i] * Math.PI) / 180; // rotor normal at angle g from the wind (+x)
      return { x: [x + r * Math.sin(g), x - r * Math.sin(g)], y: [ys[i] - r * Math.cos(g), ys[i] + r * Math.cos(g)] };
    });
  }

  drawBestYaw(best, data) {
    this.bestShown = best.evaluation_id;
    const powers = (data && data.turbine_powers) || best.yaw_deg.map(() => 0);
    const mw = powers.map((p) => p / 1e6);
    const lo = Math.min(...mw);
    const hi = Math.max(...mw);
    const diameter = (data && data.rotor_diameter) || 126;
    const { layout_x: xs, layout_y: ys } = this.spec.farm;
    const scale = this.rotorScale;
    const traces = this.rotors(best.yaw_deg, diameter, scale).map((r, i) => ({
      ...r, mode: "lines", line: { width: 6, color: viridis(hi > lo ? (mw[i] - lo) / (hi - lo) : 1) }, showlegend: false, hoverinfo: "skip",
    }));
    traces.push({
      x: xs, y: ys, mode: "markers", showlegend: false,
      marker: { size: 7, color: mw, colorscale: "Viridis", cmin: lo, cmax: hi, showscale: true, colorbar: { title: { text: "P [MW]" } } },
      text: mw.map((p, i) => `T${i + 1}: yaw ${best.yaw_deg[i].toFixed(1)}°, ${p.toFixed(3)} MW`), hoverinfo: "text",
    });
    Plotly.react("plot-layout", traces, {
      margin: { t: 10, r: 10, b: 40, l: 60 },
      xaxis: { title: { text: `x [m] (wind from the left)${scale > 1 ? `; rotors drawn ${scale}× their size` : ""}` } },
      yaxis: { title: { text: "y [m]" }, scaleanchor: "x" },
    }, PLOT_CONFIG);
    Plotly.react("plot-yaw", [{ x: best.yaw_deg.map((_, i) => `T${i + 1}`), y: best.yaw_deg, type: "bar", marker: { color: COLORS[this.top] } }], {
      margin: { t: 10, r: 10, b: 40, l: 60 },
      yaxis: { title: { text: "yaw [deg]" } },
    }, PLOT_CONFIG);
  }

  drawTurbineEfficiency(data) {
    const traces = data.fidelities
      .map((f, m) => ({ f, m }))
      .filter(({ f }) => f.efficiency)
      .map(({ f, m }) => ({ x: f.efficiency.map((_, i) => `T${i + 1}`), y: f.efficiency, type: "bar", name: f.name, marker: { color: COLORS[m] } }));
    Plotly.react("plot-turbines", traces, {
      barmode: "group",
      margin: { t: 10, r: 10, b: 40, l: 60 },
      yaxis: { title: { text: "P_i(θ*) / P_i(0)" } },
      legend: { orientation: "h" },
    }, PLOT_CONFIG);
  }

  drawFlow(data) {
    const les = data.les_flow;
    const lesDiv = $("#plot-les-flow");
    lesDiv.hidden = !les;
    if (les) {
      Plotly.react(lesDiv, [{ x: les.x, y: les.y, z: les.u, type: "heatmap", colorscale: "Viridis", colorbar: { title: { text: "u [m/s]" } } }], {
        margin: { t: 24, r: 10, b: 40, l: 60 },
        title: { text: `${les.fidelity} (LES, time-averaged), z = ${les.height.toFixed(0)} m, in the LES domain's coordinates`, font: { size: 12 } },
        xaxis: { title: { text: "x [m]" } },
        yaxis: { title: { text: "y [m]" }, scaleanchor: "x" },
      }, PLOT_CONFIG);
    }
    const flow = data.flow;
    if (!flow) {
      $("#plot-flow").replaceChildren(el("p", {}, "No FLORIS fidelity in this study."));
      return;
    }
    const traces = [{ x: flow.x, y: flow.y, z: flow.u, type: "heatmap", colorscale: "Viridis", colorbar: { title: { text: "u [m/s]" } } }];
    for (const r of this.rotors(data.yaw_deg, data.rotor_diameter || 126)) traces.push({ ...r, mode: "lines", line: { color: "#fff", width: 3 }, showlegend: false, hoverinfo: "skip" });
    Plotly.react("plot-flow", traces, {
      margin: { t: 24, r: 10, b: 40, l: 60 },
      title: { text: `${flow.fidelity} (FLORIS), z = ${flow.height} m`, font: { size: 12 } },
      xaxis: { title: { text: "x [m]" } },
      yaxis: { title: { text: "y [m]" }, scaleanchor: "x" },
    }, PLOT_CONFIG);
  }
}

// -- start ----------------------------------------------------------------------------------------
$("#key-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const key = $("#api-key").value.trim();
  if (key) localStorage.setItem("mfbo.apiKey", key);
  else localStorage.removeItem("mfbo.apiKey");
  $("#api-key").value = "";
  $("#api-key").placeholder = key ? "API key saved" : "API key";
  route(); // the page again, with the key
});
if (localStorage.getItem("mfbo.apiKey")) $("#api-key").placeholder = "API key saved";
window.addEventListener("hashchange", route);
route();
