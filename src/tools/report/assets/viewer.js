// thermoflow report: the WebGL2 viewer of the thermo-colour cloud. No library: points from
// the engine's quantised chunks go to the GPU as they are (u16 positions and temperatures,
// u8 colours and flags); the shaders decode them with the room's box and the campaign's
// temperature range. Rooms are drawn side by side, each in its own frame.
(() => {
"use strict";

const PALETTES = {
  inferno: [[0, 0, 4], [87, 16, 110], [188, 55, 84], [249, 142, 9], [252, 255, 164]],
  iron: [[0, 0, 0], [32, 0, 140], [145, 0, 160], [226, 70, 20], [255, 190, 0], [255, 255, 255]],
  rainbow: [[0, 0, 150], [0, 150, 255], [0, 200, 90], [255, 220, 0], [215, 0, 0]],
  grey: [[0, 0, 0], [255, 255, 255]],
};

/** 256 RGBA entries interpolated between a palette's stops. */
function paletteTable(name) {
  const stops = PALETTES[name] || PALETTES.inferno;
  const out = new Uint8Array(256 * 4);
  for (let i = 0; i < 256; i++) {
    const u = (i / 255) * (stops.length - 1);
    const k = Math.min(Math.floor(u), stops.length - 2);
    const f = u - k;
    for (let c = 0; c < 3; c++) out[4 * i + c] = Math.round(stops[k][c] + f * (stops[k + 1][c] - stops[k][c]));
    out[4 * i + 3] = 255;
  }
  return out;
}

// Colours are computed on the CPU when the colour mode, palette or range changes
// (Viewer.recolour): with the palette lookup and branches in the vertex shader, Chromium's
// software renderer drew 15-30 % fewer frames.
const POINT_VS = `#version 300 es
layout(location = 0) in vec3 qpos;
layout(location = 1) in vec3 col;
uniform mat4 u_mvp;
uniform float u_size;
uniform float u_cut;
out vec3 v_col;
void main() {
  // Above the section cut (a share of the room's height): outside the clip volume.
  gl_Position = qpos.z > u_cut ? vec4(2.0, 2.0, 2.0, 1.0) : u_mvp * vec4(qpos, 1.0);
  gl_PointSize = u_size;
  v_col = col;
}`;
const POINT_FS = `#version 300 es
precision mediump float;
in vec3 v_col;
out vec4 o;
void main() { o = vec4(v_col, 1.0); }`;
const LINE_VS = `#version 300 es
layout(location = 0) in vec3 p;
layout(location = 1) in vec3 c;
uniform mat4 u_mvp;
out vec3 v_col;
void main() { gl_Position = u_mvp * vec4(p, 1.0); v_col = c; }`;

function compile(gl, vs, fs) {
  const prog = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("shader: " + gl.getShaderInfoLog(s));
    gl.attachShader(prog, s);
  }
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error("program: " + gl.getProgramInfoLog(prog));
  const uniforms = {};
  const n = gl.getProgramParameter(prog, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < n; i++) {
    const name = gl.getActiveUniform(prog, i).name;
    uniforms[name] = gl.getUniformLocation(prog, name);
  }
  return { prog, uniforms };
}

// Column-major 4×4 matrices.
function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
  return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
}
function lookAt(eye, at, up) {
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const z = norm(sub(eye, at)), x = norm(cross(up, z)), y = cross(z, x);
  return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, eye), -dot(y, eye), -dot(z, eye), 1];
}
function multiply(a, b) {
  const o = new Array(16).fill(0);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) o[c * 4 + r] += a[k * 4 + r] * b[c * 4 + k];
  return o;
}

function decodeBase64(b64) {
  if (typeof Uint8Array.fromBase64 === "function") return Uint8Array.fromBase64(b64);
  const s = atob(b64);
  const out = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}

/** A room's chunk as typed views (docs/report.md, "The cloud files"). */
function parseChunk(bytes, n) {
  const b = bytes.buffer, o = bytes.byteOffset;
  return {
    n,
    point: new Uint32Array(b, o, n),
    pos: new Uint16Array(b, o + 4 * n, 3 * n),
    temp: new Uint16Array(b, o + 10 * n, n),
    scan: new Uint16Array(b, o + 12 * n, n),
    emis: new Uint16Array(b, o + 14 * n, n),
    range: new Uint16Array(b, o + 16 * n, n),
    rgb: new Uint8Array(b, o + 18 * n, 3 * n),
    flags: new Uint8Array(b, o + 21 * n, n),
  };
}

class Viewer {
  constructor(canvas, meta) {
    this.canvas = canvas;
    this.meta = meta;
    const gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true });
    if (!gl) throw new Error("this browser has no WebGL2: the 3D viewer cannot draw");
    this.gl = gl;
    this.points = compile(gl, POINT_VS, POINT_FS);
    this.lines = compile(gl, LINE_VS, POINT_FS);
    this.rooms = meta.rooms.map((r) => ({ meta: r, chunk: null, vao: null, visible: true, lines: null, lineCount: 0 }));
    this.mode = 0;
    this.prange = meta.cloud.palette_range_c.slice();
    this.drawPoints = meta.cloud.draw_points;
    this.restPoints = meta.cloud.points_in_report;
    this.moving = false;
    this.pointSize = 2;
    // Points above this share of each room's height are not drawn (1: nothing cut).
    this.cut = 1;
    this.setPalette("inferno");
    this.fitView();
    this.mvp = null;
    this.listeners = [];
    this.frames = 0;
  }

  setPalette(name) {
    this.palette = name;
    this.table = paletteTable(name);
  }

  /** Every loaded room's colours for the current mode, palette and range. */
  recolour() {
    for (const r of this.rooms) if (r.chunk) this.recolourRoom(r);
  }

  recolourRoom(room) {
    const c = room.chunk, out = room.colour, n = c.n, pal = this.table, mode = this.mode;
    const [t0, t1] = this.meta.cloud.t_range_c, [p0, p1] = this.prange;
    // The palette index of a quantised temperature, as one multiply-add.
    const k = ((t1 - t0) / 65534 / Math.max(p1 - p0, 1e-6)) * 255, b = ((t0 - (t1 - t0) / 65534 - p0) / Math.max(p1 - p0, 1e-6)) * 255;
    const VIS = [[84, 84, 84], [64, 115, 242], [242, 140, 25], [51, 204, 77]];
    for (let i = 0; i < n; i++) {
      let r = 84, g = 84, bl = 84;
      if (mode === 0) {
        const q = c.temp[i];
        if (q !== 0) {
          const j = 4 * Math.max(0, Math.min(255, Math.round(q * k + b)));
          r = pal[j]; g = pal[j + 1]; bl = pal[j + 2];
        }
      } else if (mode === 1) {
        if (c.flags[i] & 1) { r = c.rgb[3 * i]; g = c.rgb[3 * i + 1]; bl = c.rgb[3 * i + 2]; }
      } else {
        const v = VIS[c.flags[i] & 3];
        r = v[0]; g = v[1]; bl = v[2];
      }
      out[3 * i] = r; out[3 * i + 1] = g; out[3 * i + 2] = bl;
    }
    const gl = this.gl;
    gl.bindBuffer(gl.ARRAY_BUFFER, room.colourBuffer);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, out);
  }

  /** The camera that shows every room from above at an angle. */
  fitView() {
    let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const r of this.meta.rooms) {
      for (let k = 0; k < 3; k++) {
        lo[k] = Math.min(lo[k], r.lo[k] + r.offset[k]);
        hi[k] = Math.max(hi[k], r.lo[k] + r.span[k] + r.offset[k]);
      }
    }
    if (!isFinite(lo[0])) { lo = [0, 0, 0]; hi = [1, 1, 1]; }
    this.target = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
    this.dist = 0.8 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) + 1;
    this.yaw = -Math.PI / 2 + 0.5;
    this.pitch = 0.75;
  }

  /** Uploads a room's chunk. */
  addRoom(index, n, bytes) {
    const gl = this.gl, room = this.rooms[index];
    const c = parseChunk(bytes, n);
    room.chunk = c;
    room.vao = gl.createVertexArray();
    gl.bindVertexArray(room.vao);
    const buffer = (data, loc, size, type, normalized, integer) => {
      const b = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, b);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(loc);
      if (integer) gl.vertexAttribIPointer(loc, size, type, 0, 0);
      else gl.vertexAttribPointer(loc, size, type, normalized, 0, 0);
    };
    buffer(c.pos, 0, 3, gl.UNSIGNED_SHORT, true, false);
    room.colour = new Uint8Array(3 * n);
    room.colourBuffer = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, room.colourBuffer);
    gl.bufferData(gl.ARRAY_BUFFER, room.colour, gl.DYNAMIC_DRAW);
    gl.enableVertexAttribArray(1);
    gl.vertexAttribPointer(1, 3, gl.UNSIGNED_BYTE, true, 0, 0);
    gl.bindVertexArray(null);
    this.recolourRoom(room);
    this.addBoxes(index);
  }

  /** The room's elements as boxes of lines (magenta hot, cyan cold). */
  addBoxes(index) {
    const gl = this.gl, room = this.rooms[index], off = room.meta.offset;
    const v = [];
    for (const e of room.meta.elements) {
      const a = e.min.map((x, k) => x + off[k]), b = e.max.map((x, k) => x + off[k]);
      const col = e.kind === "hot" ? [1, 0.2, 1] : [0.2, 1, 1];
      const c = (i) => [i & 1 ? b[0] : a[0], i & 2 ? b[1] : a[1], i & 4 ? b[2] : a[2]];
      for (const [i, j] of [[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]]) {
        v.push(...c(i), ...col, ...c(j), ...col);
      }
    }
    room.lineCount = v.length / 6;
    if (!room.lineCount) return;
    room.lines = gl.createVertexArray();
    gl.bindVertexArray(room.lines);
    const b = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, b);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(v), gl.STATIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 24, 0);
    gl.enableVertexAttribArray(1);
    gl.vertexAttribPointer(1, 3, gl.FLOAT, false, 24, 12);
    gl.bindVertexArray(null);
  }

  loadedPoints() {
    return this.rooms.reduce((s, r) => s + (r.chunk ? r.chunk.n : 0), 0);
  }

  /** Points of a room drawn now: the same share of every room's chunk (the moving budget
   * while the view changes, every point once it rests). */
  drawnOf(room) {
    if (!room.chunk) return 0;
    const budget = this.moving ? this.drawPoints : this.restPoints;
    const share = Math.min(1, budget / Math.max(1, this.meta.cloud.points_in_report));
    return Math.min(room.chunk.n, Math.ceil(room.chunk.n * share));
  }

  drawnPoints() {
    return this.rooms.reduce((s, r) => s + (r.visible ? this.drawnOf(r) : 0), 0);
  }

  resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr)), h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
  }

  eye() {
    const cp = Math.cos(this.pitch);
    return [this.target[0] + this.dist * cp * Math.cos(this.yaw), this.target[1] + this.dist * cp * Math.sin(this.yaw), this.target[2] + this.dist * Math.sin(this.pitch)];
  }

  draw() {
    const gl = this.gl;
    this.resize();
    gl.viewport(0, 0, this.canvas.width, this.canvas.height);
    gl.clearColor(0.07, 0.08, 0.1, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    const proj = perspective((45 * Math.PI) / 180, this.canvas.width / this.canvas.height, this.dist / 500, this.dist * 20);
    this.mvp = multiply(proj, lookAt(this.eye(), this.target, [0, 0, 1]));
    const P = this.points;
    gl.useProgram(P.prog);
    gl.uniform1f(P.uniforms.u_size, this.pointSize * (window.devicePixelRatio || 1));
    gl.uniform1f(P.uniforms.u_cut, this.cut >= 1 ? 2 : this.cut);
    for (const r of this.rooms) {
      if (!r.visible || !r.chunk) continue;
      // The chunk's unit cube to the world: scale by the room's box, move by its corner.
      const m = r.meta, o = [0, 1, 2].map((k) => m.lo[k] + m.offset[k]);
      const model = [m.span[0], 0, 0, 0, 0, m.span[1], 0, 0, 0, 0, m.span[2], 0, o[0], o[1], o[2], 1];
      gl.uniformMatrix4fv(P.uniforms.u_mvp, false, multiply(this.mvp, model));
      gl.bindVertexArray(r.vao);
      gl.drawArrays(gl.POINTS, 0, this.drawnOf(r));
    }
    const L = this.lines;
    gl.useProgram(L.prog);
    gl.uniformMatrix4fv(L.uniforms.u_mvp, false, this.mvp);
    for (const r of this.rooms) {
      if (!r.visible || !r.lines) continue;
      gl.bindVertexArray(r.lines);
      gl.drawArrays(gl.LINES, 0, r.lineCount);
    }
    gl.bindVertexArray(null);
    this.frames++;
    for (const f of this.listeners) f();
  }

  /** Client pixel of a world point (null behind the camera). */
  toClient(p) {
    const m = this.mvp;
    if (!m) return null;
    const x = m[0] * p[0] + m[4] * p[1] + m[8] * p[2] + m[12];
    const y = m[1] * p[0] + m[5] * p[1] + m[9] * p[2] + m[13];
    const w = m[3] * p[0] + m[7] * p[1] + m[11] * p[2] + m[15];
    if (w <= 0) return null;
    const rect = this.canvas.getBoundingClientRect();
    return { x: rect.left + ((x / w + 1) / 2) * rect.width, y: rect.top + ((1 - y / w) / 2) * rect.height, depth: w };
  }

  /** A room-frame point's world position (rooms side by side). */
  world(roomIndex, p) {
    const off = this.rooms[roomIndex].meta.offset;
    return [p[0] + off[0], p[1] + off[1], p[2] + off[2]];
  }

  /** The decoded point `i` of room `ri`. */
  pointInfo(ri, i) {
    const r = this.rooms[ri], c = r.chunk, m = r.meta, cl = this.meta.cloud;
    const q = c.temp[i];
    const xyz = [0, 1, 2].map((k) => m.lo[k] + (c.pos[3 * i + k] / 65535) * m.span[k]);
    return {
      room: m.name,
      scan: m.scans[c.scan[i]],
      point: c.point[i],
      xyz,
      temperature_c: q === 0 ? null : cl.t_range_c[0] + ((q - 1) / 65534) * (cl.t_range_c[1] - cl.t_range_c[0]),
      emissivity: c.emis[i] / 10000,
      range_m: c.range[i] / 1000,
      rgb_visible: (c.flags[i] & 1) !== 0,
      tir_visible: (c.flags[i] & 2) !== 0,
      rgb: [c.rgb[3 * i], c.rgb[3 * i + 1], c.rgb[3 * i + 2]],
    };
  }

  /** The nearest drawn point within `radius` CSS pixels of a client position (the front one). */
  pick(cx, cy, radius = 6) {
    const m = this.mvp;
    if (!m) return null;
    const rect = this.canvas.getBoundingClientRect();
    let best = null, bestDepth = Infinity;
    const cutQ = this.cut >= 1 ? Infinity : this.cut * 65535;
    for (let ri = 0; ri < this.rooms.length; ri++) {
      const r = this.rooms[ri];
      if (!r.visible || !r.chunk) continue;
      const n = this.drawnOf(r), pos = r.chunk.pos, lo = r.meta.lo, sp = r.meta.span, off = r.meta.offset;
      const sx = sp[0] / 65535, sy = sp[1] / 65535, sz = sp[2] / 65535;
      const ox = lo[0] + off[0], oy = lo[1] + off[1], oz = lo[2] + off[2];
      for (let i = 0; i < n; i++) {
        if (pos[3 * i + 2] > cutQ) continue;
        const px = ox + pos[3 * i] * sx, py = oy + pos[3 * i + 1] * sy, pz = oz + pos[3 * i + 2] * sz;
        const w = m[3] * px + m[7] * py + m[11] * pz + m[15];
        if (w <= 0 || w >= bestDepth) continue;
        const X = rect.left + (((m[0] * px + m[4] * py + m[8] * pz + m[12]) / w + 1) / 2) * rect.width;
        const Y = rect.top + ((1 - (m[1] * px + m[5] * py + m[9] * pz + m[13]) / w) / 2) * rect.height;
        if (Math.abs(X - cx) <= radius && Math.abs(Y - cy) <= radius) {
          best = [ri, i];
          bestDepth = w;
        }
      }
    }
    return best && this.pointInfo(best[0], best[1]);
  }
}

window.ThermoflowViewer = { Viewer, decodeBase64, paletteTable, PALETTES };
})();
