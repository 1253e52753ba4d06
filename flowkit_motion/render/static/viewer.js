/* flowkit motion viewer: animated 3D skeletons on 2D canvases (no libraries, no network).
 *
 * The page carries its data in <script id="flowkit-data" type="application/json">:
 *   {title, fps, skeleton: {name, joints, parents, sides, rest_offsets}, groups: [{name, motions: [
 *     {frames, origin: [x, y, z], step, data: base64 little-endian int16 (frames x joints x 3),
 *      caption: {label, style, sampler, index}, stats: null | {metric: value | null}}],
 *     stats: null | {metric: {mean, interval, n}}}], stat_titles: {metric: [title, unit, direction]},
 *   plots: [{title, src}], live: null | {api: "/api"}}
 * In live mode the page asks the server for motions (GET api/info, POST api/sample).
 */
(function () {
  "use strict";

  var DATA = JSON.parse(document.getElementById("flowkit-data").textContent);
  var COLORS = { L: "#1f6fd1", R: "#d1343a", C: "#3a3f47" };
  var SHADOW = "rgba(40, 44, 52, 0.16)";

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

  function fromNested(list) {
    // (frames, joints, 3) nested arrays from the JSON API -> flat Float32Array
    var T = list.length, J = list[0].length, out = new Float32Array(T * J * 3), k = 0;
    for (var t = 0; t < T; t++) for (var j = 0; j < J; j++) {
      out[k++] = list[t][j][0]; out[k++] = list[t][j][1]; out[k++] = list[t][j][2];
    }
    return out;
  }

  // ------------------------------------------------------------- 3x3 algebra
  function matMul(a, b) {
    var r = new Array(9);
    for (var i = 0; i < 3; i++) for (var j = 0; j < 3; j++)
      r[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
    return r;
  }
  function matT(a) { return [a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]]; }
  function matVec(a, v) {
    return [a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
            a[6] * v[0] + a[7] * v[1] + a[8] * v[2]];
  }
  var EYE = [1, 0, 0, 0, 1, 0, 0, 0, 1];
  function norm(v) { return Math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

  function minimalRotation(a, b) {
    // smallest rotation taking direction a onto direction b
    var na = norm(a), nb = norm(b);
    if (na < 1e-12 || nb < 1e-12) return EYE.slice();
    a = [a[0] / na, a[1] / na, a[2] / na]; b = [b[0] / nb, b[1] / nb, b[2] / nb];
    var v = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    var c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    if (c < -1 + 1e-9) {
      // antiparallel: half turn about any axis perpendicular to a
      var p = Math.abs(a[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
      var ax = [a[1] * p[2] - a[2] * p[1], a[2] * p[0] - a[0] * p[2], a[0] * p[1] - a[1] * p[0]];
      var n = norm(ax); ax = [ax[0] / n, ax[1] / n, ax[2] / n];
      return [2 * ax[0] * ax[0] - 1, 2 * ax[0] * ax[1], 2 * ax[0] * ax[2],
              2 * ax[1] * ax[0], 2 * ax[1] * ax[1] - 1, 2 * ax[1] * ax[2],
              2 * ax[2] * ax[0], 2 * ax[2] * ax[1], 2 * ax[2] * ax[2] - 1];
    }
    var k = 1 / (1 + c);
    var vx = [0, -v[2], v[1], v[2], 0, -v[0], -v[1], v[0], 0];
    var vx2 = matMul(vx, vx), r = new Array(9);
    for (var i = 0; i < 9; i++) r[i] = EYE[i] + vx[i] + vx2[i] * k;
    return r;
  }

  function bestRotation(src, dst) {
    // least-squares rotation R with R src_k ~ dst_k (Horn's quaternion method; the 4x4
    // eigenproblem is solved by Jacobi sweeps, exact for the tiny symmetric matrix)
    var S = [0, 0, 0, 0, 0, 0, 0, 0, 0];
    for (var k = 0; k < src.length; k++)
      for (var i = 0; i < 3; i++) for (var j = 0; j < 3; j++) S[3 * i + j] += src[k][i] * dst[k][j];
    var xx = S[0], xy = S[1], xz = S[2], yx = S[3], yy = S[4], yz = S[5], zx = S[6], zy = S[7], zz = S[8];
    var N = [[xx + yy + zz, yz - zy, zx - xz, xy - yx],
             [yz - zy, xx - yy - zz, xy + yx, zx + xz],
             [zx - xz, xy + yx, -xx + yy - zz, yz + zy],
             [xy - yx, zx + xz, yz + zy, -xx - yy + zz]];
    var V = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]];
    for (var sweep = 0; sweep < 50; sweep++) {
      var off = 0;
      for (var p = 0; p < 4; p++) for (var q = p + 1; q < 4; q++) off += N[p][q] * N[p][q];
      if (off < 1e-30) break;
      for (p = 0; p < 4; p++) for (q = p + 1; q < 4; q++) {
        if (Math.abs(N[p][q]) < 1e-300) continue;
        var theta = (N[q][q] - N[p][p]) / (2 * N[p][q]);
        var t = (theta >= 0 ? 1 : -1) / (Math.abs(theta) + Math.sqrt(theta * theta + 1));
        var c = 1 / Math.sqrt(t * t + 1), s = t * c;
        for (var r = 0; r < 4; r++) {  // columns p, q
          var a = N[r][p], b = N[r][q];
          N[r][p] = c * a - s * b; N[r][q] = s * a + c * b;
        }
        for (r = 0; r < 4; r++) {  // rows p, q
          a = N[p][r]; b = N[q][r];
          N[p][r] = c * a - s * b; N[q][r] = s * a + c * b;
        }
        for (r = 0; r < 4; r++) {
          a = V[r][p]; b = V[r][q];
          V[r][p] = c * a - s * b; V[r][q] = s * a + c * b;
        }
      }
    }
    var best = 0;
    for (var e = 1; e < 4; e++) if (N[e][e] > N[best][best]) best = e;
    var w = V[0][best], x = V[1][best], y = V[2][best], z = V[3][best];
    var n = Math.sqrt(w * w + x * x + y * y + z * z);
    w /= n; x /= n; y /= n; z /= n;
    return [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)];
  }

  function eulerZXY(m) {
    // R = Rz(a) Rx(b) Ry(c), degrees (BVH channels "Zrotation Xrotation Yrotation")
    var sb = Math.max(-1, Math.min(1, m[7]));
    var b = Math.asin(sb), a, c;
    if (Math.abs(sb) < 1 - 1e-9) {
      a = Math.atan2(-m[1], m[4]); c = Math.atan2(-m[6], m[8]);
    } else {  // gimbal lock: put the whole turn into the first angle
      a = Math.atan2(m[3], m[0]); c = 0;
    }
    var d = 180 / Math.PI;
    return [a * d, b * d, c * d];
  }

  // ------------------------------------------------------------ BVH export
  function motionToBVH(pos, T, skel, fps, name) {
    // Joint positions -> BVH with rest offsets along the skeleton's rest directions at the
    // clip's mean bone lengths and local rotations that reproduce each bone's direction.
    var J = skel.joints.length, par = skel.parents;
    function P(t, j) { var o = (t * J + j) * 3; return [pos[o], pos[o + 1], pos[o + 2]]; }
    var kids = [];
    for (var j = 0; j < J; j++) kids.push([]);
    for (j = 0; j < J; j++) if (par[j] >= 0) kids[par[j]].push(j);
    var off = [];
    for (j = 0; j < J; j++) {
      if (par[j] < 0) { off.push([0, 0, 0]); continue; }
      var len = 0;
      for (var t = 0; t < T; t++) {
        var a = P(t, j), b = P(t, par[j]);
        len += norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
      }
      len /= T;
      var dir = skel.rest_offsets ? skel.rest_offsets[j] : (function () {
        var a0 = P(0, j), b0 = P(0, par[j]); return [a0[0] - b0[0], a0[1] - b0[1], a0[2] - b0[2]];
      })();
      var nd = norm(dir);
      off.push(nd > 1e-12 ? [dir[0] / nd * len, dir[1] / nd * len, dir[2] / nd * len] : [0, 0, 0]);
    }
    var order = [];
    (function walk(j) { order.push(j); kids[j].forEach(walk); })(0);
    for (j = 1; j < J; j++) if (par[j] < 0) (function walk(k) { order.push(k); kids[k].forEach(walk); })(j);

    var lines = ["HIERARCHY"];
    function emit(j, depth) {
      var ind = new Array(depth + 1).join("\t");
      lines.push(ind + (par[j] < 0 ? "ROOT " : "JOINT ") + skel.joints[j]);
      lines.push(ind + "{");
      var o = off[j];
      lines.push(ind + "\tOFFSET " + [o[0] * 100, o[1] * 100, o[2] * 100].map(f6).join(" "));
      lines.push(ind + "\tCHANNELS " + (par[j] < 0 ? "6 Xposition Yposition Zposition " : "3 ") +
                 "Zrotation Xrotation Yrotation");
      if (kids[j].length) kids[j].forEach(function (c) { emit(c, depth + 1); });
      else {
        lines.push(ind + "\tEnd Site");
        lines.push(ind + "\t{");
        lines.push(ind + "\t\tOFFSET " + [o[0] * 25, o[1] * 25, o[2] * 25].map(f6).join(" "));
        lines.push(ind + "\t}");
      }
      lines.push(ind + "}");
    }
    for (j = 0; j < J; j++) if (par[j] < 0) emit(j, 0);
    lines.push("MOTION", "Frames: " + T, "Frame Time: " + (1 / fps).toFixed(8));
    var rows = [];
    for (t = 0; t < T; t++) {
      var glob = new Array(J), row = [];
      var locals = new Array(J);
      for (var jj = 0; jj < order.length; jj++) {
        j = order[jj];
        var gp = par[j] < 0 ? EYE : glob[par[j]];
        var ks = kids[j].filter(function (c) { return norm(off[c]) > 1e-9; });
        var g;
        if (!ks.length) g = gp;
        else {
          var pj = P(t, j);
          var src = ks.map(function (c) { return off[c]; });
          var dst = ks.map(function (c) { var q = P(t, c); return [q[0] - pj[0], q[1] - pj[1], q[2] - pj[2]]; });
          if (ks.length > 1 && spansPlane(src)) g = bestRotation(src, dst);
          else {
            var ms = mean(src), md = mean(dst);
            g = matMul(minimalRotation(matVec(gp, ms), md), gp);
          }
        }
        glob[j] = g;
        locals[j] = matMul(matT(gp), g);
      }
      for (jj = 0; jj < order.length; jj++) {
        j = order[jj];
        if (par[j] < 0) { var r = P(t, j); row.push(r[0] * 100, r[1] * 100, r[2] * 100); }
        var e = eulerZXY(locals[j]);
        row.push(e[0], e[1], e[2]);
      }
      rows.push(row.map(f6).join(" "));
    }
    return lines.join("\n") + "\n" + rows.join("\n") + "\n";
  }
  function f6(v) { return (Math.abs(v) < 5e-7 ? 0 : v).toFixed(6); }
  function mean(vs) {
    var m = [0, 0, 0];
    vs.forEach(function (v) { m[0] += v[0] / vs.length; m[1] += v[1] / vs.length; m[2] += v[2] / vs.length; });
    return m;
  }
  function spansPlane(vs) {
    for (var i = 0; i < vs.length; i++) for (var k = i + 1; k < vs.length; k++) {
      var a = vs[i], b = vs[k];
      var c = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
      if (norm(c) > 1e-6 * Math.max(1e-12, norm(a) * norm(b))) return true;
    }
    return false;
  }

  // -------------------------------------------------------------- camera
  var view = { yaw: 0.65, pitch: 0.32, zoom: 1, panX: 0, panY: 0 };
  var state = { playing: true, speed: 1, loop: true, time: 0, link: true, follow: true, maxT: 1, last: null };
  var tiles = [];
  var skel = DATA.skeleton, fps = DATA.fps;

  function Tile(motion, caption, group) {
    this.T = motion.frames || motion.T;
    this.pos = motion.pos;
    this.caption = caption || {};
    this.stats = motion.stats || null;
    this.group = group;
    this.view = { yaw: view.yaw, pitch: view.pitch, zoom: 1, panX: 0, panY: 0 };
    var J = skel.joints.length, minX = Infinity, maxX = -Infinity, minY = Infinity, maxY = -Infinity,
        minZ = Infinity, maxZ = -Infinity;
    for (var i = 0; i < this.T * J; i++) {
      var x = this.pos[3 * i], y = this.pos[3 * i + 1], z = this.pos[3 * i + 2];
      if (x < minX) minX = x; if (x > maxX) maxX = x;
      if (y < minY) minY = y; if (y > maxY) maxY = y;
      if (z < minZ) minZ = z; if (z > maxZ) maxZ = z;
    }
    this.floor = minY;
    this.bounds = [minX, maxX, minZ, maxZ];
    this.lift = Math.min(0.9, (maxY - minY) / 2);
    this.center = [(minX + maxX) / 2, minY + this.lift, (minZ + maxZ) / 2];
    this.root = skel.parents.indexOf(-1);
    // the whole path in view, or (following) a body-sized view that moves with the root
    this.fullDist = 1.2 * Math.max(maxX - minX, maxZ - minZ, maxY - minY, 1.2) + 0.9;
    this.bodyDist = 1.2 * Math.max(maxY - minY, 1.2) + 0.9;
    this.dirty = true;
  }

  Tile.prototype.aim = function (t) {
    if (!state.follow) { this.baseDist = this.fullDist; return this.center; }
    this.baseDist = this.bodyDist;
    var o = (t * skel.joints.length + this.root) * 3;
    return [this.pos[o], this.floor + this.lift, this.pos[o + 2]];
  };

  Tile.prototype.cam = function () { return state.link ? view : this.view; };

  Tile.prototype.project = function (p, W, H) {
    var c = this.cam(), a = this.target, x = p[0] - a[0], y = p[1] - a[1], z = p[2] - a[2];
    var cy = Math.cos(c.yaw), sy = Math.sin(c.yaw), cp = Math.cos(c.pitch), sp = Math.sin(c.pitch);
    var x1 = cy * x - sy * z, z1 = sy * x + cy * z;
    var yv = cp * y - sp * z1, depth = this.baseDist * c.zoom - (sp * y + cp * z1);
    var f = 1.25 * H;
    if (depth < 0.1) return [NaN, NaN, depth];  // behind the camera: segments touching it are skipped
    return [W / 2 + c.panX + f * x1 / depth, H / 2 + c.panY - f * yv / depth, depth];
  };

  Tile.prototype.frameAt = function (frame) {
    return state.loop ? frame % this.T : Math.min(frame, this.T - 1);
  };

  Tile.prototype.draw = function (frame) {
    var cv = this.canvas, ctx = this.ctx, W = cv.width, H = cv.height, self = this;
    var J = skel.joints.length, par = skel.parents, t = this.frameAt(frame), pos = this.pos;
    function P(tt, j) { var o = (tt * J + j) * 3; return [pos[o], pos[o + 1], pos[o + 2]]; }
    this.target = this.aim(t);
    ctx.fillStyle = "#fbfbfa";
    ctx.fillRect(0, 0, W, H);
    // floor grid (0.5 m): around the motion's footprint, or around the figure when following
    var b = state.follow ? [this.target[0] - 2.5, this.target[0] + 2.5, this.target[2] - 2.5, this.target[2] + 2.5]
                         : [this.bounds[0] - 0.8, this.bounds[1] + 0.8, this.bounds[2] - 0.8, this.bounds[3] + 0.8];
    var step = 0.5, fy = this.floor;
    var x0 = Math.floor(b[0] / step) * step, x1 = Math.ceil(b[1] / step) * step;
    var z0 = Math.floor(b[2] / step) * step, z1 = Math.ceil(b[3] / step) * step;
    ctx.lineWidth = 1;
    ctx.strokeStyle = "#dcdcd8";
    ctx.beginPath();
    for (var x = x0; x <= x1 + 1e-9; x += step) line(ctx, this.project([x, fy, z0], W, H), this.project([x, fy, z1], W, H));
    for (var z = z0; z <= z1 + 1e-9; z += step) line(ctx, this.project([x0, fy, z], W, H), this.project([x1, fy, z], W, H));
    ctx.stroke();
    // root trajectory on the floor: all of it faint, the part played so far stronger
    var root = this.root, j, k, trail = [];
    for (k = 0; k < this.T; k++) { var r = P(k, root); trail.push(this.project([r[0], fy, r[2]], W, H)); }
    ctx.lineWidth = 1.5;
    ctx.strokeStyle = "rgba(120, 126, 136, 0.35)";
    ctx.beginPath();
    for (k = 1; k < this.T; k++) line(ctx, trail[k - 1], trail[k]);
    ctx.stroke();
    ctx.strokeStyle = "#e08a1e";
    ctx.lineWidth = 2;
    ctx.beginPath();
    for (k = 1; k <= t; k++) line(ctx, trail[k - 1], trail[k]);
    ctx.stroke();
    // shadow of the pose on the floor, then the bones back to front
    var scr = [], flat = [];
    for (j = 0; j < J; j++) {
      var p = P(t, j);
      scr.push(this.project(p, W, H));
      flat.push(this.project([p[0], fy, p[2]], W, H));
    }
    ctx.strokeStyle = SHADOW;
    ctx.lineWidth = 4;
    ctx.lineCap = "round";
    ctx.beginPath();
    for (j = 0; j < J; j++) if (par[j] >= 0) line(ctx, flat[par[j]], flat[j]);
    ctx.stroke();
    var bones = [];
    for (j = 0; j < J; j++) if (par[j] >= 0) bones.push([j, (scr[j][2] + scr[par[j]][2]) / 2]);
    bones.sort(function (u, v) { return v[1] - u[1]; });
    // sizes in metres, projected: limbs 4 cm thick, joints 2.4 cm, the head 7.5 cm
    var f = 1.25 * H;
    bones.forEach(function (bn) {
      var jj = bn[0];
      ctx.strokeStyle = COLORS[skel.sides[jj]] || COLORS.C;
      ctx.lineWidth = Math.max(1.5, f * 0.04 / scr[jj][2]);
      ctx.beginPath();
      line(ctx, scr[par[jj]], scr[jj]);
      ctx.stroke();
    });
    for (j = 0; j < J; j++) {
      ctx.fillStyle = COLORS[skel.sides[j]] || COLORS.C;
      if (scr[j][0] !== scr[j][0]) continue;
      var rad = Math.max(1.5, f * (/head/i.test(skel.joints[j]) ? 0.075 : 0.024) / scr[j][2]);
      ctx.beginPath();
      ctx.arc(scr[j][0], scr[j][1], rad, 0, 2 * Math.PI);
      ctx.fill();
    }
    this.dirty = false;
    this.shown = t;
  };

  function line(ctx, a, b) {
    if (a[0] !== a[0] || b[0] !== b[0]) return;  // NaN: an end behind the camera
    ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
  }

  // ------------------------------------------------------------- page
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

  function statsText(stats, group) {
    var titles = DATA.stat_titles || {}, parts = [];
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
      var text = motionToBVH(tile.pos, tile.T, skel, fps, fname);
      if (link.href && link.href.indexOf("blob:") === 0) URL.revokeObjectURL(link.href);
      link.href = URL.createObjectURL(new Blob([text], { type: "text/plain" }));
    });
    cap.appendChild(link);
    box.appendChild(cap);
    if (tile.stats) {
      var st = el("div", { "class": "stats" }, statsText(tile.stats, false));
      st.title = st.textContent;
      box.appendChild(st);
    }
    container.appendChild(box);
    tile.canvas = cv;
    tile.ctx = cv.getContext("2d");
    tile.box = box;
    bindMouse(tile);
  }

  function bindMouse(tile) {
    var cv = tile.canvas, drag = null;
    cv.addEventListener("contextmenu", function (e) { e.preventDefault(); });
    cv.addEventListener("pointerdown", function (e) {
      drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey };
      cv.setPointerCapture(e.pointerId);
    });
    cv.addEventListener("pointermove", function (e) {
      if (!drag) return;
      var c = tile.cam(), dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      var scale = cv.width / cv.clientWidth;
      if (drag.pan) { c.panX += dx * scale; c.panY += dy * scale; }
      else {
        c.yaw += dx * 0.012;
        c.pitch = Math.max(-1.45, Math.min(1.45, c.pitch + dy * 0.012));
      }
      drag.x = e.clientX; drag.y = e.clientY;
      touched(tile);
    });
    cv.addEventListener("pointerup", function () { drag = null; });
    cv.addEventListener("wheel", function (e) {
      e.preventDefault();
      var c = tile.cam();
      c.zoom = Math.max(0.2, Math.min(6, c.zoom * Math.exp(e.deltaY * 0.0015)));
      touched(tile);
    }, { passive: false });
    cv.addEventListener("dblclick", function () {
      var c = tile.cam();
      c.yaw = 0.65; c.pitch = 0.32; c.zoom = 1; c.panX = 0; c.panY = 0;
      touched(tile);
    });
  }

  function touched(tile) {
    if (state.link) tiles.forEach(function (t) { t.dirty = true; });
    else tile.dirty = true;
  }

  function buildGrid(groups) {
    var root = document.getElementById("grid");
    root.innerHTML = "";
    tiles = [];
    var compare = groups.length > 1;
    root.className = compare ? "groups compare" : "groups";
    groups.forEach(function (g) {
      var section = el("section", { "class": "group" });
      if (compare || g.name) section.appendChild(el("h2", null, g.name + " (" + g.motions.length + ")"));
      if (g.stats) section.appendChild(el("p", { "class": "group-stats", title: "mean over the group's motions \u00b1 95% interval" }, statsText(g.stats, true)));
      var grid = el("div", { "class": "tiles" });
      section.appendChild(grid);
      g.motions.forEach(function (m, i) {
        var caption = m.caption || { index: i };
        var tile = new Tile(m, caption, g.name);
        attachTile(tile, grid);
        tiles.push(tile);
      });
      root.appendChild(section);
    });
    state.maxT = Math.max.apply(null, [1].concat(tiles.map(function (t) { return t.T; })));
    var scrub = document.getElementById("scrub");
    scrub.max = String(state.maxT - 1);
    state.time = 0;
    document.getElementById("empty").style.display = tiles.length ? "none" : "block";
  }

  function currentFrame() { return Math.floor(state.time * fps + 1e-6); }

  function tick(now) {
    if (state.last === null) state.last = now;
    var dt = Math.min(0.25, (now - state.last) / 1000);
    state.last = now;
    if (state.playing && tiles.length) {
      state.time += dt * state.speed;
      var end = state.maxT / fps;
      if (state.time >= end) {
        if (state.loop) state.time = state.time % end;
        else { state.time = (state.maxT - 1) / fps; setPlaying(false); }
      }
    }
    var f = currentFrame();
    document.getElementById("scrub").value = String(f);
    document.getElementById("frame").textContent = (f + 1) + " / " + state.maxT;
    var vh = window.innerHeight;
    tiles.forEach(function (t) {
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
      state.time = Number(e.target.value) / fps;
    });
    document.getElementById("speed").addEventListener("change", function (e) { state.speed = Number(e.target.value); });
    document.getElementById("loop").addEventListener("change", function (e) {
      state.loop = e.target.checked;
      tiles.forEach(function (t) { t.dirty = true; });
    });
    document.getElementById("follow").addEventListener("change", function (e) {
      state.follow = e.target.checked;
      tiles.forEach(function (t) { t.dirty = true; });
    });
    document.getElementById("link").addEventListener("change", function (e) {
      state.link = e.target.checked;
      tiles.forEach(function (t) { t.dirty = true; });
    });
    document.getElementById("reset").addEventListener("click", function () {
      [view].concat(tiles.map(function (t) { return t.view; })).forEach(function (c) {
        c.yaw = 0.65; c.pitch = 0.32; c.zoom = 1; c.panX = 0; c.panY = 0;
      });
      tiles.forEach(function (t) { t.dirty = true; });
    });
    document.addEventListener("keydown", function (e) {
      if (e.code === "Space" && e.target === document.body) { e.preventDefault(); document.getElementById("play").click(); }
    });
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

  // ------------------------------------------------------------- live mode
  function live(api) {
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
      skel = i.skeleton; fps = i.fps;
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
          buildGrid([{ name: "", motions: motions, stats: j.group_stats || null }]);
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

  // -------------------------------------------------------------- start
  document.title = DATA.title || "flowkit motion viewer";
  document.getElementById("title").textContent = DATA.title || "flowkit motion viewer";
  bindToolbar();
  showPlots(DATA.plots);
  var groups = (DATA.groups || []).map(function (g) {
    return { name: g.name, stats: g.stats || null, motions: g.motions.map(function (m) {
      return { frames: m.frames, pos: decodeMotion(m, DATA.skeleton.joints.length), caption: m.caption, stats: m.stats };
    }) };
  });
  buildGrid(groups);
  if (DATA.live) live(DATA.live.api);
  setPlaying(true);
  requestAnimationFrame(tick);

  // for tests and scripting: the BVH of tile k as the download link writes it
  window.flowkitViewer = {
    tiles: function () { return tiles.length; },
    stats: function (k) { return tiles[k].box.querySelector(".stats") ? tiles[k].box.querySelector(".stats").textContent : null; },
    groupStats: function () { return Array.prototype.map.call(document.querySelectorAll(".group-stats"), function (e) { return e.textContent; }); },
    bvh: function (k) { var t = tiles[k]; return motionToBVH(t.pos, t.T, skel, fps); },
    frame: currentFrame,
    frames: function (k) { return tiles[k].T; }
  };
})();
