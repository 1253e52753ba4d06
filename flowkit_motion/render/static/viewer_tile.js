/* flowkit motion viewer: one tile's stick figure on a 2D canvas and its orbit camera.
 *
 * new flowkitTile.Tile(motion, caption, group, page) holds one motion ({frames, pos: flat
 * Float32Array of frames x joints x 3}); page is the viewer's shared state {skel, view,
 * state, tiles} (view: the linked camera; state: follow, link, loop). tile.draw(frame)
 * paints the floor grid, the root's path, the shadow and the bones back to front;
 * flowkitTile.bindMouse(tile) lets the pointer orbit, pan and zoom its camera.
 */
var flowkitTile = (function () {
  "use strict";

  var COLORS = { L: "#1f6fd1", R: "#d1343a", C: "#3a3f47" };
  var SHADOW = "rgba(40, 44, 52, 0.16)";

  function Tile(motion, caption, group, page) {
    var skel = page.skel, view = page.view;
    this.page = page;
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
    var skel = this.page.skel, state = this.page.state;
    if (!state.follow) { this.baseDist = this.fullDist; return this.center; }
    this.baseDist = this.bodyDist;
    var o = (t * skel.joints.length + this.root) * 3;
    return [this.pos[o], this.floor + this.lift, this.pos[o + 2]];
  };

  Tile.prototype.cam = function () { return this.page.state.link ? this.page.view : this.view; };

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
    return this.page.state.loop ? frame % this.T : Math.min(frame, this.T - 1);
  };

  Tile.prototype.draw = function (frame) {
    var cv = this.canvas, ctx = this.ctx, W = cv.width, H = cv.height, self = this;
    var skel = this.page.skel, state = this.page.state;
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
    if (tile.page.state.link) tile.page.tiles.forEach(function (t) { t.dirty = true; });
    else tile.dirty = true;
  }

  return { Tile: Tile, bindMouse: bindMouse };
})();
