// lbds view: the page of thesis Fig. 4.14. Talks to the server's /api/* routes (server.py).
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const PALETTE = {
    fog: ["#d62728", "#2ca02c", "#1f77b4"],
    imu: ["#f28e8c", "#86d27a", "#8fb7e3"],
    mocap: ["#7f1d1a", "#1a5e1a", "#0d3d66"],
  };
  const GENERIC = ["#d62728", "#2ca02c", "#1f77b4", "#9467bd", "#e8731a"];
  const DASH = { fog: undefined, imu: [6, 3], mocap: [2, 2] };
  const S = {
    info: null, seq: "", data: null, index: -1, view: null, full: null,
    charts: [], expCharts: [], seriesRequest: 0, fetchTimer: null,
    zoom: { s: 1, tx: 0, ty: 0, fitted: true },
  };

  // --- server ----------------------------------------------------------------------------------

  async function api(path, params) {
    const url = path + (params ? "?" + new URLSearchParams(params) : "");
    const response = await fetch(url);
    const body = await response.json().catch(() => ({ error: `${url}: ${response.status}` }));
    if (!response.ok) throw new Error(body.error || `${url}: ${response.status}`);
    return body;
  }

  function frameUrl(i, which, extra) {
    return "/api/frame?" + new URLSearchParams({ seq: S.seq, i, which, ...(extra || {}) });
  }

  function showError(err) {
    const box = $("error");
    box.textContent = String(err && err.message ? err.message : err);
    box.hidden = false;
  }

  // --- helpers ---------------------------------------------------------------------------------

  function fmt(v, digits) {
    return v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(digits);
  }

  function nearestFrame(t) {
    const ex = S.data.exposure;
    let best = 0, bestD = Infinity;
    for (let i = 0; i < ex.length; i++) {
      const d = Math.abs(0.5 * (ex[i][0] + ex[i][1]) - t);
      if (d < bestD) { bestD = d; best = i; }
    }
    return best;
  }

  function seriesStyle(s, k) {
    const colors = PALETTE[s.stream] || GENERIC;
    return {
      label: s.label,
      stroke: colors[s.axis % colors.length] || GENERIC[k % GENERIC.length],
      width: 1,
      dash: DASH[s.stream],
      spanGaps: true,
      points: { show: false },
      value: (u, v) => fmt(v, 3),
    };
  }

  function plotWidth(el) {
    return Math.max(300, Math.floor(el.getBoundingClientRect().width) - 4);
  }

  // --- the whole-run plots ---------------------------------------------------------------------

  function drawExposures(u) {
    if (!S.data) return;
    const ctx = u.ctx, { left, top, width, height } = u.bbox;
    const min = u.scales.x.min, max = u.scales.x.max, ex = S.data.exposure;
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, width, height);
    ctx.clip();
    ctx.fillStyle = "rgba(110, 110, 110, 0.16)";
    for (let i = 0; i < ex.length; i++) {
      const [a, b] = ex[i];
      if (b < min || a > max) continue;
      const x0 = u.valToPos(a, "x", true), x1 = u.valToPos(b, "x", true);
      ctx.fillRect(x0, top, Math.max(1, x1 - x0), height);
    }
    if (S.index >= 0) {
      const [a, b] = ex[S.index];
      const x0 = u.valToPos(a, "x", true), x1 = u.valToPos(b, "x", true);
      ctx.fillStyle = "rgba(232, 115, 26, 0.45)";
      ctx.fillRect(x0, top, Math.max(2, x1 - x0), height);
    }
    ctx.restore();
  }

  function onSelect(u) {
    const sel = u.select;
    if (sel.width >= 4) {
      const t0 = u.posToVal(sel.left, "x"), t1 = u.posToVal(sel.left + sel.width, "x");
      setView(t0, t1);
    }
    u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
  }

  function attachMouse(u) {
    const over = u.over;
    let down = null;
    // capture phase on the root: a shift+drag pans and never reaches uPlot's drag-to-zoom
    u.root.addEventListener("mousedown", (e) => {
      if (e.button !== 0) return;
      down = { x: e.clientX, shift: e.shiftKey, view: { ...S.view }, width: over.clientWidth };
      if (e.shiftKey && over.contains(e.target)) e.stopPropagation();
    }, true);
    window.addEventListener("mousemove", (e) => {
      if (!down || !down.shift) return;
      const dt = ((e.clientX - down.x) / down.width) * (down.view.t1 - down.view.t0);
      setView(down.view.t0 - dt, down.view.t1 - dt);
    });
    window.addEventListener("mouseup", (e) => {
      if (!down) return;
      const moved = Math.abs(e.clientX - down.x);
      const wasShift = down.shift;
      down = null;
      if (wasShift || moved >= 4 || !over.contains(e.target)) return;
      const rect = over.getBoundingClientRect();
      const t = u.posToVal(e.clientX - rect.left, "x");
      selectFrame(nearestFrame(t));
    });
    over.addEventListener("wheel", (e) => {
      e.preventDefault();
      const rect = over.getBoundingClientRect();
      const t = u.posToVal(e.clientX - rect.left, "x");
      zoomView(e.deltaY > 0 ? 1.25 : 0.8, t);
    }, { passive: false });
    over.addEventListener("dblclick", () => setView(S.full.t0, S.full.t1));
  }

  function paddedRange(lo, hi) {
    if (lo === null || hi === null || !Number.isFinite(lo) || !Number.isFinite(hi)) return [-1, 1];
    if (hi - lo < 1e-12) return [lo - 1, hi + 1];
    const pad = 0.05 * (hi - lo);
    return [lo - pad, hi + pad];
  }

  function robustRange(u, dmin, dmax) {
    if (!$("robust-y").checked || !S.view) return paddedRange(dmin, dmax);
    const x = u.data[0], values = [];
    for (let k = 1; k < u.data.length; k++) {
      if (!u.series[k].show) continue;
      const col = u.data[k];
      for (let n = 0; n < x.length; n++) {
        const v = col[n];
        if (v !== null && x[n] >= S.view.t0 && x[n] <= S.view.t1) values.push(v);
      }
    }
    if (values.length < 50) return paddedRange(dmin, dmax);
    values.sort((a, b) => a - b);
    const lo = values[Math.floor(0.005 * values.length)];
    const hi = values[Math.ceil(0.995 * values.length) - 1];
    const span = Math.max(hi - lo, 1e-9);
    return [Math.max(dmin, lo - 0.3 * span), Math.min(dmax, hi + 0.3 * span)]
      .map((v, k) => (k === 0 ? Math.min(v, lo) : Math.max(v, hi)));
  }

  function makeChart(layout, data, el) {
    const opts = {
      width: plotWidth(el),
      height: 170,
      title: layout.unit ? `${layout.title} [${layout.unit}]` : layout.title,
      scales: { x: { time: false, auto: false }, y: { range: robustRange } },
      series: [{ label: "t [s]", value: (u, v) => fmt(v, 3) }, ...layout.series.map(seriesStyle)],
      axes: [{ label: "t [s]", size: 36 }, { size: 60 }],
      cursor: {
        drag: { x: true, y: false, setScale: false },
        sync: { key: "lbds-run" },
        bind: { dblclick: () => null },
      },
      legend: { live: true },
      hooks: { drawClear: [drawExposures], setSelect: [onSelect] },
    };
    const u = new uPlot(opts, data, el);
    attachMouse(u);
    return u;
  }

  function markView() {
    for (const { el } of S.charts) {
      el.dataset.xmin = String(S.view.t0);
      el.dataset.xmax = String(S.view.t1);
    }
  }

  function setView(t0, t1) {
    const span = Math.max(t1 - t0, 1e-3);
    const fullSpan = S.full.t1 - S.full.t0;
    if (span >= fullSpan) { t0 = S.full.t0; t1 = S.full.t1; }
    else {
      t1 = t0 + span;
      if (t0 < S.full.t0) { t0 = S.full.t0; t1 = t0 + span; }
      if (t1 > S.full.t1) { t1 = S.full.t1; t0 = t1 - span; }
    }
    S.view = { t0, t1 };
    for (const { u } of S.charts) u.setScale("x", { min: t0, max: t1 });
    markView();
    clearTimeout(S.fetchTimer);
    S.fetchTimer = setTimeout(fetchSeries, 120);
  }

  function zoomView(factor, around) {
    const { t0, t1 } = S.view;
    const c = around === undefined ? 0.5 * (t0 + t1) : around;
    setView(c - (c - t0) * factor, c + (t1 - c) * factor);
  }

  async function fetchSeries() {
    const id = ++S.seriesRequest;
    const width = S.charts.length ? S.charts[0].u.over.clientWidth : 1000;
    const { t0, t1 } = S.view;
    const body = await api("/api/series", { seq: S.seq, t0, t1, width }).catch(showError);
    if (!body || id !== S.seriesRequest) return;
    body.charts.forEach((c, k) => {
      const { u } = S.charts[k];
      u.setData(c.data, false);
      u.setScale("x", { min: S.view.t0, max: S.view.t1 });
    });
    $("charts").dataset.loaded = String(id);
  }

  async function buildCharts() {
    for (const { u } of S.charts) u.destroy();
    S.charts = [];
    const box = $("charts");
    box.textContent = "";
    const { t0, t1 } = S.full;
    const body = await api("/api/series", { seq: S.seq, t0, t1, width: plotWidth(box) });
    S.data.charts.forEach((layout, k) => {
      const el = document.createElement("div");
      el.className = "chart";
      el.id = "chart-" + layout.id.replace(/[^A-Za-z0-9_-]/g, "-");
      box.appendChild(el);
      const u = makeChart(layout, body.charts[k].data, el);
      S.charts.push({ u, el, layout });
    });
    setView(t0, t1);
    $("charts").dataset.loaded = "0";
  }

  // --- the exposure plots (left) ---------------------------------------------------------------

  async function showExposure(i) {
    const body = await api("/api/exposure", { seq: S.seq, i }).catch(showError);
    if (!body || i !== S.index) return;
    for (const u of S.expCharts) u.destroy();
    S.expCharts = [];
    const box = $("exposure-plots");
    box.textContent = "";
    const length = (body.end - body.start) * 1e3;
    S.data.exposure_charts.forEach((layout, k) => {
      const data = body.charts[k].data;
      const x = data[0].map((t) => (t - body.start) * 1e3);
      const relative = layout.id === "angle";
      const cols = data.slice(1).map((col) => {
        if (!relative) return col;
        // change since the exposure start: the motion the frame integrates
        let j = x.findIndex((v, n) => v >= 0 && col[n] !== null);
        if (j < 0) j = col.findIndex((v) => v !== null);
        const base = j >= 0 ? col[j] : 0;
        return col.map((v) => (v === null ? null : v - base));
      });
      const el = document.createElement("div");
      box.appendChild(el);
      const title = (relative ? "Δ " : "") + layout.title + (layout.unit ? ` [${layout.unit}]` : "");
      const u = new uPlot({
        width: 310, height: 150, title,
        scales: { x: { time: false } },
        series: [{ label: "ms", value: (u, v) => fmt(v, 1) }, ...layout.series.map(seriesStyle)],
        axes: [{ size: 30 }, { size: 54 }],
        legend: { show: false },
        cursor: { drag: { x: false, y: false } },
        hooks: {
          drawClear: [(u) => {
            const x0 = u.valToPos(0, "x", true), x1 = u.valToPos(length, "x", true);
            u.ctx.fillStyle = "rgba(232, 115, 26, 0.18)";
            u.ctx.fillRect(x0, u.bbox.top, x1 - x0, u.bbox.height);
          }],
        },
      }, [x, ...cols], el);
      S.expCharts.push(u);
    });
  }

  // --- the frame -------------------------------------------------------------------------------

  function panes() {
    const out = [{ which: "blurred", img: $("img-blurred"), svg: $("overlay-blurred") }];
    if (S.data.has_sharp) out.push({ which: "sharp", img: $("img-sharp"), svg: $("overlay-sharp") });
    return out;
  }

  function applyZoom() {
    const z = S.zoom;
    for (const stage of document.querySelectorAll(".stage")) {
      stage.style.transform = `translate(${z.tx}px, ${z.ty}px) scale(${z.s})`;
    }
    $("frames").dataset.zoom = z.s.toFixed(4);
  }

  function fitZoom() {
    const vp = document.querySelector("#pane-blurred .viewport");
    const [w, h] = S.data.image_size;
    if (!w || !h) return;
    const s = Math.min(vp.clientWidth / w, vp.clientHeight / h);
    S.zoom = { s, tx: (vp.clientWidth - w * s) / 2, ty: (vp.clientHeight - h * s) / 2, fitted: true };
    applyZoom();
  }

  function zoomImage(factor, cx, cy) {
    const z = S.zoom;
    const vp = document.querySelector("#pane-blurred .viewport");
    if (cx === undefined) { cx = vp.clientWidth / 2; cy = vp.clientHeight / 2; }
    const s = Math.min(Math.max(z.s * factor, 0.05), 40);
    z.tx = cx - ((cx - z.tx) * s) / z.s;
    z.ty = cy - ((cy - z.ty) * s) / z.s;
    z.s = s;
    z.fitted = false;
    applyZoom();
  }

  function attachImageMouse() {
    for (const vp of document.querySelectorAll(".viewport")) {
      let drag = null;
      vp.addEventListener("wheel", (e) => {
        e.preventDefault();
        const r = vp.getBoundingClientRect();
        zoomImage(e.deltaY > 0 ? 0.8 : 1.25, e.clientX - r.left, e.clientY - r.top);
      }, { passive: false });
      vp.addEventListener("mousedown", (e) => {
        drag = { x: e.clientX, y: e.clientY, tx: S.zoom.tx, ty: S.zoom.ty };
        vp.classList.add("dragging");
      });
      window.addEventListener("mousemove", (e) => {
        if (!drag) return;
        S.zoom.tx = drag.tx + e.clientX - drag.x;
        S.zoom.ty = drag.ty + e.clientY - drag.y;
        S.zoom.fitted = false;
        applyZoom();
      });
      window.addEventListener("mouseup", () => { drag = null; vp.classList.remove("dragging"); });
      vp.addEventListener("dblclick", fitZoom);
    }
  }

  function setFacts(rows) {
    const dl = $("frame-facts");
    dl.textContent = "";
    for (const [k, v] of rows) {
      const dt = document.createElement("dt"), dd = document.createElement("dd");
      dt.textContent = k;
      dd.textContent = v;
      dl.append(dt, dd);
    }
  }

  function loadImage(pane, i) {
    pane.img.dataset.want = String(i);
    pane.img.onload = () => {
      if (pane.img.dataset.want === String(i)) pane.img.dataset.loadedIndex = String(i);
    };
    pane.img.onerror = () => showError(`frame ${i} (${pane.which}) could not be loaded`);
    pane.img.src = frameUrl(i, pane.which);
  }

  function selectFrame(i) {
    if (!S.data) return;
    i = Math.max(0, Math.min(S.data.frames - 1, i));
    S.index = i;
    const [a, b] = S.data.exposure[i];
    const label = $("frame-index");
    label.textContent = String(i);
    label.dataset.index = String(i);
    const rows = [
      ["index", `${i} of ${S.data.frames}`],
      ["exposure", `${fmt(a, 4)} … ${fmt(b, 4)} s`],
      ["length", `${fmt((b - a) * 1e3, 2)} ms`],
    ];
    for (const [k, v] of Object.entries(S.data.blur)) rows.push([k, `${fmt(v[i], 2)} px`]);
    setFacts(rows);
    for (const pane of panes()) {
      loadImage(pane, i);
      pane.svg.textContent = "";
    }
    // keep the chosen frame in view
    const mid = 0.5 * (a + b);
    if (S.view && (mid < S.view.t0 || mid > S.view.t1)) {
      const half = 0.5 * (S.view.t1 - S.view.t0);
      setView(mid - half, mid + half);
    }
    for (const { u } of S.charts) u.redraw(false, false);
    for (const el of document.querySelectorAll(".thumb")) {
      el.classList.toggle("current", Number(el.dataset.index) === i);
    }
    showExposure(i);
    showPsf(i);
    if ($("corners-toggle").checked) showCorners(i);
    else setCornerCount(null);
  }

  async function showPsf(i) {
    const body = await api("/api/psf_info", { seq: S.seq, i }).catch(showError);
    if (!body || i !== S.index) return;
    const img = $("psf");
    if (!body.psf) {
      img.hidden = true;
      img.removeAttribute("src");
      $("psf-caption").textContent = S.info.kind === "recording"
        ? "no PSF: run `lbds sync` on the recording (RUN.sync.json beside it) for PSFs from the FOG"
        : "no PSF for this frame";
      return;
    }
    img.hidden = false;
    img.src = "/api/psf?" + new URLSearchParams({ seq: S.seq, i });
    const p = body.psf;
    $("psf-caption").textContent =
      `${p.grid[0]}×${p.grid[1]} kernels of ${p.kernel[0]}×${p.kernel[1]} px, ` +
      `largest blur ${fmt(p.blur_px, 2)} px; ${p.source}`;
  }

  // --- corners ---------------------------------------------------------------------------------

  function setCornerCount(text, count) {
    const el = $("corner-count");
    el.textContent = text || "";
    el.dataset.count = count === undefined ? "" : String(count);
  }

  function drawMarks(svg, points, cls, r) {
    const ns = "http://www.w3.org/2000/svg";
    for (const [x, y] of points) {
      const c = document.createElementNS(ns, cls === "corner-truth" ? "rect" : "circle");
      if (cls === "corner-truth") {
        c.setAttribute("x", x - r); c.setAttribute("y", y - r);
        c.setAttribute("width", 2 * r); c.setAttribute("height", 2 * r);
      } else {
        c.setAttribute("cx", x); c.setAttribute("cy", y); c.setAttribute("r", r);
      }
      c.setAttribute("class", cls);
      c.setAttribute("vector-effect", "non-scaling-stroke");
      svg.appendChild(c);
    }
  }

  async function showCorners(i) {
    const method = $("corner-method").value;
    setCornerCount(`detecting (${method})…`);
    const [w, h] = S.data.image_size;
    const r = Math.max(3, w / 250);
    const parts = [];
    let count = 0;
    for (const pane of panes()) {
      const body = await api("/api/corners", { seq: S.seq, i, method, which: pane.which })
        .catch(showError);
      if (!body || i !== S.index || method !== $("corner-method").value) return;
      pane.svg.textContent = "";
      pane.svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
      pane.svg.setAttribute("width", w);
      pane.svg.setAttribute("height", h);
      drawMarks(pane.svg, body.detected, "corner-detected", r);
      if (pane.which === "blurred") count = body.detected.length;
      parts.push(`${body.detected.length} on ${pane.which} (${body.ms} ms)`);
      if (body.truth && pane.which === "blurred") {
        drawMarks(pane.svg, body.truth, "corner-truth", r * 0.8);
        parts.push(`${body.truth.length} ground truth`);
      }
    }
    setCornerCount(`${method}: ${parts.join(" · ")}`, count);
  }

  function toggleCorners() {
    if ($("corners-toggle").checked) showCorners(S.index);
    else {
      for (const pane of panes()) pane.svg.textContent = "";
      setCornerCount(null);
    }
  }

  // --- thumbnails, sequences -------------------------------------------------------------------

  function buildThumbs() {
    const box = $("thumbs");
    box.textContent = "";
    for (const i of S.data.thumbnails) {
      const b = document.createElement("button");
      b.className = "thumb";
      b.dataset.index = String(i);
      b.title = `frame ${i}`;
      const img = document.createElement("img");
      img.loading = "lazy";
      img.alt = `frame ${i}`;
      img.src = frameUrl(i, "blurred", { width: 160, format: "jpeg" });
      const span = document.createElement("span");
      span.textContent = String(i);
      b.append(img, span);
      b.addEventListener("click", () => selectFrame(i));
      box.appendChild(b);
    }
  }

  function buildSequenceList() {
    const list = $("sequences");
    list.textContent = "";
    for (const s of S.info.sequences) {
      const li = document.createElement("li");
      const b = document.createElement("button");
      b.dataset.seq = s.name;
      const extra = s.attrs ? [s.attrs.scene, s.attrs.speed !== undefined ? `${s.attrs.speed} m/s` : ""]
        .filter(Boolean).join(", ") : s.error;
      b.textContent = `${s.name} (${s.frames ?? "?"} frames${extra ? ", " + extra : ""})`;
      b.addEventListener("click", () => loadSequence(s.name));
      li.appendChild(b);
      list.appendChild(li);
    }
    $("sequences-panel").hidden = S.info.kind !== "split";
  }

  async function loadSequence(name) {
    S.seq = name;
    S.data = await api("/api/sequence", { seq: name });
    S.index = -1;
    S.full = { t0: S.data.t_range[0], t1: S.data.t_range[1] };
    S.view = { ...S.full };
    for (const b of document.querySelectorAll("#sequences button")) {
      b.classList.toggle("current", b.dataset.seq === name);
    }
    $("frame-count").textContent = String(S.data.frames);
    $("exposure-source").textContent = S.data.exposure_source;
    $("pane-sharp").hidden = !S.data.has_sharp;
    document.querySelector("#pane-blurred figcaption").textContent =
      S.info.kind === "split" ? "blurred" : "frame";
    const attrs = Object.entries(S.data.attrs)
      .filter(([k]) => k !== "source_checksum")
      .map(([k, v]) => `${k} ${v}`).join(" · ");
    $("subtitle").textContent = `${S.info.kind} · ${S.data.name} · ${attrs}`;
    for (const img of document.querySelectorAll("img.frame")) {
      delete img.dataset.loadedIndex;
    }
    await buildCharts();
    buildThumbs();
    fitZoom();
    selectFrame(0);
    document.body.dataset.ready = name || "recording";
  }

  // --- keys, start -----------------------------------------------------------------------------

  function onKey(e) {
    const tag = (e.target && e.target.tagName) || "";
    if (tag === "SELECT" || tag === "TEXTAREA" || (tag === "INPUT" && e.target.type !== "checkbox")) return;
    if (!S.data) return;
    const pan = (f) => {
      const span = S.view.t1 - S.view.t0;
      setView(S.view.t0 + f * span, S.view.t1 + f * span);
    };
    let handled = true;
    if (e.key === "ArrowRight" && e.shiftKey) pan(0.2);
    else if (e.key === "ArrowLeft" && e.shiftKey) pan(-0.2);
    else if (e.key === "ArrowRight") selectFrame(S.index + 1);
    else if (e.key === "ArrowLeft") selectFrame(S.index - 1);
    else if (e.key === "Home") selectFrame(0);
    else if (e.key === "End") selectFrame(S.data.frames - 1);
    else if (e.key === "+" || e.key === "=") zoomView(0.7, centreOfFrame());
    else if (e.key === "-" || e.key === "_") zoomView(1 / 0.7, centreOfFrame());
    else if (e.key === "0") setView(S.full.t0, S.full.t1);
    else if (e.key === "c") { $("corners-toggle").checked = !$("corners-toggle").checked; toggleCorners(); }
    else handled = false;
    if (handled) e.preventDefault();
  }

  function centreOfFrame() {
    if (S.index < 0) return undefined;
    const [a, b] = S.data.exposure[S.index];
    const mid = 0.5 * (a + b);
    return mid >= S.view.t0 && mid <= S.view.t1 ? mid : undefined;
  }

  async function start() {
    try {
      S.info = await api("/api/info");
      document.title = `lbds view: ${S.info.file}`;
      $("title").textContent = S.info.file;
      const notes = $("notes");
      for (const n of S.info.notes) {
        const li = document.createElement("li");
        li.textContent = n;
        notes.appendChild(li);
      }
      buildSequenceList();
      $("prev").addEventListener("click", () => selectFrame(S.index - 1));
      $("next").addEventListener("click", () => selectFrame(S.index + 1));
      $("corners-toggle").addEventListener("change", toggleCorners);
      $("corner-method").addEventListener("change", toggleCorners);
      $("robust-y").addEventListener("change", () => {
        for (const { u } of S.charts) u.setScale("x", { min: S.view.t0, max: S.view.t1 });
      });
      $("zoom-in").addEventListener("click", () => zoomImage(1.25));
      $("zoom-out").addEventListener("click", () => zoomImage(0.8));
      $("zoom-fit").addEventListener("click", fitZoom);
      document.addEventListener("keydown", onKey);
      attachImageMouse();
      window.addEventListener("resize", () => {
        for (const { u, el } of S.charts) u.setSize({ width: plotWidth(el), height: 170 });
        if (S.zoom.fitted) fitZoom();
      });
      await loadSequence(S.info.sequences[0].name);
    } catch (err) {
      showError(err);
      document.body.dataset.ready = "error";
    }
  }

  window.lbdsViewer = S;  // for the console and the browser tests
  start();
})();
