/* flowkit motion viewer, live mode: the long-take controls (docs/long-takes.md).
 *
 * A length slider (seconds of one take; 0: one model window), a timeline of segments
 * (action, seconds, optional style; in order) and a start / end clip (a BVH file of the
 * run's skeleton) to continue or lead into. flowkitLong.controls(...) builds them in the
 * panel and returns apply(body), which adds "seconds", "sequence", "start" and "end" to a
 * POST api/sample body.
 */
var flowkitLong = (function () {
  "use strict";

  function controls(panel, before, info, el) {
    var windowS = info.frames ? info.frames / info.fps : 3;
    var box = el("fieldset", { id: "long", "class": "long" });
    box.appendChild(el("legend", null, "Long take"));
    panel.insertBefore(box, before);

    var lenL = el("label", { title: "length of one take in seconds; 0: one model window" }, "Length ");
    var slider = el("input", { id: "seconds", type: "range", min: "0", max: "60", step: "0.5", value: "0" });
    var lenText = el("span", { id: "seconds-text", "class": "value" });
    lenL.appendChild(slider); lenL.appendChild(lenText);
    box.appendChild(lenL);

    var tl = el("div", { id: "timeline", "class": "timeline", title: "segments in order: action, seconds, style" });
    var add = el("button", { id: "add-segment", type: "button" }, "+ segment");
    var total = el("span", { id: "timeline-total", "class": "value" });
    box.appendChild(el("span", { "class": "timeline-label" }, "Sequence"));
    box.appendChild(tl); box.appendChild(add); box.appendChild(total);

    var clips = { start: null, end: null };
    ["start", "end"].forEach(function (key) {
      var l = el("label", { title: key === "start" ? "the take continues this clip (its last pose is the first frame)"
                                                   : "the take leads into this clip (its first pose is the last frame)" },
                 (key === "start" ? "Start" : "End") + " clip ");
      var input = el("input", { id: key + "-clip", type: "file", accept: ".bvh" });
      var name = el("span", { id: key + "-clip-name", "class": "value" });
      var clear = el("button", { id: key + "-clip-clear", type: "button", title: "remove the clip" }, "\u00d7");
      clear.style.display = "none";
      input.addEventListener("change", function () {
        var f = input.files && input.files[0];
        if (!f) return;
        var reader = new FileReader();
        reader.onload = function () {
          clips[key] = { name: f.name, text: String(reader.result) };
          name.textContent = f.name + " (" + Math.round(f.size / 1024) + " kB)";
          clear.style.display = "";
          sync();
        };
        reader.readAsText(f);
      });
      clear.addEventListener("click", function () {
        clips[key] = null; input.value = ""; name.textContent = ""; clear.style.display = "none"; sync();
      });
      l.appendChild(input); l.appendChild(name); l.appendChild(clear);
      box.appendChild(l);
    });

    function options(select, list) {
      list.forEach(function (o) { select.appendChild(el("option", { value: o[0] }, o[1])); });
      return select;
    }
    function addSegment(action, seconds, style) {
      var row = el("span", { "class": "segment" });
      var act = options(el("select", { "class": "seg-action", "aria-label": "segment action" }),
                        info.labels.map(function (n) { return [n, n]; }));
      if (action) act.value = action;
      var sec = el("input", { "class": "seg-seconds", type: "number", min: "0.5", max: "60", step: "0.5",
                              value: String(seconds || 2), "aria-label": "segment seconds" });
      row.appendChild(act); row.appendChild(sec);
      if (info.styles && info.styles.length) {
        var sty = options(el("select", { "class": "seg-style", "aria-label": "segment style" }),
                          [["", "any style"]].concat(info.styles.map(function (n) { return [n, n]; })));
        if (style) sty.value = style;
        row.appendChild(sty);
      }
      var rm = el("button", { "class": "seg-remove", type: "button", title: "remove this segment" }, "\u00d7");
      rm.addEventListener("click", function () { row.remove(); sync(); });
      row.appendChild(rm);
      sec.addEventListener("input", sync);
      tl.appendChild(row);
      sync();
    }
    function segments() {
      return Array.prototype.map.call(tl.querySelectorAll(".segment"), function (row) {
        var s = row.querySelector(".seg-style");
        return { action: row.querySelector(".seg-action").value, seconds: Number(row.querySelector(".seg-seconds").value),
                 style: s && s.value ? s.value : null };
      });
    }
    function seconds() {
      // the take's length; a clip alone asks for one window's worth
      var v = Number(slider.value);
      return v > 0 ? v : (clips.start || clips.end ? windowS : 0);
    }
    function sync() {
      var segs = segments(), v = seconds();
      var sum = segs.reduce(function (a, s) { return a + s.seconds; }, 0);
      total.textContent = segs.length ? "total " + sum.toFixed(1) + " s" : "";
      slider.disabled = segs.length > 0;
      var lab = document.getElementById("label");
      if (lab && info.conditional) lab.disabled = segs.length > 0;
      lenText.textContent = segs.length ? "(the sequence's)" : v > 0 ? v.toFixed(1) + " s" : "one window (" + windowS.toFixed(1) + " s)";
    }
    slider.addEventListener("input", sync);
    add.addEventListener("click", function () { addSegment(info.labels[tl.children.length % info.labels.length], 2); });
    if (!info.conditional || !info.labels.length) { add.disabled = true; add.title = "this run is unconditional"; }
    sync();

    return {
      apply: function (b) {
        var segs = segments();
        if (segs.length) {
          b.sequence = segs.map(function (s) { return s.action + ":" + s.seconds + (s.style ? ":" + s.style : ""); }).join(",");
          delete b.label; delete b.style;
        } else if (seconds() > 0) b.seconds = seconds();
        if (clips.start) b.start = clips.start.text;
        if (clips.end) b.end = clips.end.text;
        return b;
      },
      addSegment: addSegment
    };
  }

  return { controls: controls };
})();
