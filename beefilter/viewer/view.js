"use strict";
// The season viewer's page (beefilter/view.py embeds this file and the data).  State lives in
// `view`; every change of day, pass, colour or side redraws from the decoded typed arrays.
(async function () {
  const META = JSON.parse(document.getElementById("meta").textContent);
  const TYPES = { uint8: Uint8Array, int8: Int8Array, uint16: Uint16Array, int32: Int32Array, float32: Float32Array };
  const $ = (id) => document.getElementById(id);
  const status = $("status");
  const view = { ready: false, draws: 0, lastDrawMs: NaN, errors: [] };
  window.beefilterView = view;

  async function gunzip(b64) {
    // a data: URL lets the browser decode base64 natively; DecompressionStream undoes the gzip
    const res = await fetch("data:application/octet-stream;base64," + b64);
    return new Response(res.body.pipeThrough(new DecompressionStream("gzip"))).arrayBuffer();
  }
  async function load(name) {
    const spec = META.arrays[name];
    if (!spec) return null;
    const buf = await gunzip(document.getElementById("array-" + name).textContent);
    return new TYPES[spec.dtype](buf);
  }

  let A;
  try {
    const names = Object.keys(META.arrays);
    const arrays = await Promise.all(names.map(load));
    A = Object.fromEntries(names.map((k, i) => [k, arrays[i]]));
  } catch (e) {
    status.textContent = "could not decode the embedded data: " + e;
    throw e;
  }

  const N = META.cells, D = META.days, T = META.daily_t;
  const cellId = A.cell_id || null;  // a region's cells keep their season indices
  const idOf = (i) => (cellId ? cellId[i] : i);
  const localOf = new Map();
  if (cellId) cellId.forEach((c, i) => localOf.set(c, i));
  const toLocal = (c) => (cellId ? (localOf.has(c) ? localOf.get(c) : -1) : (c >= 0 && c < N ? c : -1));
  const passes = { filtered: { probs: A.filtered, counts: A.counts, std: A.counts_std_rates || A.counts_std } };
  if (A.smoothed) passes.smoothed = { probs: A.smoothed, counts: A.smoothed_counts,
                                      std: A.smoothed_counts_std_rates || A.smoothed_counts_std };
  const state = { day: Math.max(D - 1, 0), pass: A.smoothed ? "smoothed" : "filtered", colour: "class",
                  side: META.sides[0], cell: -1, playing: null };
  view.state = state;

  const rgba = (hex, a = 255) => { const v = parseInt(hex.slice(1), 16);
    return ((a << 24) | ((v & 255) << 16) | (((v >> 8) & 255) << 8) | (v >> 16)) >>> 0; };
  const CLASS_RGBA = META.colors.map((c) => rgba(c));
  const GREY = rgba("#c8c8c8"), BG = rgba("#ffffff");
  // viridis at 9 stops, linearly interpolated to 256 entries
  const VIRIDIS = ["#440154", "#472d7b", "#3b528b", "#2c728e", "#21918c", "#28ae80", "#5ec962", "#addc30", "#fde725"];
  const RAMP = new Uint32Array(256), RAMP_CSS = [];
  for (let q = 0; q < 256; q++) {
    const x = (q / 255) * (VIRIDIS.length - 1), j = Math.min(Math.floor(x), VIRIDIS.length - 2), f = x - j;
    const a = parseInt(VIRIDIS[j].slice(1), 16), b = parseInt(VIRIDIS[j + 1].slice(1), 16);
    const mix = (s) => Math.round(((a >> s) & 255) * (1 - f) + ((b >> s) & 255) * f);
    const [r, g, bl] = [mix(16), mix(8), mix(0)];
    RAMP[q] = ((255 << 24) | (bl << 16) | (g << 8) | r) >>> 0;
    RAMP_CSS.push(`rgb(${r},${g},${bl})`);
  }
  const observed = (d, i) => { const k = d * N + i; return (A.observed[k >> 3] >> (7 - (k & 7))) & 1; };

  // ---- the map: a pixel -> cell index raster per side, recoloured per day ----
  const map = $("map"), mctx = map.getContext("2d");
  let raster = null, image = null, centres = null;
  function buildRaster(side) {
    const cells = [];
    for (let i = 0; i < N; i++) if (A.side[i] === side) cells.push(i);
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity, rmax = 0;
    for (const i of cells) {
      const x = A.xy[2 * i], y = A.xy[2 * i + 1];
      x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
      rmax = Math.max(rmax, A.radius[i]);
    }
    const width = Math.max(200, Math.min(1000, window.innerWidth - 260));
    const pad = 4, scale = Math.min((width - 2 * pad) / Math.max(x1 - x0 + 2 * rmax, 1e-6), 900 / Math.max(y1 - y0 + 2 * rmax, 1e-6));
    const W = Math.ceil((x1 - x0 + 2 * rmax) * scale + 2 * pad), H = Math.ceil((y1 - y0 + 2 * rmax) * scale + 2 * pad);
    map.width = W; map.height = H;
    const cellOf = new Int32Array(W * H).fill(-1);
    centres = new Float32Array(2 * N).fill(NaN);
    for (const i of cells) {
      const cx = (A.xy[2 * i] - x0 + rmax) * scale + pad, cy = (y1 - A.xy[2 * i + 1] + rmax) * scale + pad;  // y up
      centres[2 * i] = cx; centres[2 * i + 1] = cy;
      const r = Math.max(A.radius[i] * scale * 0.92, 0.5), r2 = r * r;
      for (let py = Math.max(0, Math.floor(cy - r)); py <= Math.min(H - 1, Math.ceil(cy + r)); py++)
        for (let px = Math.max(0, Math.floor(cx - r)); px <= Math.min(W - 1, Math.ceil(cx + r)); px++)
          if ((px + 0.5 - cx) ** 2 + (py + 0.5 - cy) ** 2 <= r2) cellOf[py * W + px] = i;
      const c = Math.min(H - 1, Math.floor(cy)) * W + Math.min(W - 1, Math.floor(cx));
      if (cellOf[c] < 0) cellOf[c] = i;  // cells under a pixel still show
    }
    raster = { cellOf, W, H, scale };
    image = mctx.createImageData(W, H);
  }
  const colours = new Uint32Array(N);
  function drawMap() {
    const probs = passes[state.pass].probs, base = state.day * N * 4, mode = state.colour;
    for (let i = 0; i < N; i++) {
      if (D === 0 || !observed(state.day, i)) { colours[i] = GREY; continue; }
      const o = base + 4 * i;
      if (mode === "class") {
        let k = 0;
        for (let j = 1; j < 4; j++) if (probs[o + j] > probs[o + k]) k = j;
        colours[i] = CLASS_RGBA[k];
      } else colours[i] = RAMP[probs[o + Number(mode)]];
    }
    const px = new Uint32Array(image.data.buffer), cellOf = raster.cellOf;
    for (let p = 0; p < cellOf.length; p++) { const c = cellOf[p]; px[p] = c < 0 ? BG : colours[c]; }
    mctx.putImageData(image, 0, 0);
    if (state.cell >= 0 && A.side[state.cell] === state.side) {
      mctx.strokeStyle = "#000"; mctx.lineWidth = 2; mctx.beginPath();
      mctx.arc(centres[2 * state.cell], centres[2 * state.cell + 1], Math.max(A.radius[state.cell] * raster.scale * 1.6, 5), 0, 2 * Math.PI);
      mctx.stroke();
    }
  }

  // ---- the totals over time (Eq. 7-8), the truth dotted, the shown day marked ----
  const totals = $("totals"), tctx = totals.getContext("2d");
  const tStart = META.season_start, tEnd = Math.max(META.season_end, tStart + 1e-6);
  const tEndTotals = A.truth_t && A.truth_t.length ? Math.max(tEnd, A.truth_t[A.truth_t.length - 1]) : tEnd;
  function drawTotals() {
    const W = totals.width, H = totals.height, L = 60, R = 150, Tp = 18, B = 30;
    tctx.clearRect(0, 0, W, H);
    const p = passes[state.pass];
    let top = 1, low = Infinity;
    for (let i = 0; i < D * 4; i++) { top = Math.max(top, p.counts[i] + 2 * p.std[i]); if (p.counts[i] > 0) low = Math.min(low, p.counts[i]); }
    if (A.truth_counts) for (const v of A.truth_counts) { top = Math.max(top, v); if (v > 0) low = Math.min(low, v); }
    // log scale (Fig. 16) from a factor 3 below the smallest total to a little above the largest band
    const ly0 = Math.log10(Math.max(0.5, Number.isFinite(low) ? low / 3 : 0.5)), ly1 = Math.log10(top * 1.3);
    const X = (t) => L + ((t - tStart) / (tEndTotals - tStart)) * (W - L - R);
    const Y = (v) => Tp + (1 - (Math.min(Math.max(Math.log10(Math.max(v, 1e-9)), ly0), ly1) - ly0) / (ly1 - ly0)) * (H - Tp - B);
    tctx.strokeStyle = "#ddd"; tctx.fillStyle = "#555"; tctx.font = "11px sans-serif"; tctx.lineWidth = 1;
    for (let e = Math.floor(ly0); e <= Math.ceil(ly1); e++) for (const m of [1, 2, 5]) {
      const v = m * 10 ** e, lv = Math.log10(v);
      if (lv < ly0 || lv > ly1) continue;
      tctx.beginPath(); tctx.moveTo(L, Y(v)); tctx.lineTo(W - R, Y(v)); tctx.stroke();
      tctx.fillText(String(v), 8, Y(v) + 4);
    }
    for (let t = Math.ceil(tStart / 5) * 5; t <= tEndTotals; t += 5) tctx.fillText(String(t), X(t) - 6, H - 10);
    tctx.fillText("day", W - R + 24, H - 10);
    for (let k = 0; k < 4; k++) {
      tctx.fillStyle = META.colors[k] + "40"; tctx.beginPath();
      for (let d = 0; d < D; d++) tctx.lineTo(X(T[d]), Y(p.counts[4 * d + k] + 2 * p.std[4 * d + k]));
      for (let d = D - 1; d >= 0; d--) tctx.lineTo(X(T[d]), Y(p.counts[4 * d + k] - 2 * p.std[4 * d + k]));
      tctx.fill();
      tctx.strokeStyle = META.colors[k]; tctx.lineWidth = 1.5; tctx.setLineDash([]); tctx.beginPath();
      for (let d = 0; d < D; d++) tctx.lineTo(X(T[d]), Y(p.counts[4 * d + k]));
      tctx.stroke();
      if (A.truth_counts) {
        tctx.setLineDash([2, 3]); tctx.beginPath();
        for (let d = 0; d < A.truth_t.length; d++) tctx.lineTo(X(A.truth_t[d]), Y(A.truth_counts[4 * d + k]));
        tctx.stroke(); tctx.setLineDash([]);
      }
      tctx.fillStyle = META.colors[k];
      tctx.fillText(`${META.classes[k]} ${D ? p.counts[4 * state.day + k].toFixed(0) : ""}`, W - R + 12, Tp + 14 + 16 * k);
    }
    tctx.fillStyle = "#555";
    tctx.fillText(`expected totals ±2 sd (${["Eq. 8", META.misfit_band ? "the model's misfit" : "", META.rate_bands ? "the rates" : ""].filter(Boolean).join(", ")}), ${state.pass}` +
                  (A.truth_counts ? "; dotted: truth" : "") + "; right: at the shown day", L, 12);
    if (D) { tctx.strokeStyle = "#000"; tctx.beginPath(); tctx.moveTo(X(T[state.day]), Tp); tctx.lineTo(X(T[state.day]), H - B); tctx.stroke(); }
  }

  // ---- a cell's history: class probabilities, observations, Viterbi episodes, truth ----
  const tl = $("cell-timeline"), cctx = tl.getContext("2d");
  const EGG_DAYS = 3;  // the chain's egg stage (§4.4.1): a Viterbi episode's egg -> larva day
  function drawCell(i) {
    const W = tl.width, H = tl.height, L = 60, R = 20, top = 10, plotH = 160, rowH = 22;
    const X = (t) => L + ((t - tStart) / (tEnd - tStart)) * (W - L - R);
    cctx.clearRect(0, 0, W, H);
    cctx.font = "11px sans-serif"; cctx.lineWidth = 1; cctx.strokeStyle = "#ddd"; cctx.fillStyle = "#555";
    for (const v of [0, 0.5, 1]) {
      const y = top + (1 - v) * plotH;
      cctx.beginPath(); cctx.moveTo(L, y); cctx.lineTo(W - R, y); cctx.stroke(); cctx.fillText(v.toFixed(1), 30, y + 4);
    }
    for (const name of Object.keys(passes)) {
      const probs = passes[name].probs;
      cctx.setLineDash(name === "smoothed" ? [5, 3] : []);
      for (let k = 0; k < 4; k++) {
        cctx.strokeStyle = META.colors[k]; cctx.lineWidth = 1.5; cctx.beginPath();
        let pen = false;
        for (let d = 0; d < D; d++) {
          if (!observed(d, i)) { pen = false; continue; }
          const x = X(T[d]), y = top + (1 - probs[(d * N + i) * 4 + k] / 255) * plotH;
          pen ? cctx.lineTo(x, y) : cctx.moveTo(x, y); pen = true;
        }
        cctx.stroke();
      }
    }
    cctx.setLineDash([]);
    const y0 = top + plotH + 8, rows = ["B", "C", "E", "Viterbi", "truth"];
    rows.forEach((r, j) => { cctx.fillStyle = "#555"; cctx.fillText(r, 8, y0 + j * rowH + 15); });
    const SENSOR_COLOURS = ["#1f77b4", "#2ca02c", "#ff7f0e"];
    for (let j = A.obs_offsets[i]; j < A.obs_offsets[i + 1]; j++) {
      const t = META.obs_t0 + A.obs_t[j] * META.obs_dt, s = A.obs_code[j] & 3, used = (A.obs_code[j] >> 2) & 1;
      const h = Math.max(2, (A.obs_score[j] / 255) * (rowH - 4)), x = X(t), yb = y0 + s * rowH + rowH - 2;
      if (used) { cctx.fillStyle = SENSOR_COLOURS[s]; cctx.fillRect(x - 1, yb - h, 2, h); }
      else { cctx.strokeStyle = "#999"; cctx.strokeRect(x - 1.5, yb - h, 3, h); }
    }
    const bar = (row, t0, t1, colour) => {
      if (!(t1 > t0)) return;
      cctx.fillStyle = colour; cctx.fillRect(X(t0), y0 + row * rowH + 4, Math.max(X(t1) - X(t0), 1), rowH - 8);
    };
    if (A.episode_offsets) for (let e = A.episode_offsets[i]; e < A.episode_offsets[i + 1]; e++) {
      const lay = Number.isNaN(A.episodes[3 * e]) ? tStart : A.episodes[3 * e];
      const cap = Number.isNaN(A.episodes[3 * e + 1]) ? Infinity : A.episodes[3 * e + 1];
      const end = Number.isNaN(A.episodes[3 * e + 2]) ? tEnd : A.episodes[3 * e + 2];
      bar(3, lay, Math.min(lay + EGG_DAYS, cap, end), META.colors[1]);
      bar(3, lay + EGG_DAYS, Math.min(cap, end), META.colors[2]);
      bar(3, cap, end, META.colors[3]);
    }
    if (A.laying_offsets) for (let e = A.laying_offsets[i]; e < A.laying_offsets[i + 1]; e++) {
      const [lay, larva, cap, end] = A.layings.subarray(4 * e, 4 * e + 4);
      const stop = Math.min(end, tEnd);
      bar(4, lay, Math.min(larva, stop), META.colors[1]);
      bar(4, larva, Math.min(cap, stop), META.colors[2]);
      bar(4, cap, stop, META.colors[3]);
    }
    if (D) { cctx.strokeStyle = "#000"; cctx.beginPath(); cctx.moveTo(X(T[state.day]), top); cctx.lineTo(X(T[state.day]), H - 18); cctx.stroke(); }
    cctx.fillStyle = "#555";
    for (let t = Math.ceil(tStart / 5) * 5; t <= tEnd; t += 5) cctx.fillText(String(t), X(t) - 6, H - 4);
  }
  function openCell(i) {
    if (i < 0 || i >= N) return false;
    state.cell = i;
    if (A.side[i] !== state.side) { state.side = A.side[i]; $("side").value = String(state.side); buildRaster(state.side); }
    const n = A.obs_offsets[i + 1] - A.obs_offsets[i], count = [0, 0, 0];
    let gated = 0;
    for (let j = A.obs_offsets[i]; j < A.obs_offsets[i + 1]; j++) { count[A.obs_code[j] & 3]++; gated += 1 - ((A.obs_code[j] >> 2) & 1); }
    const episodes = A.episode_offsets ? A.episode_offsets[i + 1] - A.episode_offsets[i] : null;
    const layings = A.laying_offsets ? A.laying_offsets[i + 1] - A.laying_offsets[i] : null;
    $("cell-info").textContent = `cell ${idOf(i)} (side ${A.side[i]}, x ${A.xy[2 * i].toFixed(1)} mm, y ${A.xy[2 * i + 1].toFixed(1)} mm): ` +
      `${n} observations (B ${count[0]}, C ${count[1]}, E ${count[2]}; ${gated} not integrated)` +
      (episodes === null ? "" : `; Viterbi: ${episodes} brood episodes`) + (layings === null ? "" : `; truth: ${layings} layings`);
    $("cell-panel").hidden = false;
    drawCell(i); drawMap();
    return true;
  }
  $("cell-key").textContent = "lines: class probabilities at each day boundary (solid filtered" + (A.smoothed ? ", dashed smoothed" : "") +
    "); B, C, E: one mark per observation, height = score, grey outline = not integrated (gated out); " +
    `Viterbi: the most likely path's brood episodes (egg ${EGG_DAYS} d, then larva to capping, capped to the end); truth: the simulator's stages.`;

  // ---- controls ----
  const slider = $("day"), label = $("day-label");
  function draw() {
    const t0 = performance.now();
    drawMap(); drawTotals();
    if (state.cell >= 0) drawCell(state.cell);
    slider.value = String(state.day);
    label.textContent = D ? `day boundary ${state.day + 1} / ${D}: t = ${T[state.day].toFixed(2)} d` : "no day boundaries";
    view.draws++; view.lastDrawMs = performance.now() - t0;
  }
  function setDay(d) { state.day = Math.max(0, Math.min(D - 1, Math.round(d))); draw(); return state.day; }
  slider.max = String(Math.max(D - 1, 0));
  slider.addEventListener("input", () => setDay(Number(slider.value)));
  $("prev").onclick = () => setDay(state.day - 1);
  $("next").onclick = () => setDay(state.day + 1);
  function togglePlay() {
    if (state.playing) { clearInterval(state.playing); state.playing = null; $("play").textContent = "play"; return; }
    if (state.day >= D - 1) setDay(0);
    $("play").textContent = "pause";
    state.playing = setInterval(() => { if (state.day >= D - 1) togglePlay(); else setDay(state.day + 1); }, 350);
  }
  $("play").onclick = togglePlay;
  document.addEventListener("keydown", (e) => {
    if (e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement) return;  // they handle their own keys
    if (e.key === "ArrowLeft") { setDay(state.day - 1); e.preventDefault(); }
    else if (e.key === "ArrowRight") { setDay(state.day + 1); e.preventDefault(); }
    else if (e.key === " ") { togglePlay(); e.preventDefault(); }
  });
  const pass = $("pass");
  if (A.smoothed) { pass.add(new Option("smoothed", "smoothed")); pass.value = state.pass; } else pass.disabled = true;
  pass.onchange = () => { state.pass = pass.value; draw(); };
  const colour = $("colour");
  colour.add(new Option("most likely class", "class"));
  META.classes.forEach((c, k) => colour.add(new Option(`P(${c})`, String(k))));
  colour.onchange = () => { state.colour = colour.value; drawLegend(); draw(); };
  const side = $("side");
  META.sides.forEach((s) => side.add(new Option(String(s), String(s))));
  $("side-box").hidden = META.sides.length < 2;
  side.onchange = () => { state.side = Number(side.value); buildRaster(state.side); draw(); };
  const find = () => {
    const i = toLocal(Number($("find").value));
    if (!Number.isInteger(Number($("find").value)) || i < 0) { status.textContent = `no cell ${$("find").value} in this view`; return; }
    status.textContent = ""; openCell(i);
  };
  $("find-go").onclick = find;
  $("find").addEventListener("keydown", (e) => { if (e.key === "Enter") find(); });

  const cellAt = (x, y) => {
    const px = Math.floor(x), py = Math.floor(y);
    return px >= 0 && py >= 0 && px < raster.W && py < raster.H ? raster.cellOf[py * raster.W + px] : -1;
  };
  const tip = $("tooltip");
  map.addEventListener("mousemove", (e) => {
    const r = map.getBoundingClientRect(), i = cellAt((e.clientX - r.left) * map.width / r.width, (e.clientY - r.top) * map.height / r.height);
    if (i < 0) { tip.hidden = true; return; }
    let text = `cell ${idOf(i)}`;
    if (D && observed(state.day, i)) {
      const o = (state.day * N + i) * 4, probs = passes[state.pass].probs;
      text += META.classes.map((c, k) => `\n${c}: ${(probs[o + k] / 255).toFixed(2)}`).join("");
    } else text += "\nnot yet observed";
    tip.textContent = text; tip.hidden = false;
    tip.style.left = `${e.clientX - r.left + 14}px`; tip.style.top = `${e.clientY - r.top + 10}px`;
  });
  map.addEventListener("mouseleave", () => { tip.hidden = true; });
  map.addEventListener("click", (e) => {
    const r = map.getBoundingClientRect(), i = cellAt((e.clientX - r.left) * map.width / r.width, (e.clientY - r.top) * map.height / r.height);
    if (i >= 0) openCell(i);
  });

  function drawLegend() {
    const box = $("legend");
    box.textContent = "";
    if (state.colour === "class") {
      META.classes.forEach((c, k) => { box.insertAdjacentHTML("beforeend", `<div><span class="swatch" style="background:${META.colors[k]}"></span>${c}</div>`); });
    } else {
      box.insertAdjacentHTML("beforeend", `<div>P(${META.classes[Number(state.colour)]})</div>`);
      const c = document.createElement("canvas"); c.width = 140; c.height = 12;
      const g = c.getContext("2d"); RAMP_CSS.forEach((css, q) => { g.fillStyle = css; g.fillRect((q * 140) / 256, 0, 1, 12); });
      box.appendChild(c); box.insertAdjacentHTML("beforeend", "<div>0 &nbsp; &nbsp; &nbsp; &nbsp; &nbsp; &nbsp; &nbsp; &nbsp; &nbsp; 1</div>");
    }
    box.insertAdjacentHTML("beforeend", `<div><span class="swatch" style="background:#c8c8c8"></span>not yet observed</div>`);
  }

  $("summary").textContent = `${META.cells} cells` + (META.cells < META.cells_in_season ? ` of ${META.cells_in_season} (region)` : "") +
    `, ${D} day boundaries, ${A.obs_t.length} observations, filter ${META.filter}` + (A.truth_counts ? ", with truth" : "");
  buildRaster(state.side);
  drawLegend();
  status.textContent = "";
  Object.assign(view, { setDay, openCell, cellAt, N, D,
                        centre: (i) => [centres[2 * i], centres[2 * i + 1]],
                        localIndex: toLocal, ready: true });
  draw();
})().catch((e) => { window.beefilterView && window.beefilterView.errors.push(String(e)); console.error(e); });
