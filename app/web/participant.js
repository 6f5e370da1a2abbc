// The participant's page: reads the gamepad (or held keys), sends it to the
// server over the app's own WebSocket at ~60 Hz, and draws the study screens
// the server asks for. The server owns the flow; this page only shows it and
// reports what the participant chose. Everything is operable with the pad
// alone: stick left/right chooses, A confirms.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const state = { screen: null, screen_id: -1 };
  let ws = null, role = "connecting", config = { send_hz: 60, deadzone: 0.15 };
  let seq = 0, focused = document.hasFocus() || document.visibilityState === "visible";
  let padTs = -1, padAxes = [0, 0, 0], padA = false, padConnected = false;
  const keys = new Set();
  let keyA = false, keyAEdge = false;   // edge latch: a tap shorter than one send period still counts
  let lastA = false, lastNavX = 0, navRepeatAt = 0, navArmed = false;
  let likertSel = null, tlxIndex = 0, tlxValues = {};

  // ---- connection ---------------------------------------------------------
  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    ws = new WebSocket(`${proto}//${location.host}/ws/participant`);
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch (e) { return; }
      if (msg.type === "hello") { role = msg.role; config = Object.assign(config, msg.config || {});
        setupViewer(); startSending(); }
      else if (msg.type === "role") role = msg.role;
      else if (msg.type === "state") render(msg);
    };
    ws.onclose = () => { role = "disconnected"; showBanner("Connection lost — reconnecting…");
      setTimeout(connect, 1000); };
  }
  function send(obj) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(obj)); }

  function setupViewer() {
    const v = config.viewer || {};
    const frame = $("viewer");
    if (frame.dataset.ready) return;
    const wsProto = location.protocol === "https:" ? "wss:" : "ws:";
    // The viewer runs in a cross-site frame when it can (localhost <-> 127.0.0.1):
    // Chromium then renders it in its own process, so WebGL never starves this
    // page's input loop. Behind a proxy (v.url given) it is wherever the proxy says.
    const alt = { "localhost": "127.0.0.1", "127.0.0.1": "localhost" }[location.hostname] || location.hostname;
    const host = v.url ? null : `${location.protocol}//${alt}:${v.port}`;
    const sock = v.websocket || `${wsProto}//${alt}:${v.port}`;
    frame.src = v.url ? `${v.url}?websocket=${encodeURIComponent(sock)}`
                      : `${host}/?websocket=${encodeURIComponent(sock)}`;
    frame.dataset.ready = "1";
  }

  // ---- input --------------------------------------------------------------
  const KEYMAP = { ArrowLeft: [-1, 0, 0], KeyA: [-1, 0, 0], ArrowRight: [1, 0, 0], KeyD: [1, 0, 0],
                   ArrowUp: [0, 1, 0], KeyW: [0, 1, 0], ArrowDown: [0, -1, 0], KeyS: [0, -1, 0],
                   KeyE: [0, 0, 1], KeyQ: [0, 0, -1] };   // Q/E: the third axis of 3-D tasks
  function onKeyDown(e) {
    if (KEYMAP[e.code]) { keys.add(e.code); e.preventDefault(); navKey(KEYMAP[e.code][0]); }
    if (e.code === "Enter" || e.code === "Space" || e.code === "NumpadEnter") {
      if (!e.repeat) { keyA = true; keyAEdge = true; } e.preventDefault(); }
    if (/^Digit[1-9]$/.test(e.code) && state.screen === "rating"
        && +e.code.slice(5) <= ((state.likert && state.likert.points) || 7)) choose(+e.code.slice(5));
  }
  function onKeyUp(e) {
    keys.delete(e.code);
    if (e.code === "Enter" || e.code === "Space" || e.code === "NumpadEnter") keyA = false;
  }
  window.addEventListener("keydown", onKeyDown);
  window.addEventListener("keyup", onKeyUp);
  window.addEventListener("blur", () => { focused = false; keys.clear(); keyA = false; });
  window.addEventListener("focus", () => { focused = true; });
  document.addEventListener("visibilitychange", () => {
    focused = document.visibilityState === "visible" && document.hasFocus();
  });
  window.addEventListener("gamepaddisconnected", () => { padConnected = false; padAxes = [0, 0, 0];
    padA = false; padTs = -1; });

  function readPad() {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    let pad = null;
    for (const p of pads || []) if (p && p.connected) { pad = p; break; }
    if (!pad) { padConnected = false; padAxes = [0, 0, 0]; padA = false; return; }
    padConnected = true;
    if (pad.timestamp === padTs) return;   // nothing new since the last read
    padTs = pad.timestamp;
    const ax = pad.axes || [];
    // standard mapping: axes 0/1 = left stick, +y is down; we send +y = up/away
    // left stick x, y, then right stick y (the third axis of 3-D tasks; 2-D tasks ignore it)
    padAxes = [Number(ax[0]) || 0, -(Number(ax[1]) || 0), -(Number(ax[3]) || 0)];
    const b = pad.buttons || [];
    padA = !!(b[0] && (b[0].pressed || b[0].value > 0.5));
  }
  function keyAxes() {
    let x = 0, y = 0, z = 0;
    for (const k of keys) { x += KEYMAP[k][0]; y += KEYMAP[k][1]; z += KEYMAP[k][2]; }
    x = Math.max(-1, Math.min(1, x)); y = Math.max(-1, Math.min(1, y)); z = Math.max(-1, Math.min(1, z));
    const r = Math.hypot(x, y);
    return r > 1 ? [x / r, y / r, z] : [x, y, z];   // diagonals are not faster
  }
  function currentInput() {
    readPad();
    const k = keyAxes();
    const useKeys = keys.size > 0 || keyA || !padConnected;
    const axes = useKeys ? k : padAxes.slice();
    const a = keyA || padA || keyAEdge;
    const edge = keyAEdge; keyAEdge = false;
    const source = padConnected && !useKeys ? "gamepad" : (keys.size || keyA ? "keyboard" : (padConnected ? "gamepad" : "none"));
    return { axes: focused ? axes : axes.map(() => 0), a: focused && a, edge: focused && edge, source };
  }

  let sender = null;
  function startSending() {
    if (sender) return;
    const hz = Math.max(30, Math.min(120, Number(config.send_hz) || 60));
    sender = setInterval(() => {
      const inp = currentInput();
      send({ type: "input", seq: ++seq, t: performance.timeOrigin + performance.now(),
             axes: inp.axes, a: inp.a, source: inp.source, focused });
      drawStick(inp);
      uiFromInput(inp);
    }, 1000 / hz);
  }

  function drawStick(inp) {
    setAttr("rawdot", "cx", inp.axes[0].toFixed(2)); setAttr("rawdot", "cy", (-inp.axes[1]).toFixed(2));
    setAttr("dz", "r", config.deadzone || 0.15);
    setText("source", { gamepad: "gamepad", keyboard: "keyboard", none: "no input" }[inp.source]);
  }

  // ---- flow navigation with the pad ----------------------------------------
  function uiFromInput(inp) {
    if (role !== "controller") return;
    // the pad's stick navigates here; keys navigate on their own keydown (with key repeat)
    const x = inp.source === "gamepad" ? inp.axes[0] : 0, now = performance.now();
    if (Math.abs(x) < 0.3) navArmed = true;   // a stick still held from the trial does not choose
    if (navArmed && Math.abs(x) > 0.6 && (Math.abs(lastNavX) <= 0.6 || now > navRepeatAt)) {
      navKey(Math.sign(x)); navRepeatAt = now + 450;
    }
    lastNavX = x;
    if (inp.edge || (inp.a && !lastA)) pressA();
    lastA = inp.a;
  }
  function navKey(dx) {
    if (role !== "controller" || !dx) return;
    if (state.screen === "rating") { const n = (state.likert && state.likert.points) || 7;
      choose(likertSel === null ? Math.ceil(n / 2) : Math.max(1, Math.min(n, likertSel + dx))); }
    else if (state.screen === "tlx") { const k = state.tlx.scales[tlxIndex].key;
      tlxValues[k] = Math.max(0, Math.min(100, (tlxValues[k] ?? 50) + 5 * dx)); drawTlx(); }
  }
  function pressA() {
    const s = state.screen;
    if (s === "rating") { if (likertSel !== null) act("rate", { value: likertSel }); }
    else if (s === "tlx") tlxNext();
    else if (state.button) act("next");
  }
  function act(name, extra) { send(Object.assign({ type: "action", name, screen_id: state.screen_id }, extra || {})); }

  function choose(v) { likertSel = v; drawLikert(); }
  function tlxNext() {
    const scales = state.tlx.scales, k = scales[tlxIndex].key;
    if (tlxValues[k] === undefined) tlxValues[k] = 50;
    if (tlxIndex < scales.length - 1) { tlxIndex++; drawTlx(); }
    else act("tlx", { values: tlxValues });
  }

  // ---- drawing --------------------------------------------------------------
  // Write to the DOM only when a value changes: every write costs a repaint,
  // and the page shares its main thread with the WebGL viewer.
  const shown = new Map();
  function setText(id, v) { v = String(v ?? ""); if (shown.get(id) !== v) { shown.set(id, v); $(id).textContent = v; } }
  function setAttr(id, k, v) { const key = id + "." + k; v = String(v);
    if (shown.get(key) !== v) { shown.set(key, v); $(id).setAttribute(k, v); } }
  function setStyle(id, k, v) { const key = id + ":" + k;
    if (shown.get(key) !== v) { shown.set(key, v); $(id).style[k] = v; } }
  function setClass(id, cls, on) { const key = id + "~" + cls;
    if (shown.get(key) !== on) { shown.set(key, on); $(id).classList.toggle(cls, on); } }
  function showBanner(text) { setText("banner", text || ""); setClass("banner", "hidden", !text); }
  function render(msg) {
    const changed = msg.screen_id !== state.screen_id;
    Object.assign(state, msg);
    if (changed) { likertSel = null; tlxIndex = 0; tlxValues = {}; navArmed = false; }
    setClass("screen", "trial", msg.screen === "trial");   // during a trial only the banner speaks
    setText("title", msg.title);
    setText("text", msg.text);
    setText("hint", role === "observer" ? "Observer view: another window controls the robot." : msg.hint);
    setText("countdown", msg.screen === "countdown" ? String(msg.countdown) : "");
    setClass("next", "hidden", !msg.button || role !== "controller");
    setText("next", msg.button || "");
    setClass("likert", "hidden", msg.screen !== "rating");
    setClass("tlx", "hidden", msg.screen !== "tlx");
    if (msg.screen === "rating" && changed) buildLikert();
    if (msg.screen === "tlx" && changed) drawTlx();
    setText("progress", msg.progress + (msg.deviation_mm != null ? `   off the path: ${msg.deviation_mm} mm` : ""));
    const t = msg.time;
    setStyle("timefill", "width", t && t.limit ? `${Math.min(100, 100 * t.elapsed / t.limit).toFixed(1)}%` : "0");
    setText("role", role);
    showBanner(msg.banner);
    setClass("confidence", "hidden", msg.confidence === null || msg.confidence === undefined);
    if (msg.confidence != null) setStyle("conffill", "height", `${(100 * msg.confidence).toFixed(0)}%`);
    if (msg.received) { setAttr("srvdot", "cx", (msg.received[0] || 0).toFixed(2));
      setAttr("srvdot", "cy", (-(msg.received[1] || 0)).toFixed(2)); }
    if (document.body.dataset.screen !== msg.screen) document.body.dataset.screen = msg.screen;
  }
  function buildLikert() {
    const L = state.likert || { question: "", low: "", high: "" };
    const box = $("likert");
    box.innerHTML = "";
    const row = document.createElement("div"); row.className = "row";
    for (let v = 1; v <= (L.points || 7); v++) {
      const b = document.createElement("button");
      b.type = "button"; b.className = "choice"; b.textContent = v; b.dataset.value = v;
      b.addEventListener("click", () => { if (role !== "controller") return; choose(v); act("rate", { value: v }); });
      row.appendChild(b);
    }
    const anchors = document.createElement("div"); anchors.className = "anchors";
    anchors.innerHTML = "<span></span><span></span>";
    anchors.children[0].textContent = L.low; anchors.children[1].textContent = L.high;
    box.append(row, anchors);
    drawLikert();
  }
  function drawLikert() {
    for (const b of $("likert").querySelectorAll(".choice"))
      b.classList.toggle("selected", +b.dataset.value === likertSel);
  }
  function drawTlx() {
    const scales = (state.tlx && state.tlx.scales) || [];
    if (!scales.length) return;
    const s = scales[tlxIndex], v = tlxValues[s.key] ?? 50;
    const box = $("tlx");
    box.innerHTML = `<div class="scale"></div><div class="track"><div class="knob"></div></div>
      <div class="anchors"><span></span><span></span></div>`;
    box.querySelector(".scale").textContent = `${tlxIndex + 1} of ${scales.length}: ${s.label}`;
    box.querySelector(".knob").style.left = `${v}%`;
    const [lo, hi] = box.querySelectorAll(".anchors span");
    lo.textContent = s.low; hi.textContent = s.high;
    box.querySelector(".track").addEventListener("click", (e) => {
      const r = e.currentTarget.getBoundingClientRect();
      tlxValues[s.key] = Math.round(20 * Math.max(0, Math.min(1, (e.clientX - r.left) / r.width))) * 5;
      drawTlx();
    });
  }
  $("next").addEventListener("click", () => {
    if (state.screen === "tlx") tlxNext(); else act("next"); });

  window.__study = { state, get role() { return role; }, get seq() { return seq; } };
  connect();
})();
