// Surfplan viewer, the terrain part: units, the scale bar, the readout of the point
// under the pointer, elevation profiles, the leg table and the GeoJSON export.
// Plain functions over the API's answers; viewer.js wires them to the page.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const STEEP_DEFAULT_DEG = 15;  // "steep" on a map without a slope limit
const STEEP_SHARE = 0.75;  // else: this share of the map's limit

function svgEl(name, attrs, parent) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

// ----------------------------------------------------------------------- units
function fmtDistance(metres) {
  if (typeof metres !== "number" || !Number.isFinite(metres)) return "–";
  return Math.abs(metres) < 1000 ? `${metres.toFixed(1)} m` : `${(metres / 1000).toFixed(2)} km`;
}

function fmtHeight(metres) {
  return typeof metres === "number" && Number.isFinite(metres) ? `${metres.toFixed(1)} m` : "–";
}

function fmtDegrees(deg) {
  return typeof deg === "number" && Number.isFinite(deg) ? `${deg.toFixed(1)}°` : "–";
}

function fmtDuration(seconds) {
  if (typeof seconds !== "number" || !Number.isFinite(seconds)) return "–";
  if (seconds < 120) return `${seconds.toFixed(1)} s`;
  if (seconds < 7200) return `${(seconds / 60).toFixed(1)} min`;
  return `${(seconds / 3600).toFixed(2)} h`;
}

// 1, 2 or 5 times a power of ten, at most `most`
function niceLength(most) {
  const power = Math.pow(10, Math.floor(Math.log10(most)));
  for (const step of [5, 2, 1]) if (step * power <= most) return step * power;
  return power;
}

// ------------------------------------------------------------------- scale bar
// drawn in map units at the south-west corner, so it scales with the picture
function drawScaleBar(layer, e) {
  layer.innerHTML = "";
  const length = niceLength(e.w / 4);
  const pad = Math.max(e.w, e.h) / 40;
  const x = e.x + pad;
  const y = -(e.y + pad);
  const tall = pad / 3;
  const g = svgEl("g", { id: "scale-bar", "data-length": length }, layer);
  svgEl("rect", { x: x - pad / 4, y: y - tall - pad * 1.2, width: length + pad / 2,
                  height: tall + pad * 1.5, class: "scale-back" }, g);
  svgEl("rect", { x, y: y - tall, width: length / 2, height: tall, class: "scale-dark" }, g);
  svgEl("rect", { x: x + length / 2, y: y - tall, width: length / 2, height: tall,
                  class: "scale-light" }, g);
  const label = svgEl("text", { x: x + length / 2, y: y - tall - pad * 0.25, "font-size": pad * 0.75,
                                "text-anchor": "middle", class: "scale-text" }, g);
  label.textContent = fmtDistance(length).replace(".0 m", " m").replace(".00 km", " km");
}

// ------------------------------------------------------------- closed ground
function causeText(cause) {
  switch (cause) {
    case "slope": return "too steep for this map";
    case "profile": return "too steep or too close to an obstacle for this robot";
    case "nodata": return "no terrain data here";
    case "obstacle": return "inside an obstacle";
    default: return "impassable";
  }
}

function reasonText(u) {
  if (u.reason === "in_obstacle" && u.cause) return causeText(u.cause);
  return u.reason.replace(/_/g, " ");
}

// --------------------------------------------------------------- the readout
function readoutText(info) {
  if (!info || info.status === "outside_map") return "outside the map";
  const [x, y, z] = info.point;
  const parts = [`x ${x.toFixed(1)}`, `y ${y.toFixed(1)}`, `z ${fmtHeight(z)}`,
                 `slope ${fmtDegrees(info.slope_deg)}`];
  if (info.lonlat) parts.push(`lon ${info.lonlat[0].toFixed(6)}`, `lat ${info.lonlat[1].toFixed(6)}`);
  if (info.status !== "ok") parts.push(causeText(info.cause));
  return parts.join("  ·  ");
}

// ------------------------------------------------------------------ profiles
function steepLimit(limitDeg) {
  return typeof limitDeg === "number" ? STEEP_SHARE * limitDeg : STEEP_DEFAULT_DEG;
}

// distance along the route (surface length) against height, and each segment's grade
function routeProfile(route) {
  const along = [];
  const height = [];
  const grade = [];
  let total = 0;
  let last = null;
  for (const leg of route.legs) {
    for (const c of (leg.geometry ? leg.geometry.coordinates : [])) {
      if (last) {
        const dx = c[0] - last[0];
        const dy = c[1] - last[1];
        const dz = c[2] - last[2];
        const run = Math.hypot(dx, dy);
        const step = Math.hypot(run, dz);
        if (step === 0) continue;  // a leg starts where the last one ended
        total += step;
        grade.push(run > 0 ? Math.atan2(Math.abs(dz), run) * 180 / Math.PI : 0);
      }
      along.push(total);
      height.push(c[2]);
      last = c;
    }
  }
  return { along, height, grade };
}

function drawProfile(box, route, colour, limitDeg) {
  const prof = routeProfile(route);
  if (prof.along.length < 2) return null;
  const W = 560;
  const H = 150;
  const M = { left: 66, right: 10, top: 10, bottom: 28 };
  const zMin = Math.min(...prof.height);
  const zMax = Math.max(...prof.height);
  const span = Math.max(zMax - zMin, 1e-9);
  const dMax = prof.along[prof.along.length - 1];
  const sx = (d) => M.left + (W - M.left - M.right) * d / dMax;
  const sy = (z) => H - M.bottom - (H - M.top - M.bottom) * (z - zMin) / span;
  const figure = document.createElement("figure");
  figure.className = "profile";
  figure.dataset.robot = route.robot;
  const svg = svgEl("svg", { viewBox: `0 0 ${W} ${H}`, class: "profile-chart",
                             "data-robot": route.robot }, figure);
  const pts = prof.along.map((d, k) => `${sx(d).toFixed(2)},${sy(prof.height[k]).toFixed(2)}`);
  svgEl("polygon", { points: `${sx(0)},${H - M.bottom} ${pts.join(" ")} ${sx(dMax)},${H - M.bottom}`,
                     class: "profile-fill" }, svg);
  const line = svgEl("polyline", { points: pts.join(" "), class: "profile-line", stroke: colour }, svg);
  line.dataset.profile = JSON.stringify(prof.along.map((d, k) => [d, prof.height[k]]));
  const limit = steepLimit(limitDeg);
  let steep = 0;
  prof.grade.forEach((g, k) => {
    if (g < limit) return;
    steep += 1;
    svgEl("line", { x1: sx(prof.along[k]), y1: sy(prof.height[k]), x2: sx(prof.along[k + 1]),
                    y2: sy(prof.height[k + 1]), class: "profile-steep" }, svg);
  });
  svg.dataset.steep = steep;
  svg.dataset.steepDeg = limit;
  // axes: heights on the left, distances below
  svgEl("line", { x1: M.left, y1: H - M.bottom, x2: W - M.right, y2: H - M.bottom, class: "axis" }, svg);
  svgEl("line", { x1: M.left, y1: M.top, x2: M.left, y2: H - M.bottom, class: "axis" }, svg);
  const label = (x, y, text, anchor, cls) => {
    const t = svgEl("text", { x, y, "text-anchor": anchor, class: cls || "tick" }, svg);
    t.textContent = text;
    return t;
  };
  label(M.left - 4, sy(zMax) + 4, fmtHeight(zMax), "end").dataset.value = zMax;
  label(M.left - 4, sy(zMin), fmtHeight(zMin), "end").dataset.value = zMin;
  label(M.left, H - 8, "0", "start");
  label(W - M.right, H - 8, fmtDistance(dMax), "end").dataset.value = dMax;
  const caption = document.createElement("figcaption");
  caption.innerHTML = `<span class="swatch" style="background:${colour}"></span>`;
  caption.append(`${route.robot}: ${fmtDistance(dMax)}, climb ${fmtHeight(route.climb)}, ` +
                 `descent ${fmtHeight(route.descent)}, max slope ${fmtDegrees(route.max_slope_deg)}`);
  figure.appendChild(caption);
  box.appendChild(figure);
  return figure;
}

// ----------------------------------------------------------------- leg table
function fillLegTable(tbody, plan, colourOf) {
  tbody.innerHTML = "";
  for (const route of plan.routes) {
    route.legs.forEach((leg, k) => {
      const tr = document.createElement("tr");
      tr.dataset.robot = route.robot;
      tr.dataset.leg = k;
      const cells = [
        ["robot", route.robot, route.robot],
        ["leg", `${leg.from} → ${leg.to}`, `${leg.from}>${leg.to}`],
        ["distance", fmtDistance(leg.distance), leg.distance],
        ["climb", fmtHeight(leg.climb), leg.climb],
        ["descent", fmtHeight(leg.descent), leg.descent],
        ["max_slope_deg", fmtDegrees(leg.max_slope_deg), leg.max_slope_deg],
        ["arrival", fmtDuration(leg.arrival), leg.arrival],
      ];
      for (const [field, text, value] of cells) {
        const td = document.createElement("td");
        td.dataset.field = field;
        td.dataset.value = JSON.stringify(value === undefined ? null : value);
        td.textContent = text;
        if (field === "robot") td.style.borderLeft = `4px solid ${colourOf(route.robot)}`;
        tr.appendChild(td);
      }
      tbody.appendChild(tr);
    });
  }
}

// ------------------------------------------------------------------- GeoJSON
// the plan as a FeatureCollection: one LineString per leg, one Point per robot start
// and per target (with where it went, or why not), in the map's coordinates
function planGeoJSON(plan, request, frame = null) {
  const features = [];
  const robotOf = {};
  for (const route of plan.routes) {
    for (const t of route.targets) robotOf[t] = route.robot;
    route.legs.forEach((leg, k) => {
      if (!leg.geometry) return;
      features.push({ type: "Feature", geometry: leg.geometry,
                      properties: { kind: "leg", robot: route.robot, index: k, from: leg.from,
                                    to: leg.to, distance: leg.distance, climb: leg.climb,
                                    descent: leg.descent, max_slope_deg: leg.max_slope_deg,
                                    arrival: leg.arrival } });
    });
  }
  const snapped = {};
  for (const s of (plan.summary.snapped || [])) snapped[s.id] = s;
  const point = (id, xy, properties) => {
    const moved = snapped[id];
    const coordinates = moved ? moved.to : xy;
    features.push({ type: "Feature", geometry: { type: "Point", coordinates },
                    properties: { id, ...properties, ...(moved ? { snapped_from: moved.from } : {}) } });
  };
  for (const r of request.robots || []) point(r.id, r.start, { kind: "robot" });
  const reasons = {};
  for (const u of plan.unassigned) reasons[u.target] = u;
  for (const t of request.targets || []) {
    const u = reasons[t.id];
    point(t.id, t.location, { kind: "target", robot: robotOf[t.id] || null,
                              reason: u ? u.reason : null, cause: u && u.cause ? u.cause : null });
  }
  const collection = { type: "FeatureCollection", features,
                       properties: { map_id: plan.map_id, summary: plan.summary } };
  // a geo-referenced map: name the metric frame the coordinates are in, as GIS tools
  // (GDAL, QGIS) read it; a client wanting RFC 7946 lon/lat asks the plan with
  // "crs": "EPSG:4326"
  if (frame) {
    collection.crs = { type: "name",
                       properties: { name: `urn:ogc:def:crs:${frame.replace(":", "::")}` } };
  }
  return collection;
}

function downloadJSON(name, data) {
  const blob = new Blob([JSON.stringify(data, null, 1)], { type: "application/geo+json" });
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}
