// thermoflow report: builds the page from data/meta.js, loads the rooms' point chunks (one
// script file each: a page opened from disk may not fetch files) and wires the viewer.
(() => {
"use strict";

const META = window.THERMOFLOW_META;
const { Viewer, decodeBase64, paletteTable } = window.ThermoflowViewer;
const t0 = performance.now();

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}
const fmt = (v, d = 2) => (v === null || v === undefined || Number.isNaN(v) ? "—" : Number(v).toFixed(d));
const int = (v) => (v === null || v === undefined ? "—" : Number(v).toLocaleString("en-US"));

function table(headers, rows, attrs = {}) {
  const t = el("table", attrs);
  t.append(el("thead", {}, el("tr", {}, ...headers.map((h) => el("th", { text: h })))));
  const body = el("tbody");
  for (const r of rows) {
    const tr = el("tr", r.attrs || {});
    for (const c of r.cells) tr.append(c instanceof Node ? el("td", {}, c) : el("td", { text: String(c) }));
    body.append(tr);
  }
  t.append(body);
  return t;
}

function chart(canvas, config) {
  if (typeof Chart === "undefined") throw new Error("the vendored chart library did not load");
  config.options = Object.assign({ animation: false, responsive: true, maintainAspectRatio: false }, config.options || {});
  return new Chart(canvas, config);
}
const axis = (title) => ({ title: { display: true, text: title } });

// ---- header and summary ----
const run = META.run;
document.title = `thermoflow report — ${run.campaign_name || "campaign"}`;
document.getElementById("title").textContent = `${run.campaign_name || "campaign"}: thermal survey`;
document.getElementById("subtitle").textContent =
  `pipeline ${run.pipeline}, thermoflow ${run.thermoflow_version}, run ${run.start_time || ""} (${fmt(run.wall_seconds, 1)} s, ${run.workers} workers × ${run.processes} processes)`;

const counts = run.counts || {};
const summary = document.getElementById("summary");
summary.append(
  table(["", "value"], [
    { cells: ["rooms", int(counts.rooms)] },
    { cells: ["scans processed / skipped", `${int(counts.scans_processed)} / ${int(counts.scans_skipped)}`] },
    { cells: ["points", int(counts.points)] },
    { cells: ["RGB-visible / TIR-visible", `${int(counts.rgb_visible)} / ${int(counts.tir_visible)}`] },
    { cells: ["temperature range", `${fmt(counts.temperature_min_c, 1)} … ${fmt(counts.temperature_max_c, 1)} °C`] },
    { cells: ["elements (hot / cold)", counts.elements ? `${int(counts.elements.hot)} / ${int(counts.elements.cold)}` : "—"] },
    { cells: ["points in this report", META.cloud.points_in_report === META.cloud.points_total ? `all ${int(META.cloud.points_total)}` : `${int(META.cloud.points_in_report)} of ${int(META.cloud.points_total)} (a uniform subsample)`] },
  ]),
);

// ---- viewer ----
const canvas = document.getElementById("cloud");
let viewer = null;
const status = document.getElementById("viewer-status");
try {
  viewer = new Viewer(canvas, META);
} catch (e) {
  status.textContent = String(e.message || e);
  console.warn(e);
}

const legend = document.getElementById("legend");
function drawLegend() {
  const ctx = legend.getContext("2d");
  const w = legend.width, h = legend.height;
  ctx.clearRect(0, 0, w, h);
  if (!viewer) return;
  if (viewer.mode === 0) {
    const pal = paletteTable(viewer.palette);
    for (let x = 0; x < w - 20; x++) {
      const i = Math.round((x / (w - 21)) * 255);
      ctx.fillStyle = `rgb(${pal[4 * i]},${pal[4 * i + 1]},${pal[4 * i + 2]})`;
      ctx.fillRect(10 + x, 2, 1, 14);
    }
    ctx.fillStyle = "#ddd";
    ctx.font = "11px sans-serif";
    ctx.textAlign = "center";
    for (let k = 0; k <= 4; k++) {
      const t = viewer.prange[0] + ((viewer.prange[1] - viewer.prange[0]) * k) / 4;
      ctx.fillText(`${t.toFixed(1)} °C`, Math.min(w - 24, Math.max(24, 10 + ((w - 21) * k) / 4)), 30);
    }
  } else {
    const items = viewer.mode === 1
      ? [["#555", "not seen by the RGB camera"]]
      : [["rgb(51,204,77)", "both cameras"], ["rgb(64,115,242)", "RGB only"], ["rgb(242,140,25)", "TIR only"], ["#555", "neither"]];
    ctx.font = "11px sans-serif";
    let x = 10;
    for (const [c, label] of items) {
      ctx.fillStyle = c;
      ctx.fillRect(x, 6, 12, 12);
      ctx.fillStyle = "#ddd";
      ctx.fillText(label, x + 16, 16);
      x += 24 + ctx.measureText(label).width;
    }
  }
}

// While the view changes the viewer draws its moving budget of points; 250 ms after the
// last change it draws every point once.
let pending = false, restTimer = null;
function redraw(moving = true) {
  if (!viewer) return;
  if (moving) {
    viewer.moving = true;
    clearTimeout(restTimer);
    restTimer = setTimeout(() => { viewer.moving = false; redraw(false); }, 250);
  }
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => {
    pending = false;
    viewer.draw();
  });
}

// Element labels: made once, moved each frame (a transform, no new elements).
const labels = document.getElementById("labels");
const labelEls = [];
function placeLabels() {
  if (!labelEls.length) {
    viewer.rooms.forEach((r, ri) => {
      for (const e of r.meta.elements) {
        const d = el("div", { class: `label ${e.kind}`, text: `${r.meta.name} #${e.element}` });
        labels.append(d);
        labelEls.push({ d, ri, e, shown: true });
      }
    });
  }
  const rect = canvas.getBoundingClientRect();
  for (const l of labelEls) {
    const p = viewer.rooms[l.ri].visible ? viewer.toClient(viewer.world(l.ri, l.e.centroid)) : null;
    const show = !!p && p.x >= rect.left && p.x <= rect.right && p.y >= rect.top && p.y <= rect.bottom;
    if (show !== l.shown) {
      l.d.style.display = show ? "" : "none";
      l.shown = show;
    }
    if (show) l.d.style.transform = `translate(${(p.x - rect.left + 6).toFixed(1)}px, ${(p.y - rect.top - 8).toFixed(1)}px)`;
  }
}

const info = document.getElementById("pick");
function showPick(p) {
  window.thermoflowReport.lastPick = p;
  if (!p) {
    info.textContent = "no point under the cursor";
    return;
  }
  info.replaceChildren(
    table(["", ""], [
      { cells: ["room / scan / point", `${p.room} / ${p.scan} / ${p.point}`] },
      { cells: ["temperature", p.temperature_c === null ? "none (not seen by the thermal camera)" : `${p.temperature_c.toFixed(2)} °C`], attrs: { id: "pick-temperature" } },
      { cells: ["emissivity", p.emissivity.toFixed(3)] },
      { cells: ["range from the LiDAR", `${p.range_m.toFixed(3)} m`] },
      { cells: ["visible to RGB / TIR", `${p.rgb_visible ? "yes" : "no"} / ${p.tir_visible ? "yes" : "no"}`] },
      { cells: ["position (room frame)", p.xyz.map((v) => v.toFixed(3)).join(", ") + " m"] },
    ]),
  );
}

let showLodText = () => {};
if (viewer) {
  viewer.listeners.push(placeLabels);
  const mode = document.getElementById("mode"), palette = document.getElementById("palette");
  const tmin = document.getElementById("tmin"), tmax = document.getElementById("tmax");
  const lod = document.getElementById("lod"), lodText = document.getElementById("lod-text"), size = document.getElementById("size");
  tmin.value = viewer.prange[0].toFixed(1);
  tmax.value = viewer.prange[1].toFixed(1);
  const total = Math.max(1, META.cloud.points_in_report);
  lod.max = String(total);
  lod.step = String(Math.max(1, Math.round(total / 200)));
  lod.value = String(viewer.drawPoints);
  const showLod = () => {
    const was = viewer.moving;
    viewer.moving = true;
    lodText.textContent = `${int(viewer.drawnPoints())} points while moving, all at rest`;
    viewer.moving = was;
  };
  mode.onchange = () => { viewer.mode = Number(mode.value); viewer.recolour(); drawLegend(); redraw(false); };
  palette.onchange = () => { viewer.setPalette(palette.value); viewer.recolour(); drawLegend(); redraw(false); };
  const range = () => {
    const a = Number(tmin.value), b = Number(tmax.value);
    if (Number.isFinite(a) && Number.isFinite(b) && b > a) viewer.prange = [a, b];
    viewer.recolour();
    drawLegend();
    redraw(false);
  };
  tmin.onchange = range;
  tmax.onchange = range;
  lod.oninput = () => { viewer.drawPoints = Number(lod.value); showLod(); redraw(); };
  size.oninput = () => { viewer.pointSize = Number(size.value); redraw(); };
  const cut = document.getElementById("cut");
  cut.oninput = () => { viewer.cut = Number(cut.value) / 100; redraw(false); };
  showLodText = showLod;
  const rooms = document.getElementById("rooms");
  viewer.rooms.forEach((r, ri) => {
    const box = el("input", { type: "checkbox", id: `room-toggle-${ri}` });
    box.checked = true;
    box.onchange = () => { r.visible = box.checked; showLod(); redraw(false); };
    rooms.append(el("label", {}, box, ` ${r.meta.name}`));
  });
  document.getElementById("reset").onclick = () => { viewer.fitView(); redraw(false); };

  // Orbit (left drag), pan (right drag or shift), zoom (wheel); a click without a drag picks.
  let drag = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, moved: 0, pan: e.button === 2 || e.shiftKey };
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.moved += Math.abs(dx) + Math.abs(dy);
    drag.x = e.clientX;
    drag.y = e.clientY;
    if (drag.pan) {
      const s = viewer.dist / canvas.clientHeight, cy = Math.cos(viewer.yaw), sy = Math.sin(viewer.yaw);
      viewer.target[0] += (dx * sy - dy * cy * Math.sin(viewer.pitch)) * s;
      viewer.target[1] += (-dx * cy - dy * sy * Math.sin(viewer.pitch)) * s;
      viewer.target[2] += dy * Math.cos(viewer.pitch) * s;
    } else {
      viewer.yaw -= dx * 0.008;
      viewer.pitch = Math.max(-1.5, Math.min(1.5, viewer.pitch + dy * 0.008));
    }
    redraw();
  });
  canvas.addEventListener("pointerup", (e) => {
    if (drag && drag.moved < 4) showPick(viewer.pick(e.clientX, e.clientY));
    drag = null;
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    viewer.dist *= Math.exp(e.deltaY * 0.001);
    redraw();
  }, { passive: false });
  window.addEventListener("resize", () => redraw(false));
  drawLegend();
  showLod();
}

// ---- loading the cloud: one script per room, in order ----
let readyResolve;
const ready = new Promise((r) => (readyResolve = r));
window.thermoflowCloud = (ri, n, b64) => {
  if (viewer) viewer.addRoom(ri, n, decodeBase64(b64));
};
function loadRooms(i) {
  if (i >= META.rooms.length) {
    const loadMs = performance.now() - t0;
    if (viewer) {
      viewer.moving = false;
      viewer.draw();
      showLodText();
    }
    status.textContent = viewer ? `${int(viewer ? viewer.loadedPoints() : 0)} points loaded in ${(loadMs / 1000).toFixed(2)} s` : status.textContent;
    window.thermoflowReport.loadMs = loadMs;
    readyResolve(loadMs);
    return;
  }
  status.textContent = `loading room ${META.rooms[i].name} (${i + 1}/${META.rooms.length}) …`;
  const s = document.createElement("script");
  s.src = META.rooms[i].cloud;
  // While rooms load, each is shown at the moving budget; every point once all are in.
  s.onload = () => {
    if (viewer) {
      viewer.moving = true;
      viewer.draw();
    }
    loadRooms(i + 1);
  };
  s.onerror = () => { console.error(`cannot load ${META.rooms[i].cloud}`); loadRooms(i + 1); };
  document.body.append(s);
}

// ---- the campaign ----
const campaign = document.getElementById("campaign");
const skipped = run.skipped || [];
campaign.append(el("h3", { text: `Skipped scans (${skipped.length})` }));
campaign.append(skipped.length ? table(["room", "scan", "reason"], skipped.map((s) => ({ cells: [s.room, s.scan, s.error] }))) : el("p", { text: "none: every scan was processed" }));

const stages = run.stage_seconds || {};
campaign.append(el("h3", { text: "Where the run's time went" }));
const stageBox = el("div", { class: "chart tall" }, el("canvas", { id: "chart-stages" }));
campaign.append(stageBox);
chart(stageBox.firstChild, {
  type: "bar",
  data: { labels: Object.keys(stages), datasets: [{ label: "seconds summed over the scans", data: Object.values(stages), backgroundColor: "#6a8fd8" }] },
  options: { indexAxis: "y", scales: { x: axis("CPU seconds (summed over scans)"), y: Object.assign(axis("stage"), { ticks: { autoSkip: false } }) } },
});

campaign.append(el("h3", { text: "Calibration and pipeline (lineage hashes)" }));
const parts = new Map();
for (const r of META.rooms) for (const [k, v] of Object.entries(r.lineage || {})) {
  if (!parts.has(k)) parts.set(k, new Set());
  parts.get(k).add(v);
}
campaign.append(table(["part", "xxh3-128"], [...parts].map(([k, v]) => ({ cells: [k, [...v].join(", ")] }))));
if (META.calibration_toml) {
  campaign.append(el("details", {}, el("summary", { text: "calibration.toml" }), el("pre", { text: META.calibration_toml })));
}

const sens = META.sensitivity;
if (sens) {
  campaign.append(el("h3", { text: "How sure the temperatures are: sensitivity at this campaign's settings" }));
  campaign.append(el("p", {
    text: `An object at ${fmt(sens.object_temp_c, 1)} °C (the campaign's median) seen at ${fmt(sens.distance_m, 2)} m with ε ${fmt(sens.emissivity, 2)}, reflected ${fmt(sens.reflected_temp_c, 1)} °C, RH ${fmt(100 * sens.relative_humidity, 0)} %: how far its temperature moves when one setting is wrong.`,
  }));
  const grid = el("div", { class: "grid4" });
  campaign.append(grid);
  const units = { emissivity: "emissivity", reflected_temp_c: "reflected temperature (°C)", relative_humidity: "relative humidity (fraction)", distance_m: "distance (m)" };
  for (const p of Object.keys(units)) {
    const box = el("div", { class: "chart small" }, el("canvas", { id: `chart-sens-${p}` }));
    grid.append(box);
    const ds = ["two-path", "single-path"].map((m, k) => ({
      label: m,
      data: sens.rows.filter((r) => r.parameter === p && r.model === m).map((r) => ({ x: r.value, y: r.delta_k })),
      borderColor: k ? "#4b7bd8" : "#d84b4b",
      backgroundColor: k ? "#4b7bd8" : "#d84b4b",
      showLine: true,
    }));
    chart(box.firstChild, { type: "scatter", data: { datasets: ds }, options: { scales: { x: axis(units[p]), y: axis("ΔT (K)") } } });
  }
}

const regs = META.rooms.filter((r) => r.registration);
if (regs.length) {
  campaign.append(el("h3", { text: "Registration residuals" }));
  for (const r of regs) {
    const g = r.registration;
    campaign.append(el("p", { text: `${r.name}: RMS point-to-plane ${fmt(1000 * g.rms_before_m, 2)} → ${fmt(1000 * g.rms_after_m, 2)} mm over ${int(g.pairs)} pairs, ${g.iterations} iterations, ${g.converged ? "converged" : "not converged"}` }));
    const box = el("div", { class: "chart" }, el("canvas", { id: `chart-reg-${r.index}` }));
    campaign.append(box);
    chart(box.firstChild, {
      type: "bar",
      data: { labels: g.scans.map((s) => s.scan), datasets: [{ label: `${r.name}: RMS per scan`, data: g.scans.map((s) => 1000 * s.rms_m), backgroundColor: g.scans.map((s) => (s.held ? "#d8904b" : "#6a8fd8")) }] },
      options: { scales: { x: axis("scan"), y: axis("RMS point-to-plane (mm)") } },
    });
  }
}

// ---- the rooms ----
const roomsBox = document.getElementById("room-sections");
for (const r of META.rooms) {
  const sec = el("section", { class: "room", id: `room-${r.index}` });
  roomsBox.append(sec);
  sec.append(el("h2", { text: `Room ${r.name}` }));
  sec.append(el("p", { text: `${r.scans.length} scans, ${int(r.points_total)} points with a temperature, ${r.elements.length} elements.` }));
  sec.append(el("details", {}, el("summary", { text: `Scans (${r.scan_rows.length})` }),
    table(["scan", "yaw (°)", "pitch (°)", "points", "RGB-visible", "TIR-visible"],
      r.scan_rows.map((s) => ({ cells: [s.scan, fmt(s.yaw_deg, 1), fmt(s.pitch_deg, 1), int(s.n_points), int(s.n_rgb_visible), int(s.n_tir_visible)] })),
      { class: "scans" })));
  const pics = el("div", { class: "pictures" });
  pics.append(el("figure", {}, el("img", { src: r.panorama, alt: `panorama of ${r.name}` }), el("figcaption", { text: "Panorama from the rig: azimuth across, elevation down, temperature of the nearest surface." })));
  pics.append(el("figure", {}, el("img", { src: r.ceiling, alt: `ceiling of ${r.name}` }), el("figcaption", { text: "The ceiling seen from below with the elements found (magenta hot, cyan cold)." })));
  sec.append(pics);
  const h = r.histogram;
  const hbox = el("div", { class: "chart" }, el("canvas", { id: `chart-hist-${r.index}` }));
  sec.append(hbox);
  chart(hbox.firstChild, {
    type: "bar",
    data: { labels: h.counts.map((_, i) => (h.lo_c + (i + 0.5) * h.step_k).toFixed(1)), datasets: [{ label: `${r.name}: points per ${h.step_k.toFixed(2)} K`, data: h.counts, backgroundColor: "#d8704b", barPercentage: 1, categoryPercentage: 1 }] },
    options: { scales: { x: axis("temperature (°C)"), y: { type: "logarithmic", title: { display: true, text: "points" } } } },
  });
  sec.append(el("h3", { text: "Elements" }));
  sec.append(r.elements.length
    ? table(["#", "kind", "class", "centroid (m)", "mean / min / max (°C)", "points", "scans", "best thermal view"],
      r.elements.map((e) => ({
        attrs: { class: `element-row ${e.kind}`, "data-room": r.name, "data-element": String(e.element) },
        cells: [
          String(e.element), e.kind, e.class.replace("_", " "), e.centroid.map((v) => v.toFixed(2)).join(", "),
          `${fmt(e.t_mean_c)} / ${fmt(e.t_min_c)} / ${fmt(e.t_max_c)}`, int(e.n_points), String(e.n_scans),
          e.thumbnail ? el("figure", { class: "thumb" }, el("img", { src: e.thumbnail.file, alt: `element ${e.element}` }), el("figcaption", { text: `${e.thumbnail.view.scan}, raw ${e.thumbnail.view.raw_range.map((v) => v.toFixed(0)).join("–")}` })) : "—",
        ],
      })), { class: "elements", id: `elements-${r.index}` })
    : el("p", { text: "no elements found in this room" }));
}
for (const w of META.warnings || []) console.warn(w);

window.thermoflowReport = {
  ready,
  loadMs: null,
  lastPick: null,
  viewer,
  stats: () => ({ pointsLoaded: viewer ? viewer.loadedPoints() : 0, pointsDrawn: viewer ? viewer.drawnPoints() : 0, loadMs: window.thermoflowReport.loadMs, frames: viewer ? viewer.frames : 0 }),
  /** Client pixel of a room-frame point in the current view. */
  project: (roomIndex, xyz) => viewer && viewer.toClient(viewer.world(roomIndex, xyz)),
  /** Orbits for `ms` milliseconds, a frame per animation frame; resolves to the frame rate. */
  orbit: (ms) => new Promise((resolve) => {
    let start = null, frames = 0;
    viewer.moving = true;
    const step = (now) => {
      if (start === null) start = now;
      viewer.yaw += 0.01;
      viewer.draw();
      frames++;
      if (now - start < ms) {
        requestAnimationFrame(step);
        return;
      }
      const points = viewer.drawnPoints();
      viewer.moving = false;
      viewer.draw();
      resolve({ frames, seconds: (now - start) / 1000, fps: (frames - 1) / ((now - start) / 1000), points });
    };
    requestAnimationFrame(step);
  }),
};
loadRooms(0);
})();
