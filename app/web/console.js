// The experimenter's console: live status, pause/resume/abort/redo, notes,
// overlays. Its socket needs the token from this page's URL.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const token = new URLSearchParams(location.search).get("token") || "";
  let ws = null, viewerSet = false;
  const fmt = (x, d = 3) => (x === null || x === undefined || Number.isNaN(x)) ? "–" : Number(x).toFixed(d);

  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    ws = new WebSocket(`${proto}//${location.host}/ws/console?token=${encodeURIComponent(token)}`);
    ws.onmessage = (ev) => {
      let m; try { m = JSON.parse(ev.data); } catch (e) { return; }
      if (m.type === "hello") setupViewer(m.config || {});
      else if (m.type === "console") render(m);
      else if (m.type === "ack") $("ack").textContent = m.text || "";
    };
    ws.onclose = () => { $("heading").textContent = "Experimenter console — disconnected, retrying…";
      setTimeout(connect, 1500); };
  }
  function setupViewer(cfg) {
    if (viewerSet) return; viewerSet = true;
    const v = cfg.viewer || {};
    const wsProto = location.protocol === "https:" ? "wss:" : "ws:";
    const alt = { "localhost": "127.0.0.1", "127.0.0.1": "localhost" }[location.hostname] || location.hostname;
    const sock = v.websocket || `${wsProto}//${alt}:${v.port}`;
    $("viewer").src = `${v.url || `${location.protocol}//${alt}:${v.port}/`}?websocket=${encodeURIComponent(sock)}`;
  }
  function cmd(name, extra) { if (ws && ws.readyState === 1)
    ws.send(JSON.stringify(Object.assign({ type: "command", name }, extra || {}))); }

  const CONFIRM = { abort: "Abort this trial? It is recorded as aborted and skipped.",
                    end: "End the session now? It cannot be continued afterwards." };
  for (const b of document.querySelectorAll("button[data-cmd]"))
    b.addEventListener("click", () => {
      const c = b.dataset.cmd;
      if (!CONFIRM[c] || window.confirm(CONFIRM[c])) cmd(c);
    });
  $("addnote").addEventListener("click", () => { const t = $("note").value.trim();
    if (t) { cmd("note", { text: t }); $("note").value = ""; } });
  for (const k of ["constraint", "ghost", "confidence"])
    $(`ov_${k}`).addEventListener("change", (e) => cmd("overlay", { overlay: k, on: e.target.checked }));

  function render(m) {
    $("heading").textContent = `Experimenter console — ${m.study || ""}`;
    $("who").textContent = `${m.participant} / ${m.session}`;
    $("prog").textContent = m.progress || "";
    $("scr").textContent = m.screen + (m.paused ? ` (paused: ${m.paused})` : "");
    const t = m.trial || {};
    $("trial").textContent = t.index !== undefined ? `#${t.index} ${t.block || ""} ${t.task || ""}` : "–";
    $("cond").textContent = t.condition || "–";
    $("time").textContent = m.time ? `${fmt(m.time.elapsed, 1)} / ${fmt(m.time.limit, 0)} s` : "–";
    $("dev").textContent = m.deviation_m != null ? `${fmt(1000 * m.deviation_m, 1)} mm (mean ${fmt(1000 * (m.mean_deviation_m || 0), 1)} mm)` : "–";
    $("conf").textContent = fmt(m.confidence, 2);
    $("link").textContent = m.link || "";
    const age = m.input && m.input.age_ms < 1e7 ? `age ${fmt(m.input.age_ms, 0)} ms` : "nothing received yet";
    $("inp").textContent = m.input ? `${m.input.source}, ${age}, u = [${(m.input.u || []).map((x) => fmt(x, 2)).join(", ")}]` : "–";
    for (const k of ["constraint", "ghost", "confidence"])
      if (m.overlays && document.activeElement !== $(`ov_${k}`)) $(`ov_${k}`).checked = !!m.overlays[k];
    if (m.events) $("log").textContent = m.events.map((e) => `${new Date(1000 * e.t).toLocaleTimeString()}  ${e.type}  ${e.detail || ""}`).join("\n");
    if (m.summary) {
      const rows = m.summary;
      const cols = ["trial_index", "block", "condition", "task", "status", "duration_s", "mean_deviation_m", "rating_intelligence"];
      $("summary").innerHTML = "";
      const head = document.createElement("tr");
      for (const c of cols) { const th = document.createElement("th"); th.textContent = c; head.appendChild(th); }
      $("summary").appendChild(head);
      for (const r of rows) { const tr = document.createElement("tr");
        for (const c of cols) { const td = document.createElement("td"); td.textContent = r[c] ?? ""; tr.appendChild(td); }
        $("summary").appendChild(tr); }
    }
  }
  connect();
})();
