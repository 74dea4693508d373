// Surfplan viewer: a stored map shaded, robots and targets placed by click or JSON, a plan
// run as a job (/v1/jobs) and drawn with its elevation profiles and legs. Talks only to
// the service that served this page. The terrain helpers are in terrain.js.
"use strict";

const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#e377c2", "#17becf",
                 "#bcbd22", "#8c564b", "#d62728", "#7f7f7f"];
const $ = (id) => document.getElementById(id);

const state = { map: null, request: { robots: [], targets: [] }, job: null, picture: null,
                plan: null, planRequest: null, probes: {}, limitDeg: null,
                hover: { busy: false, next: null } };
const SNAP_CELLS = 3;  // the default snap radius, in cells of the map

function headers(json) {
  const h = {};
  const key = $("api-key").value.trim();
  if (key) h["X-API-Key"] = key;
  if (json) h["Content-Type"] = "application/json";
  return h;
}

async function api(method, path, body) {
  const response = await fetch(path, { method, headers: headers(body !== undefined),
                                       body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await response.text();
  const data = text ? JSON.parse(text) : null;
  if (!response.ok) {
    const error = new Error(data && data.message ? `${data.code}: ${data.message}` : response.statusText);
    error.body = data;
    throw error;
  }
  return data;
}

function say(text, isError) {
  $("message").textContent = text;
  $("message").className = isError ? "error" : "";
}

const el = svgEl;

// world (x, y) -> svg (x, -y): north up
function extent() {
  const b = state.map.bounds;
  return { x: b.min[0], y: b.min[1], w: b.max[0] - b.min[0], h: b.max[1] - b.min[1] };
}

async function loadMaps() {
  try {
    const { maps } = await api("GET", "/v1/maps");
    const select = $("map-select");
    select.innerHTML = "";
    select.appendChild(new Option(maps.length ? "(pick a map)" : "(no stored map)", ""));
    for (const m of maps) select.appendChild(new Option(`${m.name || m.map_id} (${m.map_id})`, m.map_id));
    // the map named in the address, else the one picked last, else the only one
    const asked = new URLSearchParams(location.search).get("map");
    const last = localStorage.getItem("surfplan-map");
    const known = (id) => id && maps.some((m) => m.map_id === id);
    const wanted = known(asked) ? asked : known(last) ? last : maps.length === 1 ? maps[0].map_id : "";
    if (wanted) {
      select.value = wanted;
      await pickMap(wanted);
    }
  } catch (e) {
    say(`could not list the maps: ${e.message}`, true);
  }
}

async function pickMap(mapId) {
  clearResult();
  if (!mapId) return;
  document.body.dataset.state = "loading";
  try {
    state.map = await api("GET", `/v1/maps/${mapId}`);
    const m = state.map;
    const e = extent();
    $("map-info").textContent = `${fmtDistance(e.w)} × ${fmtDistance(e.h)}, ${m.vertices} vertices, ` +
      `${m.faces} faces (${m.faces - m.passable_faces} impassable), ${m.obstacles} obstacles`;
    localStorage.setItem("surfplan-map", mapId);
    // a few cells of the map: where a click in closed ground may move to
    const cell = Math.sqrt(e.w * e.h / Math.max(m.vertices, 1));
    $("snap-radius").value = Number((SNAP_CELLS * cell).toPrecision(3));
    state.limitDeg = null;
    state.probes = {};
    const stage = $("stage");
    stage.setAttribute("viewBox", `${e.x} ${-(e.y + e.h)} ${e.w} ${e.h}`);
    const width = Math.min(2048, Math.max(256, Math.round(stage.clientWidth * (window.devicePixelRatio || 1))));
    const response = await fetch(`/v1/maps/${mapId}/hillshade.png?width=${width}`, { headers: headers(false) });
    if (!response.ok) throw new Error(`hillshade: ${response.status}`);
    if (state.picture) URL.revokeObjectURL(state.picture);
    state.picture = URL.createObjectURL(await response.blob());
    const layer = $("layer-map");
    layer.innerHTML = "";
    el("image", { href: state.picture, x: e.x, y: -(e.y + e.h), width: e.w, height: e.h,
                  preserveAspectRatio: "none", id: "hillshade" }, layer);
    drawScaleBar($("layer-scale"), e);
    state.request.map_id = mapId;
    writeRequest();
    drawPoints();
    probeAll();
    document.body.dataset.state = "ready";
    say("");
  } catch (err) {
    document.body.dataset.state = "error";
    say(`could not load the map: ${err.message}`, true);
  }
}

function radius() {
  const e = extent();
  return Math.max(e.w, e.h) / 90;
}

function drawPoints() {
  const layer = $("layer-points");
  layer.innerHTML = "";
  if (!state.map) return;
  const r = radius();
  drawSnaps(r);
  const robots = state.request.robots || [];
  robots.forEach((robot, i) => {
    const [x, y] = robot.start;
    const g = el("g", { class: "robot", "data-id": robot.id }, layer);
    el("rect", { x: x - r, y: -y - r, width: 2 * r, height: 2 * r, fill: COLOURS[i % COLOURS.length],
                 "stroke-width": r / 4 }, g);
    el("title", {}, g).textContent = `robot ${robot.id}`;
  });
  for (const target of state.request.targets || []) {
    const [x, y] = target.location;
    const g = el("g", { class: "target", "data-id": target.id }, layer);
    el("circle", { cx: x, cy: -y, r: r * 0.8, fill: "#ffd54a", "stroke-width": r / 5 }, g);
    el("title", {}, g).textContent = `target ${target.id}`;
  }
}

// where a point in closed ground moves (the plan's summary.snapped once a plan ran,
// else what the service said when the point was placed)
function drawSnaps(r) {
  const layer = $("layer-snaps");
  layer.innerHTML = "";
  const moved = {};
  for (const [id, info] of Object.entries(state.probes)) {
    if (info.snapped) moved[id] = { from: info.point.slice(0, 2), to: info.snapped.to };
  }
  if (state.plan) for (const s of (state.plan.summary.snapped || [])) moved[s.id] = s;
  for (const [id, s] of Object.entries(moved)) {
    const g = el("g", { class: "snap", "data-id": id, "data-to": JSON.stringify(s.to) }, layer);
    el("line", { x1: s.from[0], y1: -s.from[1], x2: s.to[0], y2: -s.to[1], "stroke-width": r / 4,
                 "stroke-dasharray": `${r / 2} ${r / 3}` }, g);
    el("circle", { cx: s.to[0], cy: -s.to[1], r: r * 0.45, "stroke-width": r / 6 }, g);
    el("title", {}, g).textContent = `${id} moved ${fmtDistance(Math.hypot(s.to[0] - s.from[0], s.to[1] - s.from[1]))} to passable ground`;
  }
}

function writeRequest() {
  const req = state.request;
  req.objective = $("objective").value;
  req.time_limit_ms = Number($("time-limit").value) || 2000;
  const snap = Number($("snap-radius").value);
  if (snap > 0) req.snap_radius = snap; else delete req.snap_radius;
  $("request").value = JSON.stringify(req, null, 1);
}

function applyJson() {
  try {
    const req = JSON.parse($("request").value);
    if (typeof req !== "object" || req === null || Array.isArray(req)) throw new Error("not an object");
    req.robots = req.robots || [];
    req.targets = req.targets || [];
    if (state.map) req.map_id = state.map.map_id;
    if (req.objective) $("objective").value = req.objective;
    if (req.time_limit_ms) $("time-limit").value = req.time_limit_ms;
    if (req.snap_radius !== undefined) $("snap-radius").value = req.snap_radius;
    state.request = req;
    probeAll();
    drawPoints();
    say("");
    return true;
  } catch (e) {
    say(`the request is not valid JSON: ${e.message}`, true);
    return false;
  }
}

function nextId(items, prefix) {
  const taken = new Set(items.map((item) => item.id));
  let k = items.length + 1;
  while (taken.has(`${prefix}${k}`)) k += 1;
  return `${prefix}${k}`;
}

function onStageClick(event) {
  if (!state.map) return;
  const stage = $("stage");
  const p = stage.createSVGPoint();
  p.x = event.clientX;
  p.y = event.clientY;
  const world = p.matrixTransform(stage.getScreenCTM().inverse());
  const e = extent();
  const x = Number(world.x.toFixed(3));
  const y = Number((-world.y).toFixed(3));
  if (x < e.x || x > e.x + e.w || y < e.y || y > e.y + e.h) return;
  const mode = document.querySelector("input[name=mode]:checked").value;
  let id;
  if (mode === "robot") {
    id = nextId(state.request.robots, "r");
    state.request.robots.push({ id, start: [x, y] });
  } else {
    id = nextId(state.request.targets, "t");
    state.request.targets.push({ id, location: [x, y] });
  }
  writeRequest();
  drawPoints();
  probe(id, [x, y]);
}

// ------------------------------------------------------- the ground under points
function pointUrl(x, y, snap) {
  const q = new URLSearchParams({ x: String(x), y: String(y) });
  if (snap > 0) q.set("snap_radius", String(snap));
  return `/v1/maps/${state.map.map_id}/point?${q}`;
}

// ask the service about one placed point; warn when it lies in closed ground
async function probe(id, xy) {
  if (!state.map) return;
  try {
    const info = await api("GET", pointUrl(xy[0], xy[1], Number($("snap-radius").value)));
    if (info.max_slope_deg !== undefined) state.limitDeg = info.max_slope_deg;
    if (info.status === "ok") delete state.probes[id]; else state.probes[id] = info;
  } catch (e) {
    delete state.probes[id];
  }
  drawWarnings();
  drawPoints();
}

function probeAll() {
  state.probes = {};
  drawWarnings();
  for (const r of state.request.robots || []) if (r.start) probe(r.id, r.start);
  for (const t of state.request.targets || []) if (t.location) probe(t.id, t.location);
}

function drawWarnings() {
  const list = $("warnings");
  list.innerHTML = "";
  for (const [id, info] of Object.entries(state.probes)) {
    const li = document.createElement("li");
    li.dataset.id = id;
    li.dataset.status = info.status;
    if (info.cause) li.dataset.cause = info.cause;
    if (info.status === "outside_map") {
      li.textContent = `${id} lies outside the map`;
    } else if (info.snapped) {
      li.dataset.snapped = JSON.stringify(info.snapped.to);
      li.textContent = `${id} is ${causeText(info.cause)}: it moves ${fmtDistance(info.snapped.distance)} ` +
        "to the nearest passable point";
    } else {
      li.textContent = `${id} is ${causeText(info.cause)}, with no passable ground within the snap radius`;
    }
    list.appendChild(li);
  }
}

// the readout of the point under the pointer: one request in flight, the latest wins
function onStageMove(event) {
  if (!state.map) return;
  const stage = $("stage");
  const p = stage.createSVGPoint();
  p.x = event.clientX;
  p.y = event.clientY;
  const world = p.matrixTransform(stage.getScreenCTM().inverse());
  state.hover.next = [world.x, -world.y];
  if (!state.hover.busy) readout();
}

async function readout() {
  const next = state.hover.next;
  if (!next || !state.map) return;
  state.hover.next = null;
  state.hover.busy = true;
  try {
    const e = extent();
    if (next[0] < e.x || next[0] > e.x + e.w || next[1] < e.y || next[1] > e.y + e.h) {
      $("readout-text").textContent = "outside the map";
    } else {
      const info = await api("GET", pointUrl(next[0], next[1], 0));
      $("readout").dataset.point = JSON.stringify(info.point);
      $("readout-text").textContent = readoutText(info);
    }
  } catch (err) {
    $("readout-text").textContent = err.message;
  } finally {
    state.hover.busy = false;
  }
  if (state.hover.next) readout();
}

function clearResult() {
  state.plan = null;
  $("download").disabled = true;
  $("profiles").innerHTML = "";
  $("profiles-box").hidden = true;
  $("legs").tBodies[0].innerHTML = "";
  $("layer-routes").innerHTML = "";
  $("summary").innerHTML = "";
  $("routes").innerHTML = "";
  $("unassigned").innerHTML = "";
  $("progress").value = 0;
  $("phase").textContent = "";
  delete document.body.dataset.jobId;
}

async function runPlan() {
  if (!state.map) { say("pick a map first", true); return; }
  if (!applyJson()) return;
  writeRequest();
  clearResult();
  const request = { ...state.request, geometry: true };
  state.planRequest = request;
  $("run").disabled = true;
  $("cancel").disabled = false;
  document.body.dataset.state = "running";
  say("submitting…");
  try {
    let job = await api("POST", "/v1/jobs", { kind: "plan", request });
    state.job = job.job_id;
    document.body.dataset.jobId = job.job_id;
    while (job.status === "queued" || job.status === "running") {
      $("progress").value = job.progress;
      $("phase").textContent = job.phase || job.status;
      say(`${job.status}…`);
      await new Promise((resolve) => setTimeout(resolve, 200));
      job = await api("GET", `/v1/jobs/${job.job_id}`);
    }
    $("progress").value = job.progress;
    $("phase").textContent = job.status;
    if (job.status === "done") {
      drawPlan(job.result);
      drawPoints();
      say(`plan done (job ${job.job_id})`);
      document.body.dataset.state = "done";
    } else if (job.status === "failed") {
      say(`${job.error.code}: ${job.error.message}`, true);
      document.body.dataset.state = "failed";
    } else {
      say("cancelled");
      document.body.dataset.state = "cancelled";
    }
  } catch (e) {
    say(e.message, true);
    document.body.dataset.state = "failed";
  } finally {
    state.job = null;
    $("run").disabled = false;
    $("cancel").disabled = true;
  }
}

async function cancelPlan() {
  if (state.job) {
    try { await api("DELETE", `/v1/jobs/${state.job}`); } catch (e) { say(e.message, true); }
  }
}

function colourOf(plan) {
  const index = {};
  plan.routes.forEach((route, i) => { index[route.robot] = COLOURS[i % COLOURS.length]; });
  return (robot) => index[robot];
}

function drawPlan(plan) {
  state.plan = plan;
  const layer = $("layer-routes");
  const width = radius() / 2.5;
  const robots = plan.routes.map((route) => route.robot);
  const colour = colourOf(plan);
  $("profiles").innerHTML = "";
  plan.routes.forEach((route) => {
    if (route.targets.length) {
      const coords = [];
      for (const leg of route.legs) {
        for (const c of (leg.geometry ? leg.geometry.coordinates : [])) coords.push(`${c[0]},${-c[1]}`);
      }
      const line = el("polyline", { class: "route", points: coords.join(" "), stroke: colour(route.robot),
                                     "stroke-width": width, "data-robot": route.robot }, layer);
      el("title", {}, line).textContent = `${route.robot}: ${route.targets.join(" → ")}`;
      drawProfile($("profiles"), route, colour(route.robot), state.limitDeg);
    }
    const item = document.createElement("li");
    item.dataset.robot = route.robot;
    item.innerHTML = `<span class="swatch" style="background:${colour(route.robot)}"></span>`;
    item.append(`${route.robot}: ${route.targets.length ? route.targets.join(" → ") : "(idle)"}` +
                ` — ${fmtDistance(route.distance)} in ${fmtDuration(route.duration)}` +
                (route.targets.length && typeof route.climb === "number"
                  ? `, climb ${fmtHeight(route.climb)}, max slope ${fmtDegrees(route.max_slope_deg)}` : ""));
    $("routes").appendChild(item);
  });
  $("profiles-box").hidden = $("profiles").children.length === 0;
  document.querySelector(".steep-key").textContent = `red: steeper than ${fmtDegrees(steepLimit(state.limitDeg))}`;
  fillLegTable($("legs").tBodies[0], plan, colour);
  const fields = [["total_distance", "total distance", fmtDistance], ["makespan", "makespan", fmtDuration],
                  ["assigned", "assigned", String], ["unassigned", "unassigned", String]];
  const summary = $("summary");
  for (const [key, label, format] of fields) {
    const dt = document.createElement("dt");
    dt.textContent = label;
    const dd = document.createElement("dd");
    dd.dataset.field = key;
    dd.dataset.value = JSON.stringify(plan.summary[key]);
    dd.textContent = format(plan.summary[key]);
    summary.append(dt, dd);
  }
  for (const s of (plan.summary.snapped || [])) {
    const dt = document.createElement("dt");
    dt.textContent = `${s.id} moved`;
    const dd = document.createElement("dd");
    dd.dataset.snapped = s.id;
    dd.textContent = `${fmtDistance(s.distance)} to passable ground`;
    summary.append(dt, dd);
  }
  for (const u of plan.unassigned) {
    const item = document.createElement("li");
    item.dataset.target = u.target;
    item.dataset.reason = u.reason;
    if (u.cause) item.dataset.cause = u.cause;
    item.textContent = `${u.target}: ${reasonText(u)}`;
    $("unassigned").appendChild(item);
  }
  if (!plan.unassigned.length) $("unassigned").innerHTML = "<li>none</li>";
  $("download").disabled = false;
  document.body.dataset.robots = robots.length;
}

function init() {
  $("api-key").value = localStorage.getItem("surfplan-api-key") || "";
  $("api-key").addEventListener("change", () => {
    localStorage.setItem("surfplan-api-key", $("api-key").value.trim());
    loadMaps();
  });
  $("map-select").addEventListener("change", (e) => pickMap(e.target.value));
  $("stage").addEventListener("click", onStageClick);
  $("stage").addEventListener("mousemove", onStageMove);
  $("download").addEventListener("click", () => {
    if (state.plan) downloadJSON(`plan-${state.plan.map_id}.geojson`, planGeoJSON(state.plan, state.planRequest,
                                  state.map && state.map.crs ? state.map.crs.frame : null));
  });
  $("apply").addEventListener("click", applyJson);
  $("run").addEventListener("click", runPlan);
  $("cancel").addEventListener("click", cancelPlan);
  $("clear").addEventListener("click", () => {
    state.request = { map_id: state.map ? state.map.map_id : undefined, robots: [], targets: [] };
    state.probes = {};
    drawWarnings();
    clearResult();
    writeRequest();
    drawPoints();
  });
  $("objective").addEventListener("change", writeRequest);
  $("time-limit").addEventListener("change", writeRequest);
  $("snap-radius").addEventListener("change", () => { writeRequest(); probeAll(); });
  for (const radio of document.querySelectorAll("input[name=mode]")) {
    radio.addEventListener("change", () => { $("mode-name").textContent = radio.value; });
  }
  writeRequest();
  loadMaps();
}

init();
