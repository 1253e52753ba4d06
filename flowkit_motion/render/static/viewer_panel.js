/* flowkit motion viewer: the grid of tiles, their captions and plausibility figures.
 *
 * flowkitPanel.buildGrid(groups, page) lays out one section per group ({name, stats,
 * motions: [{frames, pos, caption, stats}]}): its heading and group figures (mean +/- 95%
 * interval), and per motion a tile with caption, BVH link and the motion's figures, named
 * as page.data.stat_titles says. showPlots(plots) fills the training curves; el(tag,
 * attrs, text) is the small element builder every part of the page uses.
 */
var flowkitPanel = (function () {
  "use strict";

  function el(tag, attrs, text) {
    var e = document.createElement(tag);
    if (attrs) Object.keys(attrs).forEach(function (k) {
      if (k === "class") e.className = attrs[k]; else e.setAttribute(k, attrs[k]);
    });
    if (text !== undefined) e.textContent = text;
    return e;
  }

  function captionText(c) {
    var parts = [];
    if (c.label) parts.push(c.label);
    if (c.style) parts.push(c.style);
    if (c.sampler) parts.push(c.sampler);
    return parts.join(" \u00b7 ");
  }

  // plausibility figures: "Jerk 62.8 m/s³" (a motion's), "Jerk 62.8 ± 3.1 m/s³" (a group's mean)
  function statNumber(v) {
    var a = Math.abs(v);
    return v.toFixed(a >= 100 ? 0 : a >= 10 ? 1 : a >= 0.1 ? 2 : 3);
  }

  function statsText(stats, group, page) {
    var titles = page.data.stat_titles || {}, parts = [];
    Object.keys(titles).forEach(function (m) {
      var v = stats[m];
      if (v === undefined || v === null) return;
      var t = titles[m];
      if (group) {
        if (v.mean === null) return;
        parts.push(t[0] + " " + statNumber(v.mean) + " \u00b1 " + statNumber(v.interval) + " " + t[1]);
      } else parts.push(t[0] + " " + statNumber(v) + " " + t[1]);
    });
    return parts.join(" \u00b7 ");
  }

  function safeName(s) { return String(s || "motion").replace(/[^A-Za-z0-9_.-]+/g, "_"); }

  function attachTile(tile, container) {
    var box = el("figure", { "class": "tile" });
    var cv = el("canvas", { width: 480, height: 480 });
    cv.title = "drag: orbit \u00b7 shift/right-drag: pan \u00b7 wheel: zoom \u00b7 double-click: reset";
    box.appendChild(cv);
    var cap = el("figcaption");
    var idx = el("span", { "class": "idx" }, "#" + (tile.caption.index !== undefined ? tile.caption.index : ""));
    cap.appendChild(idx);
    var text = el("span", { "class": "cap" }, captionText(tile.caption));
    text.title = text.textContent;
    cap.appendChild(text);
    var link = el("a", { "class": "bvh", href: "#", title: "download this motion as BVH" }, "BVH");
    var fname = safeName((tile.group ? tile.group + "_" : "") + tile.caption.index + "_" + (tile.caption.label || "motion")) + ".bvh";
    link.setAttribute("download", fname);
    link.addEventListener("click", function () {
      // built on demand so that a page of 100 motions does not hold 100 BVH texts
      var text = flowkitBVH.motionToBVH(tile.pos, tile.T, tile.page.skel, tile.page.fps, fname);
      if (link.href && link.href.indexOf("blob:") === 0) URL.revokeObjectURL(link.href);
      link.href = URL.createObjectURL(new Blob([text], { type: "text/plain" }));
    });
    cap.appendChild(link);
    box.appendChild(cap);
    if (tile.stats) {
      var st = el("div", { "class": "stats" }, statsText(tile.stats, false, tile.page));
      st.title = st.textContent;
      box.appendChild(st);
    }
    container.appendChild(box);
    tile.canvas = cv;
    tile.ctx = cv.getContext("2d");
    tile.box = box;
    flowkitTile.bindMouse(tile);
  }

  function buildGrid(groups, page) {
    var root = document.getElementById("grid");
    root.innerHTML = "";
    var tiles = page.tiles = [];
    var compare = groups.length > 1;
    root.className = compare ? "groups compare" : "groups";
    groups.forEach(function (g) {
      var section = el("section", { "class": "group" });
      if (compare || g.name) section.appendChild(el("h2", null, g.name + " (" + g.motions.length + ")"));
      if (g.stats) section.appendChild(el("p", { "class": "group-stats", title: "mean over the group's motions \u00b1 95% interval" }, statsText(g.stats, true, page)));
      var grid = el("div", { "class": "tiles" });
      section.appendChild(grid);
      g.motions.forEach(function (m, i) {
        var caption = m.caption || { index: i };
        var tile = new flowkitTile.Tile(m, caption, g.name, page);
        attachTile(tile, grid);
        tiles.push(tile);
      });
      root.appendChild(section);
    });
    page.state.maxT = Math.max.apply(null, [1].concat(tiles.map(function (t) { return t.T; })));
    var scrub = document.getElementById("scrub");
    scrub.max = String(page.state.maxT - 1);
    page.state.time = 0;
    document.getElementById("empty").style.display = tiles.length ? "none" : "block";
  }

  function showPlots(plots) {
    var box = document.getElementById("plots");
    if (!plots || !plots.length) { box.style.display = "none"; return; }
    var body = box.querySelector(".plot-list");
    plots.forEach(function (p) {
      var fig = el("figure");
      fig.appendChild(el("img", { src: p.src, alt: p.title }));
      fig.appendChild(el("figcaption", null, p.title));
      body.appendChild(fig);
    });
  }

  return { el: el, buildGrid: buildGrid, showPlots: showPlots };
})();
