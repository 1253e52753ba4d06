/* flowkit motion viewer: a motion as BVH text, written in the page (docs/viewer.md, "BVH").
 *
 * flowkitBVH.motionToBVH(pos, T, skel, fps) takes a flat Float32Array of T x joints x 3
 * positions (metres) and the page's skeleton {joints, parents, rest_offsets} and returns the
 * BVH file: rest offsets along the rest directions at the clip's mean bone lengths, local
 * rotations (channels Zrotation Xrotation Yrotation) that reproduce each bone's direction.
 */
var flowkitBVH = (function () {
  "use strict";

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

  return { motionToBVH: motionToBVH };
})();
