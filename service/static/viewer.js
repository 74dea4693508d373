// Surfplan viewer: a stored map shaded, robots and targets placed by click or JSON, a plan
// run as a job (/v1/jobs) and drawn. Talks only to the service that served this page.
"use strict";

const SVG = "http://www.w3.org/2000/svg";
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#e377c2", "#17becf",
                 "#bcbd22", "#8c564b", "#d62728", "#7f7f7f"];
const $ = (id) => document.getElementById(id);

const state = { map: null, request: { robots: [], targets: [] }, job: null, picture: null };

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

function fmt(value) {
  return typeof value === "number" ? value.toFixed(3) : String(value);
}

function el(name, attrs, parent) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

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
    const wanted = new URLSearchParams(location.search).get("map");
    if (wanted && maps.some((m) => m.map_id === wanted)) {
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
    $("map-info").textContent = `${m.vertices} vertices, ${m.faces} faces ` +
      `(${m.faces - m.passable_faces} impassable), ${m.obstacles} obstacles`;
    const e = extent();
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
    state.request.map_id = mapId;
    writeRequest();
    drawPoints();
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

function writeRequest() {
  const req = state.request;
  req.objective = $("objective").value;
  req.time_limit_ms = Number($("time-limit").value) || 2000;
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
    state.request = req;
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
  if (mode === "robot") {
    state.request.robots.push({ id: nextId(state.request.robots, "r"), start: [x, y] });
  } else {
    state.request.targets.push({ id: nextId(state.request.targets, "t"), location: [x, y] });
  }
  writeRequest();
  drawPoints();
}

function clearResult() {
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

function drawPlan(plan) {
  const layer = $("layer-routes");
  const width = radius() / 2.5;
  const robots = plan.routes.map((route) => route.robot);
  plan.routes.forEach((route, i) => {
    const colour = COLOURS[i % COLOURS.length];
    if (route.targets.length) {
      const coords = [];
      for (const leg of route.legs) {
        for (const c of (leg.geometry ? leg.geometry.coordinates : [])) coords.push(`${c[0]},${-c[1]}`);
      }
      const line = el("polyline", { class: "route", points: coords.join(" "), stroke: colour,
                                     "stroke-width": width, "data-robot": route.robot }, layer);
      el("title", {}, line).textContent = `${route.robot}: ${route.targets.join(" → ")}`;
    }
    const item = document.createElement("li");
    item.dataset.robot = route.robot;
    item.innerHTML = `<span class="swatch" style="background:${colour}"></span>`;
    item.append(`${route.robot}: ${route.targets.length ? route.targets.join(" → ") : "(idle)"}` +
                ` — ${fmt(route.distance)} (duration ${fmt(route.duration)})`);
    $("routes").appendChild(item);
  });
  const fields = [["total_distance", "total distance"], ["makespan", "makespan"],
                  ["assigned", "assigned"], ["unassigned", "unassigned"]];
  const summary = $("summary");
  for (const [key, label] of fields) {
    const dt = document.createElement("dt");
    dt.textContent = label;
    const dd = document.createElement("dd");
    dd.dataset.field = key;
    dd.dataset.value = JSON.stringify(plan.summary[key]);
    const value = plan.summary[key];
    dd.textContent = key === "assigned" || key === "unassigned" ? String(value) : fmt(value);
    summary.append(dt, dd);
  }
  for (const u of plan.unassigned) {
    const item = document.createElement("li");
    item.dataset.target = u.target;
    item.dataset.reason = u.reason;
    item.textContent = `${u.target}: ${u.reason.replace(/_/g, " ")}`;
    $("unassigned").appendChild(item);
  }
  if (!plan.unassigned.length) $("unassigned").innerHTML = "<li>none</li>";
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
  $("apply").addEventListener("click", applyJson);
  $("run").addEventListener("click", runPlan);
  $("cancel").addEventListener("click", cancelPlan);
  $("clear").addEventListener("click", () => {
    state.request = { map_id: state.map ? state.map.map_id : undefined, robots: [], targets: [] };
    clearResult();
    writeRequest();
    drawPoints();
  });
  $("objective").addEventListener("change", writeRequest);
  $("time-limit").addEventListener("change", writeRequest);
  for (const radio of document.querySelectorAll("input[name=mode]")) {
    radio.addEventListener("change", () => { $("mode-name").textContent = radio.value; });
  }
  writeRequest();
  loadMaps();
}

init();
