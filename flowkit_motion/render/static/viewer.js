/* flowkit motion viewer: animated 3D skeletons on 2D canvases (no libraries, no network).
 *
 * The page carries its data in <script id="flowkit-data" type="application/json">:
 *   {title, fps, skeleton: {name, joints, parents, sides, rest_offsets}, groups: [{name, motions: [
 *     {frames, origin: [x, y, z], step, data: base64 little-endian int16 (frames x joints x 3),
 *      caption: {label, style, sampler, index}, stats: null | {metric: value | null}}],
 *     stats: null | {metric: {mean, interval, n}}}], stat_titles: {metric: [title, unit, direction]},
 *   plots: [{title, src}], live: null | {api: "/api"}}
 * In live mode the page asks the server for motions (GET api/info, POST api/sample).
 *
 * This file decodes the data, runs playback and the toolbar, and starts the page. It comes
 * last of the page's scripts (viewer.py, _template): viewer_long.js (long-take controls),
 * viewer_bvh.js (BVH export), viewer_tile.js (drawing, camera), viewer_panel.js (grid,
 * captions, plausibility figures), viewer_live.js (sample form, downloads).
 */
(function () {
  "use strict";

  var DATA = JSON.parse(document.getElementById("flowkit-data").textContent);

  // ----------------------------------------------------------------- decoding
  function decodeMotion(m, joints) {
    var bin = atob(m.data);
    var n = m.frames * joints * 3;
    if (bin.length !== 2 * n) throw new Error("motion data has " + bin.length + " bytes, expected " + 2 * n);
    var out = new Float32Array(n);
    for (var i = 0; i < n; i++) {
      var v = bin.charCodeAt(2 * i) | (bin.charCodeAt(2 * i + 1) << 8);
      if (v >= 32768) v -= 65536;
      out[i] = m.origin[i % 3] + v * m.step;
    }
    return out;
  }

  // what every part of the page shares; live mode replaces skel and fps with the run's
  var page = {
    data: DATA,
    skel: DATA.skeleton,
    fps: DATA.fps,
    tiles: [],
    view: { yaw: 0.65, pitch: 0.32, zoom: 1, panX: 0, panY: 0 },
    state: { playing: true, speed: 1, loop: true, time: 0, link: true, follow: true, maxT: 1, last: null }
  };
  var state = page.state, view = page.view;

  function currentFrame() { return Math.floor(state.time * page.fps + 1e-6); }

  function tick(now) {
    if (state.last === null) state.last = now;
    var dt = Math.min(0.25, (now - state.last) / 1000);
    state.last = now;
    if (state.playing && page.tiles.length) {
      state.time += dt * state.speed;
      var end = state.maxT / page.fps;
      if (state.time >= end) {
        if (state.loop) state.time = state.time % end;
        else { state.time = (state.maxT - 1) / page.fps; setPlaying(false); }
      }
    }
    var f = currentFrame();
    document.getElementById("scrub").value = String(f);
    document.getElementById("frame").textContent = (f + 1) + " / " + state.maxT;
    var vh = window.innerHeight;
    page.tiles.forEach(function (t) {
      var r = t.canvas.getBoundingClientRect();
      if (r.bottom < 0 || r.top > vh) return;  // off screen: drawn when scrolled to
      if (t.dirty || t.shown !== t.frameAt(f)) t.draw(f);
    });
    requestAnimationFrame(tick);
  }

  function setPlaying(on) {
    state.playing = on;
    var b = document.getElementById("play");
    b.textContent = on ? "\u275a\u275a Pause" : "\u25b6 Play";
    b.setAttribute("aria-pressed", on ? "true" : "false");
  }

  function bindToolbar() {
    document.getElementById("play").addEventListener("click", function () {
      if (!state.playing && !state.loop && currentFrame() >= state.maxT - 1) state.time = 0;
      setPlaying(!state.playing);
    });
    document.getElementById("scrub").addEventListener("input", function (e) {
      setPlaying(false);
      state.time = Number(e.target.value) / page.fps;
    });
    document.getElementById("speed").addEventListener("change", function (e) { state.speed = Number(e.target.value); });
    document.getElementById("loop").addEventListener("change", function (e) {
      state.loop = e.target.checked;
      page.tiles.forEach(function (t) { t.dirty = true; });
    });
    document.getElementById("follow").addEventListener("change", function (e) {
      state.follow = e.target.checked;
      page.tiles.forEach(function (t) { t.dirty = true; });
    });
    document.getElementById("link").addEventListener("change", function (e) {
      state.link = e.target.checked;
      page.tiles.forEach(function (t) { t.dirty = true; });
    });
    document.getElementById("reset").addEventListener("click", function () {
      [view].concat(page.tiles.map(function (t) { return t.view; })).forEach(function (c) {
        c.yaw = 0.65; c.pitch = 0.32; c.zoom = 1; c.panX = 0; c.panY = 0;
      });
      page.tiles.forEach(function (t) { t.dirty = true; });
    });
    document.addEventListener("keydown", function (e) {
      if (e.code === "Space" && e.target === document.body) { e.preventDefault(); document.getElementById("play").click(); }
    });
  }

  // -------------------------------------------------------------- start
  document.title = DATA.title || "flowkit motion viewer";
  document.getElementById("title").textContent = DATA.title || "flowkit motion viewer";
  bindToolbar();
  flowkitPanel.showPlots(DATA.plots);
  var groups = (DATA.groups || []).map(function (g) {
    return { name: g.name, stats: g.stats || null, motions: g.motions.map(function (m) {
      return { frames: m.frames, pos: decodeMotion(m, DATA.skeleton.joints.length), caption: m.caption, stats: m.stats };
    }) };
  });
  flowkitPanel.buildGrid(groups, page);
  if (DATA.live) flowkitLive.live(DATA.live.api, page, setPlaying);
  setPlaying(true);
  requestAnimationFrame(tick);

  // for tests and scripting: the BVH of tile k as the download link writes it
  window.flowkitViewer = {
    tiles: function () { return page.tiles.length; },
    stats: function (k) { var b = page.tiles[k].box; return b.querySelector(".stats") ? b.querySelector(".stats").textContent : null; },
    groupStats: function () { return Array.prototype.map.call(document.querySelectorAll(".group-stats"), function (e) { return e.textContent; }); },
    bvh: function (k) { var t = page.tiles[k]; return flowkitBVH.motionToBVH(t.pos, t.T, page.skel, page.fps); },
    frame: currentFrame,
    frames: function (k) { return page.tiles[k].T; }
  };
})();
