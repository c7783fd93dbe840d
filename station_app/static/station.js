// The station screen: starts an approved test, follows the run by server-sent events, answers prompts, aborts.
"use strict";
(function () {
  const csrf = document.querySelector('meta[name="csrf-token"]').content;
  const $ = (id) => document.getElementById(id);
  const charts = {};
  const delays = window.stationDelays = [];  // read by tests/benchmarks/station_latency.py
  let state = null;

  async function post(path, body) {
    const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json", "X-CSRF-Token": csrf },
                                  body: JSON.stringify(body || {}) });
    const data = await r.json().catch(() => ({}));
    if (!r.ok) throw new Error(data.error || data.detail || ("HTTP " + r.status));
    return data;
  }

  function text(el, value) { el.textContent = value == null ? "" : String(value); }

  $("start-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    text($("start-error"), "");
    const serials = [...document.querySelectorAll("input.serial")].map((i) => i.value.trim());
    $("start-button").disabled = true;
    try { await post("/api/start", { test: $("test").value, serials }); }
    catch (err) { text($("start-error"), err.message); }
    finally { $("start-button").disabled = false; }
  });
  $("abort").addEventListener("click", async () => {
    if (!window.confirm("Abort the run? The table is stopped and the data kept; the run is marked aborted.")) return;
    try { await post("/api/abort"); } catch (err) { window.alert(err.message); }
  });
  $("prompt-done").addEventListener("click", () => answer("done"));
  $("prompt-cancel").addEventListener("click", () => {
    if (window.confirm("Cancel the run at this prompt?")) answer("cancel");
  });
  $("again").addEventListener("click", () => { state = { phase: "idle" }; show(); });

  async function answer(what) {
    const prompt = state && state.prompt;
    if (!prompt) return;
    try { await post("/api/prompt", { id: prompt.id, answer: what }); } catch (err) { window.alert(err.message); }
  }

  function chart(key, el, title, labels, unit) {
    const series = [{}].concat(labels.map((l, i) => ({ label: l, stroke: ["#2456c7", "#c2410c", "#15803d", "#7c3aed"][i % 4] })));
    const u = new uPlot({ title, width: Math.max(400, el.clientWidth || 700), height: 200, series,
                          axes: [{ label: "bench time (s)" }, { label: unit }], scales: { x: { time: false } } },
                        [[]].concat(labels.map(() => [])), el);
    charts[key] = { u, data: [[]].concat(labels.map(() => [])) };
  }

  function resetCharts() {
    for (const k of Object.keys(charts)) { charts[k].u.destroy(); delete charts[k]; }
    $("chart-table").replaceChildren(); $("chart-gyro").replaceChildren();
    if (!state.axes) return;
    chart("table angle", $("chart-table"), "table angle", state.axes, "deg");
    chart("table rate", $("chart-table"), "table rate", state.axes, "deg/s");
    for (const imu of state.imus) chart(imu + " gyro", $("chart-gyro"), imu + " gyro", ["x", "y", "z"], "deg/s");
  }

  const WINDOW = 6000;  // points kept on a chart: 5 min of bench time
  function addPoints(series) {
    for (const [name, rows] of Object.entries(series)) {
      const c = charts[name];
      if (!c) continue;
      for (const row of rows) {
        if (name === "table angle" && c.data[0].length) {  // an axis wrapping past +-180 deg: a gap, not a line across
          const last = c.data.map((col) => col[col.length - 1]);
          const jump = row.map((v, i) => i > 0 && last[i] != null && Math.abs(v - last[i]) > 180);
          if (jump.some(Boolean)) {
            const gap = last.map((v, i) => (i === 0 ? (v + row[0]) / 2 : jump[i] ? null : v));
            for (let i = 0; i < c.data.length; i++) c.data[i].push(gap[i]);
          }
        }
        for (let i = 0; i < c.data.length; i++) c.data[i].push(row[i]);
      }
      const extra = c.data[0].length - WINDOW;
      if (extra > 0) c.data.forEach((col) => col.splice(0, extra));
    }
  }
  function countPoints() {  // for tests and the latency benchmark: the first IMU's plotted gyro points
    const c = state.imus && charts[state.imus[0] + " gyro"];
    document.body.dataset.points = String(c ? c.data[0].length : 0);
  }
  function drawCharts() { for (const c of Object.values(charts)) c.u.setData(c.data); }

  function stepList() {
    const ol = $("steps");
    ol.replaceChildren(...state.steps.map((s) => {
      const li = document.createElement("li");
      li.id = "step-" + s.index;
      li.className = s.status;
      li.textContent = s.name + " (" + s.kind + ")";
      return li;
    }));
  }

  function progress() {
    const steps = state.steps || [];
    const total = state.estimated_s || 1;
    const cur = state.current;
    let done = 0;
    if (cur != null && steps[cur]) done = steps[cur].estimated_start + Math.min(steps[cur].estimated_duration,
                                                                                 Math.max(0, (state.t || 0) - (steps[cur].t_start || 0)));
    const fraction = Math.min(1, done / total);
    $("progress-bar").style.width = (100 * fraction).toFixed(1) + "%";
    const completed = steps.filter((s) => s.status === "complete").length;
    const eta = Math.max(0, total - done);
    text($("progress-text"), (cur != null ? "step " + (cur + 1) + " of " + steps.length + ": " + steps[cur].name + " · " : "")
         + completed + " complete · about " + Math.round(eta) + " s of bench time left");
  }

  function links() {
    $("links").hidden = !Object.keys(state.links || {}).length;  // an in-process simulation has no links
    const body = $("links").querySelector("tbody");
    body.replaceChildren(...Object.entries(state.links || {}).map(([dev, counters]) => {
      const tr = document.createElement("tr");
      const a = document.createElement("td"); a.textContent = dev;
      const b = document.createElement("td");
      b.textContent = Object.entries(counters).map(([k, v]) => k + " " + v).join(", ");
      tr.append(a, b);
      return tr;
    }));
    $("faults").replaceChildren(...(state.faults || []).map((f) => { const li = document.createElement("li"); li.textContent = f; return li; }));
  }

  function showPrompt() {
    const p = state.prompt;
    $("prompt").hidden = !p;
    if (p) text($("prompt-message"), p.message);
  }

  function showResult() {
    const r = state.result;
    const outcome = state.error ? "error" : (r ? r.batch : "");
    const el = $("outcome");
    el.className = "outcome " + String(outcome).replace(/ /g, "-");
    text(el, state.error ? "ERROR" : String(outcome).toUpperCase());
    el.dataset.outcome = outcome;
    $("dut-outcomes").replaceChildren(...((r && r.duts) || []).map((d) => {
      const li = document.createElement("li");
      li.textContent = d.serial + ": " + d.outcome.toUpperCase() + (d.reasons.length ? " (" + d.reasons.join("; ") + ")" : "");
      return li;
    }));
    text($("result-reason"), state.error || (r && r.status !== "complete" ? "run " + r.status + ": " + r.reason : ""));
    const items = [];
    const link = (label, href) => { const li = document.createElement("li"); const a = document.createElement("a");
                                     a.href = href; a.textContent = label; li.append(a); items.push(li); };
    if (r && r.record) link("acceptance record", "/runs/" + r.run_id + "/" + r.record);
    if (r && r.report) link("HTML report", "/runs/" + r.run_id + "/" + r.report);
    for (const d of (r && r.duts) || []) for (const f of d.files) link(f, "/runs/" + r.run_id + "/" + f);
    $("result-links").replaceChildren(...items);
    $("result-warnings").replaceChildren(...[...((r && r.refused) || []), ...((r && r.warnings) || [])].map((w) => {
      const li = document.createElement("li"); li.textContent = w; return li; }));
  }

  function show() {
    const phase = state.phase || "idle";
    $("start").hidden = phase !== "idle";  // after a run, "New test" brings it back
    $("live").hidden = phase === "idle";
    $("result").hidden = phase !== "done";
    $("abort").hidden = phase !== "running";
    document.body.dataset.phase = phase;
    if (phase === "idle") return;
    text($("test-name"), state.test);
    text($("phase"), phase);
    text($("serials"), Object.entries(state.serials || {}).map(([imu, s]) => imu + ": " + s).join(", "));
    text($("started-by"), state.user);
    progress(); links(); showPrompt();
    if (phase === "done") showResult();
  }

  function onMessage(m) {
    switch (m.type) {
      case "state":
        state = m.state; stepList(); resetCharts(); addPoints(state.points || {}); drawCharts(); countPoints(); break;
      case "points": {
        addPoints(m.series); drawCharts(); countPoints();
        for (const rows of Object.values(m.series)) if (rows.length) state.t = Math.max(state.t || 0, rows[rows.length - 1][0]);
        progress();
        // how long the oldest sample shown waited from its arrival at the server to the frame that draws it
        requestAnimationFrame(() => {
          const delay = Date.now() / 1000 - m.arrived;
          document.body.dataset.delay = delay.toFixed(4);
          delays.push(delay);
          if (delays.length > 20000) delays.shift();
        });
        return;
      }
      case "step": {
        const s = state.steps[m.index];
        Object.assign(s, m);
        const li = $("step-" + m.index);
        if (li) li.className = s.status;
        break;
      }
      case "current": state.current = m.index; state.t = m.t; break;
      case "links": state.links = m.counters; break;
      case "fault": state.faults = (state.faults || []).concat([m.reason]); break;
      case "prompt": state.prompt = { id: m.id, message: m.message }; break;
      case "prompt_closed": state.prompt = null; break;
      case "finished": state.run_status = m.status; state.phase = "analysing"; break;
      case "phase": state.phase = m.phase; break;
      case "result": state.result = m.result; state.phase = "done"; break;
      case "error": state.error = m.message; state.phase = "done"; break;
      default: break;
    }
    show();
  }

  const source = new EventSource("/api/events");
  source.onmessage = (e) => onMessage(JSON.parse(e.data));
  source.onopen = () => { document.body.dataset.connected = "yes"; };
  source.onerror = () => { document.body.dataset.connected = "no"; };
})();
