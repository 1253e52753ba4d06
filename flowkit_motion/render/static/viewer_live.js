/* flowkit motion viewer, live mode: the sample request form and the batch downloads.
 *
 * flowkitLive.live(api, page, setPlaying) asks the server for its run (GET api/info),
 * builds the form (action, style, count, sampler and its options, guidance, seed, and
 * the long-take controls of viewer_long.js), generates on demand (POST api/sample) into
 * the page's grid and downloads the last batch again as .npz or a zip of BVH files.
 */
var flowkitLive = (function () {
  "use strict";

  var el = flowkitPanel.el;

  function fromNested(list) {
    // (frames, joints, 3) nested arrays from the JSON API -> flat Float32Array
    var T = list.length, J = list[0].length, out = new Float32Array(T * J * 3), k = 0;
    for (var t = 0; t < T; t++) for (var j = 0; j < J; j++) {
      out[k++] = list[t][j][0]; out[k++] = list[t][j][1]; out[k++] = list[t][j][2];
    }
    return out;
  }

  function live(api, page, setPlaying) {
    var panel = document.getElementById("controls");
    panel.style.display = "flex";
    var status = document.getElementById("status");
    var lastBody = null, info = null, longTake = null;

    function field(label, input) {
      var l = el("label", null, label + " ");
      l.appendChild(input);
      panel.insertBefore(l, document.getElementById("generate"));
      return l;
    }
    function select(id, options) {
      var s = el("select", { id: id });
      options.forEach(function (o) { var op = el("option", { value: o[0] }, o[1]); s.appendChild(op); });
      return s;
    }
    function number(id, value, min, max, step) {
      return el("input", { id: id, type: "number", value: String(value), min: String(min), max: String(max), step: String(step) });
    }

    fetch(api + "/info").then(function (r) { return r.json(); }).then(function (i) {
      info = i;
      page.skel = i.skeleton; page.fps = i.fps;
      var labels = i.conditional ? [["", "every action"]].concat(i.labels.map(function (n) { return [n, n]; })) : [["", "(unconditional)"]];
      var lab = field("Action", select("label", labels));
      if (!i.conditional) lab.querySelector("select").disabled = true;
      if (i.styles && i.styles.length) field("Style", select("style", [["", "any"]].concat(i.styles.map(function (n) { return [n, n]; }))));
      field("Motions", number("n", Math.min(16, i.max_n), 1, i.max_n, 1));
      var samp = select("sampler", i.samplers.map(function (s) { return [s.name, s.name]; }));
      samp.value = i.default_sampler.name;
      field("Sampler", samp);
      var stepsL = field("Steps", number("steps", i.default_sampler.steps || 10, 1, i.max_steps, 1));
      var etaL = field("DivSDE \u03b7", number("eta", i.default_sampler.eta !== undefined ? i.default_sampler.eta : 0.1, 0, 10, 0.05));
      if (i.supports_guidance) field("Guidance", number("guidance", i.default_guidance === null ? 1 : i.default_guidance, 0, i.max_guidance, 0.5));
      field("Seed", number("seed", 0, 0, 2147483647, 1));
      longTake = flowkitLong.controls(panel, null, i, el);
      function syncOptions() {
        var s = i.samplers.filter(function (x) { return x.name === samp.value; })[0];
        stepsL.style.display = s && s.options.steps ? "" : "none";
        etaL.style.display = s && s.options.eta ? "" : "none";
        if (s && s.name === i.default_sampler.name) {
          if (i.default_sampler.steps) document.getElementById("steps").value = i.default_sampler.steps;
        } else if (s && s.options.steps) document.getElementById("steps").value = s.options.steps["default"];
        if (s && s.options.eta) document.getElementById("eta").value = s.name === i.default_sampler.name && i.default_sampler.eta !== undefined ? i.default_sampler.eta : s.options.eta["default"];
      }
      samp.addEventListener("change", syncOptions);
      syncOptions();
      generate();
    }).catch(function (e) { status.textContent = "cannot reach the server: " + e; status.className = "error"; });

    function body() {
      var b = { n: Number(document.getElementById("n").value), seed: Number(document.getElementById("seed").value),
                sampler: document.getElementById("sampler").value };
      var lab = document.getElementById("label").value;
      if (lab) b.label = lab;
      var st = document.getElementById("style");
      if (st && st.value) b.style = st.value;
      var s = info.samplers.filter(function (x) { return x.name === b.sampler; })[0];
      if (s.options.steps) b.steps = Number(document.getElementById("steps").value);
      if (s.options.eta) b.eta = Number(document.getElementById("eta").value);
      var g = document.getElementById("guidance");
      if (g) b.guidance = Number(g.value);
      return longTake ? longTake.apply(b) : b;
    }

    function generate() {
      var b = body(), t0 = performance.now();
      var button = document.getElementById("generate");
      button.disabled = true;
      status.className = "";
      status.textContent = "generating " + b.n + " motion(s)\u2026";
      fetch(api + "/sample", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(b) })
        .then(function (r) { return r.json().then(function (j) { return [r.ok, j]; }); })
        .then(function (res) {
          button.disabled = false;
          if (!res[0]) { status.textContent = res[1].error; status.className = "error"; return; }
          var j = res[1];
          lastBody = b;
          var motions = j.positions.map(function (p, k) {
            return { frames: p.length, pos: fromNested(p), caption: { index: k, label: b.sequence || j.labels[k], style: j.styles ? j.styles[k] : "", sampler: j.sampler },
                     stats: j.stats ? j.stats[k] : null };
          });
          flowkitPanel.buildGrid([{ name: "", motions: motions, stats: j.group_stats || null }], page);
          setPlaying(true);
          var T = j.positions.length ? j.positions[0].length : 0;
          status.textContent = j.positions.length + " motions in " + ((performance.now() - t0) / 1000).toFixed(2) +
            " s (sampling " + j.elapsed_s.toFixed(2) + " s, " + j.nfe + (j.nfe === 1 ? " network evaluation)" : " network evaluations)") +
            ", " + (T / j.fps).toFixed(1) + " s each";
          document.getElementById("dl-npz").disabled = false;
          document.getElementById("dl-bvh").disabled = false;
        })
        .catch(function (e) { button.disabled = false; status.textContent = String(e); status.className = "error"; });
    }

    function download(kind, name) {
      if (!lastBody) return;
      fetch(api + "/sample." + kind, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(lastBody) })
        .then(function (r) {
          if (!r.ok) return r.json().then(function (j) { throw new Error(j.error); });
          return r.blob();
        })
        .then(function (blob) {
          var a = el("a", { href: URL.createObjectURL(blob), download: name });
          document.body.appendChild(a); a.click(); a.remove();
        })
        .catch(function (e) { status.textContent = String(e.message || e); status.className = "error"; });
    }
    document.getElementById("generate").addEventListener("click", generate);
    document.getElementById("dl-npz").addEventListener("click", function () { download("npz", "motions.npz"); });
    document.getElementById("dl-bvh").addEventListener("click", function () { download("bvh.zip", "motions-bvh.zip"); });
    panel.addEventListener("keydown", function (e) { if (e.key === "Enter") generate(); });
  }

  return { live: live };
})();
