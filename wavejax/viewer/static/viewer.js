/* wavejax viewer: plays a trajectory in 3D with a small hand-written WebGL renderer.
 *
 * No libraries and nothing from the network. The sea is the Gerstner surface of SPEC §3.2,
 * evaluated here in JavaScript from the profile's layers (multipliers, layer curves, steepness
 * clamping) at world grid points found by the fixed-point inversion of §3.3. window.wavejax
 * exposes the state and a few functions for tests.
 */
(function () {
  'use strict';

  const G = 9.81;
  const NUM_LAYERS = 8;
  const STEEPNESS_LIMIT = 0.95;
  const W = (window.wavejax = {
    ready: false, errors: [], frame: 0, playing: false, selected: -1, renderCount: 0,
  });
  window.addEventListener('error', (e) => W.errors.push(String(e.message || e)));
  window.addEventListener('unhandledrejection', (e) => W.errors.push(String(e.reason)));

  const $ = (id) => document.getElementById(id);
  const num = (x) => (typeof x === 'string' ? Number(x) : x); // 'Infinity' etc. from JSON

  // ------------------------------------------------------------------ small maths
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function add(a, b) { return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]; }
  function scale(a, s) { return [a[0] * s, a[1] * s, a[2] * s]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross(a, b) {
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  }
  function norm(a) { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
  /* rotate v by the unit quaternion (w, x, y, z) */
  function qrot(qw, qx, qy, qz, v) {
    const tx = 2 * (qy * v[2] - qz * v[1]);
    const ty = 2 * (qz * v[0] - qx * v[2]);
    const tz = 2 * (qx * v[1] - qy * v[0]);
    return [v[0] + qw * tx + (qy * tz - qz * ty),
      v[1] + qw * ty + (qz * tx - qx * tz),
      v[2] + qw * tz + (qx * ty - qy * tx)];
  }
  /* column-major 4x4 matrices, as WebGL wants them */
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2);
    const nf = 1 / (near - far);
    return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
  }
  /* A view matrix looking from eye to target. World axes are Unity's (+X right, +Y up, +Z
   * forward, left-handed); the view flips X so that +X shows to the right on screen. */
  function lookAt(eye, target, up) {
    const f = norm(sub(target, eye));
    const r = norm(cross(up, f)); // screen right in Unity's axes
    const u = cross(f, r);
    return [r[0], u[0], -f[0], 0, r[1], u[1], -f[1], 0, r[2], u[2], -f[2], 0,
      -dot(r, eye), -dot(u, eye), dot(f, eye), 1];
  }
  function mul(a, b) {
    const o = new Array(16);
    for (let c = 0; c < 4; c++) {
      for (let r = 0; r < 4; r++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        o[c * 4 + r] = s;
      }
    }
    return o;
  }
  function project(m, p) {
    const x = m[0] * p[0] + m[4] * p[1] + m[8] * p[2] + m[12];
    const y = m[1] * p[0] + m[5] * p[1] + m[9] * p[2] + m[13];
    const w = m[3] * p[0] + m[7] * p[1] + m[11] * p[2] + m[15];
    return [x / w, y / w, w];
  }

  // ------------------------------------------------------------------ curves (SPEC §2)
  /* Unity AnimationCurve, non-weighted: keys [[time, value, in, out], ...]. */
  function curveEval(keys, x) {
    const k = keys.length;
    if (k === 1) return num(keys[0][1]);
    if (x <= num(keys[0][0])) return num(keys[0][1]);
    if (x >= num(keys[k - 1][0])) return num(keys[k - 1][1]);
    let count = 0;
    for (let j = 0; j < k - 1; j++) if (num(keys[j][0]) <= x) count++;
    const i = Math.min(Math.max(count - 1, 0), k - 2);
    const t0 = num(keys[i][0]), t1 = num(keys[i + 1][0]);
    const v0 = num(keys[i][1]), v1 = num(keys[i + 1][1]);
    const m0 = num(keys[i][3]), m1 = num(keys[i + 1][2]);
    const seg = t1 - t0;
    if (seg <= 0) return v1;
    if (!isFinite(m0) || !isFinite(m1)) return v0; // stepped key
    const u = (x - t0) / seg, u2 = u * u, u3 = u2 * u;
    return (2 * u3 - 3 * u2 + 1) * v0 + (u3 - 2 * u2 + u) * seg * m0 +
      (-2 * u3 + 3 * u2) * v1 + (u3 - u2) * seg * m1;
  }
  W.curveEval = curveEval;

  // ------------------------------------------------------------------ waves (SPEC §3)
  /* The fully effective layers (waves.effective_layers) for an amplitude multiplier. */
  function effectiveLayers(p, ampMul) {
    const L = { k: [], omega: [], amp: [], qa: [], dx: [], dz: [], ox: [], oz: [], radial: [],
      offset: p.position_offset.map(num), vel: p.offset_velocity.map(num), active: [] };
    const q = [];
    let s = 0;
    for (let i = 0; i < NUM_LAYERS; i++) {
      const x = i / (NUM_LAYERS - 1);
      const wl = num(p.wavelength[i]) * p.wavelength_multiplier * curveEval(p.wavelength_curve, x);
      let a = num(p.amplitude[i]) * ampMul * curveEval(p.amplitude_curve, x);
      let qi = num(p.steepness[i]) * p.steepness_multiplier * curveEval(p.steepness_curve, x);
      const on = !!p.enabled[i] && wl > 0;
      const k = on ? 2 * Math.PI / wl : 0;
      L.k.push(k);
      L.omega.push(on ? Math.sqrt(G * k) : 0);
      a = on ? a : 0;
      qi = on ? qi : 0;
      L.amp.push(a);
      q.push(qi);
      s += qi * k * a;
      const dir = num(p.direction[i]);
      L.dx.push(Math.sin(dir));
      L.dz.push(Math.cos(dir));
      L.ox.push(num(p.origin[i][0]));
      L.oz.push(num(p.origin[i][1]));
      L.radial.push(num(p.mode[i]) === 1);
      L.active.push(on && (a !== 0));
    }
    const c = p.steepness_clamping && s > STEEPNESS_LIMIT ? STEEPNESS_LIMIT / s : 1;
    for (let i = 0; i < NUM_LAYERS; i++) L.qa.push(q[i] * c * L.amp[i]);
    L.idx = [];
    for (let i = 0; i < NUM_LAYERS; i++) if (L.active[i]) L.idx.push(i);
    return L;
  }
  W.effectiveLayers = effectiveLayers;

  /* Per-layer phase and direction at the rest point (sx, sz) (profile frame). */
  function layerAt(L, i, sx, sz, t, out) {
    let dx = L.dx[i], dz = L.dz[i], phi, invr = 0;
    if (L.radial[i]) {
      const rx = sx - L.ox[i], rz = sz - L.oz[i];
      const r = Math.hypot(rx, rz);
      if (r > 0) { dx = rx / r; dz = rz / r; invr = 1 / r; } else { dx = 0; dz = 1; }
      phi = L.k[i] * r - L.omega[i] * t;
    } else {
      phi = L.k[i] * (dx * sx + dz * sz) - L.omega[i] * t;
    }
    out[0] = phi; out[1] = dx; out[2] = dz; out[3] = invr;
  }

  /* height(xz, t) of SPEC §3.3: iterate p <- xz - sum(Q A d cos phi(p)) from p = xz, then
   * Y(p); Newton for the exact mode (2 rounds, then Newton steps, as waves.py). */
  const tmp = [0, 0, 0, 0];
  function height(L, x, z, t, iterations, exact, exactIterations) {
    const px = x - (L.offset[0] + L.vel[0] * t);
    const pz = z - (L.offset[1] + L.vel[1] * t);
    const idx = L.idx;
    let sx = px, sz = pz;
    const rounds = exact ? 2 : iterations;
    for (let it = 0; it < rounds; it++) {
      let ex = 0, ez = 0;
      for (let j = 0; j < idx.length; j++) {
        const i = idx[j];
        layerAt(L, i, sx, sz, t, tmp);
        const c = L.qa[i] * Math.cos(tmp[0]);
        ex += c * tmp[1];
        ez += c * tmp[2];
      }
      sx = px - ex;
      sz = pz - ez;
    }
    if (exact) {
      for (let it = 0; it < exactIterations; it++) {
        let ex = 0, ez = 0, jxx = 1, jxz = 0, jzz = 1;
        for (let j = 0; j < idx.length; j++) {
          const i = idx[j];
          layerAt(L, i, sx, sz, t, tmp);
          const sn = Math.sin(tmp[0]), cs = Math.cos(tmp[0]);
          const dx = tmp[1], dz = tmp[2];
          ex += L.qa[i] * cs * dx;
          ez += L.qa[i] * cs * dz;
          let w = -L.qa[i] * L.k[i] * sn;
          if (L.radial[i]) {
            const u = L.qa[i] * cs * tmp[3];
            w -= u;
            jxx += u;
            jzz += u;
          }
          jxx += w * dx * dx;
          jxz += w * dx * dz;
          jzz += w * dz * dz;
        }
        const fx = sx + ex - px, fz = sz + ez - pz;
        let det = jxx * jzz - jxz * jxz;
        if (Math.abs(det) <= 1e-12) det = 1e-12;
        sx -= (jzz * fx - jxz * fz) / det;
        sz -= (jxx * fz - jxz * fx) / det;
      }
    }
    let y = 0;
    for (let j = 0; j < idx.length; j++) {
      const i = idx[j];
      layerAt(L, i, sx, sz, t, tmp);
      y += L.amp[i] * Math.sin(tmp[0]);
    }
    return y;
  }

  // ------------------------------------------------------------------ WebGL
  const VS = `
    attribute vec3 aPos; attribute vec3 aNormal; attribute vec3 aColor;
    uniform mat4 uViewProj;
    varying vec3 vN; varying vec3 vC; varying vec3 vW;
    void main() { vN = aNormal; vC = aColor; vW = aPos; gl_Position = uViewProj * vec4(aPos, 1.0); }`;
  const FS = `
    precision mediump float;
    varying vec3 vN; varying vec3 vC; varying vec3 vW;
    uniform vec3 uLight; uniform vec3 uEye; uniform vec3 uFog; uniform float uFogDist;
    uniform float uAlpha; uniform float uLit;
    void main() {
      vec3 n = normalize(vN);
      float lam = max(dot(n, uLight), 0.0);
      vec3 v = normalize(uEye - vW);
      float spec = pow(max(dot(reflect(-uLight, n), v), 0.0), 40.0) * 0.35 * uLit;
      vec3 c = mix(vC, vC * (0.45 + 0.65 * lam) + spec, uLit);
      float f = clamp(length(uEye - vW) / uFogDist, 0.0, 1.0);
      gl_FragColor = vec4(mix(c, uFog, f * f), uAlpha);
    }`;

  function compile(gl, type, src) {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  }

  class Mesh {
    constructor(gl, mode) { this.gl = gl; this.mode = mode; this.count = 0; this.vbo = gl.createBuffer(); this.ibo = null; }
    /* interleaved [x y z nx ny nz r g b] */
    setVertices(data, usage) {
      const gl = this.gl;
      gl.bindBuffer(gl.ARRAY_BUFFER, this.vbo);
      gl.bufferData(gl.ARRAY_BUFFER, data, usage || gl.DYNAMIC_DRAW);
      this.nverts = data.length / 9;
      if (!this.ibo) this.count = this.nverts;
    }
    setIndices(idx) {
      const gl = this.gl;
      this.ibo = this.ibo || gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.ibo);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, idx, gl.STATIC_DRAW);
      this.count = idx.length;
    }
    draw(prog) {
      const gl = this.gl;
      if (!this.count) return;
      gl.bindBuffer(gl.ARRAY_BUFFER, this.vbo);
      const st = 36;
      gl.vertexAttribPointer(prog.aPos, 3, gl.FLOAT, false, st, 0);
      gl.vertexAttribPointer(prog.aNormal, 3, gl.FLOAT, false, st, 12);
      gl.vertexAttribPointer(prog.aColor, 3, gl.FLOAT, false, st, 24);
      if (this.ibo) {
        gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.ibo);
        gl.drawElements(this.mode, this.count, gl.UNSIGNED_SHORT, 0);
      } else {
        gl.drawArrays(this.mode, 0, this.count);
      }
    }
  }

  // ------------------------------------------------------------------ geometry builders
  const BOX_FACES = [ // corner index = 4 ix + 2 iy + iz, local normal
    [[0, 1, 3, 2], [-1, 0, 0]], [[4, 6, 7, 5], [1, 0, 0]], [[0, 4, 5, 1], [0, -1, 0]],
    [[2, 3, 7, 6], [0, 1, 0]], [[0, 2, 6, 4], [0, 0, -1]], [[1, 5, 7, 3], [0, 0, 1]]];
  function pushBox(out, o, c, h, q, color, bowColor) {
    const corners = [];
    for (let ix = 0; ix < 2; ix++) for (let iy = 0; iy < 2; iy++) for (let iz = 0; iz < 2; iz++) {
      const v = [ix ? h[0] : -h[0], iy ? h[1] : -h[1], iz ? h[2] : -h[2]];
      const r = qrot(q[0], q[1], q[2], q[3], v);
      corners.push([c[0] + r[0], c[1] + r[1], c[2] + r[2]]);
    }
    for (const [f, ln] of BOX_FACES) {
      const n = qrot(q[0], q[1], q[2], q[3], ln);
      const col = (bowColor && ln[2] === 1) ? bowColor : color;
      for (const k of [0, 1, 2, 0, 2, 3]) {
        const p = corners[f[k]];
        out[o++] = p[0]; out[o++] = p[1]; out[o++] = p[2];
        out[o++] = n[0]; out[o++] = n[1]; out[o++] = n[2];
        out[o++] = col[0]; out[o++] = col[1]; out[o++] = col[2];
      }
    }
    return o;
  }
  function sphereTris(list, c, r, color, seg) {
    seg = seg || 14;
    const pt = (i, j) => {
      const th = Math.PI * i / seg, ph = 2 * Math.PI * j / seg;
      const n = [Math.sin(th) * Math.cos(ph), Math.cos(th), Math.sin(th) * Math.sin(ph)];
      return [add(c, scale(n, r)), n];
    };
    for (let i = 0; i < seg; i++) for (let j = 0; j < seg; j++) {
      const a = pt(i, j), b = pt(i + 1, j), d = pt(i, j + 1), e = pt(i + 1, j + 1);
      for (const v of [a, b, e, a, e, d]) list.push(...v[0], ...v[1], ...color);
    }
  }
  function hexColor(h) { return [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16) / 255); }
  function yawQuat(item) {
    if (Array.isArray(item.rotation)) return item.rotation.map(num);
    const y = (num(item.yaw) || 0) * Math.PI / 180;
    return [Math.cos(y / 2), 0, Math.sin(y / 2), 0];
  }

  // ------------------------------------------------------------------ the viewer
  let gl, prog, meta, frames, canvas;
  let surf, boatsMesh, staticMesh, linesMesh, markerMesh;
  let grid = 129;
  let layersCache = { amp: NaN, L: null };
  const cam = { yaw: 0.6, pitch: 0.75, dist: 200, target: [0, 0, 0] };
  let viewProj = null, eye = [0, 0, 0];
  let simTime = 0, lastTs = null, speed = 1;
  let series = null;
  const surfState = { key: '' };

  function status(msg) { $('status').textContent = msg; }

  function frameCount() { return meta.num_steps; }
  function boatPos(f, b) {
    const P = frames.position, o = (f * meta.num_boats + b) * 3;
    return [P[o], P[o + 1], P[o + 2]];
  }
  function boatRot(f, b) {
    const R = frames.rotation, o = (f * meta.num_boats + b) * 4;
    return [R[o], R[o + 1], R[o + 2], R[o + 3]];
  }
  function typeOf(b) { return meta.boats.type[b]; }
  function sizeOf(b) {
    const t = meta.types[typeOf(b)];
    return (t && t.size) ? t.size : meta.default_size;
  }
  function ampAt(f) { return meta.amplitude ? meta.amplitude[f] : meta.profile.amplitude_multiplier; }
  function layersAt(f) {
    const a = ampAt(f);
    if (layersCache.amp !== a) layersCache = { amp: a, L: effectiveLayers(meta.profile, a) };
    return layersCache.L;
  }
  function seaHeight(L, x, z, t) {
    const s = meta.sampling;
    return height(L, x, z, t, s.height_iterations, s.height_mode === 1, s.exact_iterations);
  }

  function init() {
    canvas = $('canvas');
    gl = canvas.getContext('webgl2', { antialias: true, preserveDrawingBuffer: true }) ||
      canvas.getContext('webgl', { antialias: true, preserveDrawingBuffer: true });
    if (!gl) throw new Error('WebGL is not available in this browser');
    W.glVersion = gl.getParameter(gl.VERSION);
    const p = gl.createProgram();
    gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, VS));
    gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, FS));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    prog = { p };
    for (const a of ['aPos', 'aNormal', 'aColor']) { prog[a] = gl.getAttribLocation(p, a); gl.enableVertexAttribArray(prog[a]); }
    for (const u of ['uViewProj', 'uLight', 'uEye', 'uFog', 'uFogDist', 'uAlpha', 'uLit']) prog[u] = gl.getUniformLocation(p, u);
    gl.useProgram(p);
    gl.enable(gl.DEPTH_TEST);
    surf = new Mesh(gl, gl.TRIANGLES);
    boatsMesh = new Mesh(gl, gl.TRIANGLES);
    staticMesh = new Mesh(gl, gl.TRIANGLES);
    linesMesh = new Mesh(gl, gl.LINES);
    markerMesh = new Mesh(gl, gl.LINES);
    const qg = new URLSearchParams(location.search).get('grid');
    if (qg) grid = Math.max(9, Math.min(255, parseInt(qg, 10) || grid));
    const idx = new Uint16Array((grid - 1) * (grid - 1) * 6);
    let k = 0;
    for (let i = 0; i < grid - 1; i++) for (let j = 0; j < grid - 1; j++) {
      const a = i * grid + j, b = a + 1, c = a + grid, d = c + 1;
      idx[k++] = a; idx[k++] = c; idx[k++] = d; idx[k++] = a; idx[k++] = d; idx[k++] = b;
    }
    surf.setIndices(idx);
    surf.data = new Float32Array(grid * grid * 9);
    surf.h = new Float64Array(grid * grid);
  }

  function buildStatic() {
    const tris = [];
    const rock = [0.47, 0.44, 0.40];
    for (const o of meta.obstacles) {
      if (o.shape === 'sphere') sphereTris(tris, o.center.map(num), num(o.radius), rock);
      else if (o.shape === 'box') {
        const out = new Float32Array(36 * 9);
        pushBox(out, 0, o.center.map(num), o.size.map((s) => num(s) / 2), yawQuat(o), rock, null);
        tris.push(...out);
      } else if (o.shape === 'capsule') {
        const a = o.a.map(num), b = o.b.map(num), r = num(o.radius);
        const n = Math.max(2, Math.ceil(Math.hypot(...sub(b, a)) / r) + 1);
        for (let i = 0; i < n; i++) sphereTris(tris, add(a, scale(sub(b, a), i / (n - 1))), r, rock, 10);
      }
    }
    staticMesh.setVertices(new Float32Array(tris), gl.STATIC_DRAW);
    const lines = [];
    const line = (p, q, c) => lines.push(...p, 0, 1, 0, ...c, ...q, 0, 1, 0, ...c);
    const routeColor = [0.95, 0.95, 0.95];
    for (const name of Object.keys(meta.routes)) {
      const r = meta.routes[name];
      const wp = (r.waypoints || []).map((w) => [num(w[0]), 0.4, num(w[1])]);
      for (let i = 0; i + 1 < wp.length; i++) line(wp[i], wp[i + 1], routeColor);
      if (!r.ping_pong && wp.length > 2) line(wp[wp.length - 1], wp[0], routeColor);
      for (const p of wp) line(p, [p[0], 6, p[2]], routeColor);
    }
    const areaColor = [0.55, 0.8, 1.0];
    for (const a of meta.areas) {
      if (a.shape === 'sphere') {
        const c = a.center.map(num), r = num(a.radius);
        for (let i = 0; i < 48; i++) {
          const t0 = 2 * Math.PI * i / 48, t1 = 2 * Math.PI * (i + 1) / 48;
          line([c[0] + r * Math.cos(t0), 0.6, c[2] + r * Math.sin(t0)],
            [c[0] + r * Math.cos(t1), 0.6, c[2] + r * Math.sin(t1)], areaColor);
        }
      } else if (a.shape === 'box') {
        const c = a.center.map(num), h = a.size.map((s) => num(s) / 2), q = yawQuat(a);
        const pts = [[-1, -1], [1, -1], [1, 1], [-1, 1]].map(([sx, sz]) => add(c, qrot(q[0], q[1], q[2], q[3], [sx * h[0], 0.6, sz * h[2]])));
        for (let i = 0; i < 4; i++) line(pts[i], pts[(i + 1) % 4], areaColor);
      } else if (a.shape === 'capsule') {
        line([num(a.a[0]), 0.6, num(a.a[2])], [num(a.b[0]), 0.6, num(a.b[2])], areaColor);
      }
    }
    linesMesh.setVertices(new Float32Array(lines), gl.STATIC_DRAW);
  }

  function updateSurface(f) {
    const t = meta.time[f];
    const L = layersAt(f);
    const ext = Math.min(3000, Math.max(80, cam.dist * 3.2));
    const cell = ext / (grid - 1);
    const cx = Math.round(cam.target[0] / cell) * cell - ext / 2;
    const cz = Math.round(cam.target[2] / cell) * cell - ext / 2;
    const key = [f, cx, cz, cell, layersCache.amp].join(',');
    if (key === surfState.key) return;
    surfState.key = key;
    const h = surf.h, d = surf.data;
    let amax = 0;
    for (const i of L.idx) amax += L.amp[i];
    amax = Math.max(amax, 0.05);
    const minWl = 2.5 * cell; // layers shorter than the grid can show alias: damp them
    const Ld = Object.assign({}, L, { idx: L.idx.filter((i) => 2 * Math.PI / L.k[i] >= minWl) });
    for (let i = 0; i < grid; i++) for (let j = 0; j < grid; j++) {
      h[i * grid + j] = seaHeight(Ld, cx + j * cell, cz + i * cell, t);
    }
    const deep = [0.05, 0.23, 0.36], crest = [0.36, 0.66, 0.80];
    for (let i = 0; i < grid; i++) for (let j = 0; j < grid; j++) {
      const k = i * grid + j;
      const hx = h[i * grid + Math.min(j + 1, grid - 1)] - h[i * grid + Math.max(j - 1, 0)];
      const hz = h[Math.min(i + 1, grid - 1) * grid + j] - h[Math.max(i - 1, 0) * grid + j];
      const n = norm([-hx / (2 * cell), 1, -hz / (2 * cell)]);
      const u = Math.min(1, Math.max(0, 0.5 + 0.5 * h[k] / amax));
      const o = k * 9;
      d[o] = cx + j * cell; d[o + 1] = h[k]; d[o + 2] = cz + i * cell;
      d[o + 3] = n[0]; d[o + 4] = n[1]; d[o + 5] = n[2];
      d[o + 6] = deep[0] + (crest[0] - deep[0]) * u;
      d[o + 7] = deep[1] + (crest[1] - deep[1]) * u;
      d[o + 8] = deep[2] + (crest[2] - deep[2]) * u;
    }
    surf.setVertices(d);
  }

  const stateColors = [];
  function updateBoats(f) {
    const n = meta.num_boats;
    if (!boatsMesh.data || boatsMesh.data.length !== n * 36 * 9) boatsMesh.data = new Float32Array(n * 36 * 9);
    const out = boatsMesh.data;
    let o = 0;
    const st = frames.npc_state;
    for (let b = 0; b < n; b++) {
      const s = st[f * n + b] % 4;
      let col = b === meta.player ? [1.0, 0.43, 0.0] : stateColors[s];
      if (b === W.selected) col = [1.0, 0.92, 0.25];
      const bow = [0.5 * col[0] + 0.48, 0.5 * col[1] + 0.48, 0.5 * col[2] + 0.46];
      const size = sizeOf(b);
      o = pushBox(out, o, boatPos(f, b), [size[0] / 2, size[1] / 2, size[2] / 2], boatRot(f, b), col, bow);
    }
    boatsMesh.setVertices(out);
    const m = [];
    if (W.selected >= 0) {
      const p = boatPos(f, W.selected), y = [1, 0.92, 0.25];
      const top = [p[0], p[1] + 8, p[2]];
      m.push(...p, 0, 1, 0, ...y, ...top, 0, 1, 0, ...y);
      const r = Math.max(3, sizeOf(W.selected)[2]);
      for (let i = 0; i < 32; i++) {
        const a0 = 2 * Math.PI * i / 32, a1 = 2 * Math.PI * (i + 1) / 32;
        m.push(p[0] + r * Math.cos(a0), p[1] + 0.8, p[2] + r * Math.sin(a0), 0, 1, 0, ...y,
          p[0] + r * Math.cos(a1), p[1] + 0.8, p[2] + r * Math.sin(a1), 0, 1, 0, ...y);
      }
    }
    markerMesh.setVertices(new Float32Array(m));
  }

  function resize() {
    const r = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(r.width * dpr)), h = Math.max(1, Math.round(r.height * dpr));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  }

  function render() {
    resize();
    const f = W.frame;
    if (W.follow && W.selected >= 0) {
      const p = boatPos(f, W.selected);
      cam.target = [p[0], p[1], p[2]];
    }
    const cp = Math.cos(cam.pitch);
    eye = [cam.target[0] - cam.dist * cp * Math.sin(cam.yaw), cam.target[1] + cam.dist * Math.sin(cam.pitch),
      cam.target[2] - cam.dist * cp * Math.cos(cam.yaw)];
    const proj = perspective(50 * Math.PI / 180, canvas.width / canvas.height, 0.5, 20000);
    viewProj = mul(proj, lookAt(eye, cam.target, [0, 1, 0]));
    updateSurface(f);
    updateBoats(f);
    gl.viewport(0, 0, canvas.width, canvas.height);
    const fog = [0.72, 0.82, 0.90];
    gl.clearColor(fog[0], fog[1], fog[2], 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.uniformMatrix4fv(prog.uViewProj, false, new Float32Array(viewProj));
    gl.uniform3fv(prog.uLight, norm([0.45, 0.8, 0.4]));
    gl.uniform3fv(prog.uEye, eye);
    gl.uniform3fv(prog.uFog, fog);
    gl.uniform1f(prog.uFogDist, Math.max(400, cam.dist * 5));
    gl.disable(gl.BLEND);
    gl.uniform1f(prog.uAlpha, 1);
    gl.uniform1f(prog.uLit, 1);
    staticMesh.draw(prog);
    boatsMesh.draw(prog);
    gl.uniform1f(prog.uLit, 0);
    linesMesh.draw(prog);
    markerMesh.draw(prog);
    // the sea last, a little transparent, so hulls below the surface still show
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    gl.uniform1f(prog.uLit, 1);
    gl.uniform1f(prog.uAlpha, 0.82);
    surf.draw(prog);
    W.renderCount++;
  }

  // ------------------------------------------------------------------ UI
  function euler(q) {
    const f = qrot(q[0], q[1], q[2], q[3], [0, 0, 1]);
    const r = qrot(q[0], q[1], q[2], q[3], [1, 0, 0]);
    const u = qrot(q[0], q[1], q[2], q[3], [0, 1, 0]);
    const d = 180 / Math.PI;
    return { pitch: Math.atan2(f[1], Math.hypot(f[0], f[2])) * d, roll: Math.atan2(-r[1], u[1]) * d,
      yaw: Math.atan2(f[0], f[2]) * d };
  }
  const fmt = (x, n) => (x === undefined || x === null || Number.isNaN(x) ? '–' : Number(x).toFixed(n === undefined ? 2 : n));

  function updateInfo() {
    const f = W.frame;
    $('time').textContent = `t = ${fmt(meta.time[f])} s  (${f + 1}/${frameCount()})`;
    const b = W.selected;
    if (b < 0) { $('info').textContent = 'click a boat, or type its number'; $('stats').textContent = ''; drawSpark(); return; }
    const p = boatPos(f, b), e = euler(boatRot(f, b));
    const s = frames.npc_state[f * meta.num_boats + b];
    const lod = frames.lod_tier[f * meta.num_boats + b];
    const ser = series && series.boat === b ? series.series : null;
    const v = (k, n) => (ser && ser[k] ? fmt(num(ser[k][f]), n) : '…');
    const rows = [
      ['boat', `${b}${b === meta.player ? ' (player)' : ''}`], ['type', typeOf(b)],
      ['driver', meta.boats.driver[b]], ['state', meta.npc_state_names[s % 4] || String(s)],
      ['LOD tier', ['full_physics', 'triangle_sample', 'single_point'][lod] || String(lod)],
      ['position', `${fmt(p[0], 1)}, ${fmt(p[1], 2)}, ${fmt(p[2], 1)} m`],
      ['yaw / pitch / roll', `${fmt(e.yaw, 1)}° / ${fmt(e.pitch, 1)}° / ${fmt(e.roll, 1)}°`],
      ['speed', `${v('speed')} m/s`], ['submerged', v('submerged_ratio')],
      ['throttle / turning', `${v('throttle')} / ${v('turning')}`], ['|force|', `${v('force', 0)} N`],
      ['hull size', sizeOf(b).map((x) => fmt(x, 2)).join(' × ') + ' m'],
    ];
    $('info').innerHTML = '<table>' + rows.map(([k, x]) => `<tr><td>${k}</td><td>${x}</td></tr>`).join('') + '</table>';
    const t = meta.types[typeOf(b)];
    const stats = t ? t.stats : {};
    $('stats').innerHTML = Object.keys(stats).length
      ? '<table>' + Object.keys(stats).map((k) => `<tr><td>${k}</td><td>${JSON.stringify(stats[k])}</td></tr>`).join('') + '</table>'
      : 'no type file found';
    drawSpark();
  }

  function drawSpark() {
    const c = $('spark'), g = c.getContext('2d');
    g.clearRect(0, 0, c.width, c.height);
    if (!series || series.boat !== W.selected) return;
    const T = frameCount();
    const plot = (arr, color, label, row) => {
      if (!arr) return;
      const vals = arr.map(num);
      let lo = Math.min(...vals), hi = Math.max(...vals);
      const pad = Math.max(0.05 * Math.max(Math.abs(lo), Math.abs(hi)), 0.05) - (hi - lo);
      if (pad > 0) { hi += pad / 2; lo -= pad / 2; } // a flat series stays flat
      const y0 = row * c.height / 2, hgt = c.height / 2 - 4;
      g.strokeStyle = color; g.beginPath();
      for (let i = 0; i < T; i++) {
        const x = i / Math.max(1, T - 1) * c.width, y = y0 + 2 + hgt * (1 - (vals[i] - lo) / (hi - lo));
        if (i) g.lineTo(x, y); else g.moveTo(x, y);
      }
      g.stroke();
      g.fillStyle = color; g.font = '10px sans-serif'; g.fillText(label, 4, y0 + 11);
    };
    plot(series.series.heave, '#7fc8f8', 'heave', 0);
    plot(series.series.speed, '#f8c27f', 'speed', 1);
    const x = W.frame / Math.max(1, T - 1) * c.width;
    g.strokeStyle = '#fff'; g.beginPath(); g.moveTo(x, 0); g.lineTo(x, c.height); g.stroke();
  }

  function setFrame(f) {
    const T = frameCount();
    f = Math.max(0, Math.min(T - 1, Math.round(f)));
    W.frame = f;
    simTime = f * meta.dt;
    $('scrubber').value = String(f);
    updateInfo();
  }
  function play() { W.playing = true; lastTs = null; $('play').textContent = 'Pause'; }
  function pause() { W.playing = false; $('play').textContent = 'Play'; }
  function select(b) {
    b = Math.round(Number(b));
    if (!(b >= 0 && b < meta.num_boats)) b = -1;
    W.selected = b;
    $('boat').value = String(b);
    series = null;
    updateInfo();
    if (b >= 0) {
      fetch(`api/boat/${b}.json`).then((r) => r.json()).then((j) => { if (W.selected === j.boat) { series = j; updateInfo(); } })
        .catch((e) => W.errors.push('boat series: ' + e));
    }
  }
  function boatScreen(b) {
    const p = project(viewProj, boatPos(W.frame, b));
    const r = canvas.getBoundingClientRect();
    return [r.left + (p[0] + 1) / 2 * r.width, r.top + (1 - p[1]) / 2 * r.height, p[2]];
  }
  function pick(clientX, clientY) {
    let best = -1, bd = 30 * 30;
    for (let b = 0; b < meta.num_boats; b++) {
      const s = boatScreen(b);
      if (s[2] <= 0) continue;
      const d = (s[0] - clientX) ** 2 + (s[1] - clientY) ** 2;
      if (d < bd) { bd = d; best = b; }
    }
    return best;
  }

  function bindUI() {
    $('play').addEventListener('click', () => (W.playing ? pause() : play()));
    $('scrubber').max = String(frameCount() - 1);
    $('scrubber').addEventListener('input', (e) => { pause(); setFrame(Number(e.target.value)); });
    $('speed').addEventListener('change', (e) => { speed = Number(e.target.value); });
    $('boat').max = String(meta.num_boats - 1);
    $('boat').addEventListener('change', (e) => select(e.target.value));
    $('follow').addEventListener('change', (e) => { W.follow = e.target.checked; });
    let drag = null;
    canvas.addEventListener('contextmenu', (e) => e.preventDefault());
    canvas.addEventListener('mousedown', (e) => {
      drag = { x: e.clientX, y: e.clientY, x0: e.clientX, y0: e.clientY, pan: e.button === 2 || e.shiftKey };
    });
    window.addEventListener('mousemove', (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag.x = e.clientX; drag.y = e.clientY;
      if (drag.pan) {
        const s = cam.dist / 600;
        const fwd = [Math.sin(cam.yaw), 0, Math.cos(cam.yaw)], right = [Math.cos(cam.yaw), 0, -Math.sin(cam.yaw)];
        cam.target = add(cam.target, add(scale(right, -dx * s), scale(fwd, dy * s)));
        W.follow = false; $('follow').checked = false;
      } else {
        cam.yaw += dx * 0.006;
        cam.pitch = Math.max(0.05, Math.min(1.5, cam.pitch + dy * 0.005));
      }
    });
    window.addEventListener('mouseup', (e) => {
      if (drag && Math.hypot(e.clientX - drag.x0, e.clientY - drag.y0) < 4 && e.target === canvas) {
        const b = pick(e.clientX, e.clientY);
        if (b >= 0) select(b);
      }
      drag = null;
    });
    canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      cam.dist = Math.max(5, Math.min(5000, cam.dist * Math.exp(e.deltaY * 0.001)));
    }, { passive: false });
    window.addEventListener('keydown', (e) => {
      if (e.target.tagName === 'INPUT' && e.target.type === 'number') return;
      if (e.code === 'Space') { e.preventDefault(); W.playing ? pause() : play(); }
      if (e.code === 'ArrowRight') { pause(); setFrame(W.frame + 1); }
      if (e.code === 'ArrowLeft') { pause(); setFrame(W.frame - 1); }
    });
  }

  function loop(ts) {
    try {
      if (W.playing) {
        if (lastTs !== null) {
          simTime += Math.min(0.25, (ts - lastTs) / 1000) * speed;
          const T = frameCount();
          const f = Math.floor(simTime / meta.dt + 1e-6);
          if (f >= T) { simTime = 0; setFrame(0); } else if (f !== W.frame) { W.frame = f; $('scrubber').value = String(f); updateInfo(); }
        }
        lastTs = ts;
      }
      render();
    } catch (e) {
      W.errors.push(String(e && e.stack || e));
      status('render error: ' + e);
      throw e;
    }
    requestAnimationFrame(loop);
  }

  function fitCamera() {
    const n = meta.num_boats;
    let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
    for (let b = 0; b < n; b++) {
      const p = boatPos(0, b);
      lo = [Math.min(lo[0], p[0]), Math.min(lo[1], p[2])];
      hi = [Math.max(hi[0], p[0]), Math.max(hi[1], p[2])];
    }
    cam.target = [(lo[0] + hi[0]) / 2, 0, (lo[1] + hi[1]) / 2];
    cam.dist = Math.max(40, 0.9 * Math.max(hi[0] - lo[0], hi[1] - lo[1]));
  }

  async function start() {
    try {
      init();
      const r = await fetch('api/meta.json');
      if (!r.ok) throw new Error('meta.json: HTTP ' + r.status);
      meta = await r.json();
      status('loading frames…');
      const fr = await fetch('api/frames.bin');
      if (!fr.ok) throw new Error('frames.bin: HTTP ' + fr.status);
      const buf = await fr.arrayBuffer();
      frames = {};
      for (const l of meta.frames) {
        const n = l.shape.reduce((a, b) => a * b, 1);
        frames[l.name] = l.dtype === 'float32' ? new Float32Array(buf, l.offset, n) : new Uint8Array(buf, l.offset, n);
      }
      for (const c of meta.npc_state_colors) stateColors.push(hexColor(c));
      $('title').textContent = `wavejax: ${meta.name}`;
      $('summary').textContent = `${meta.num_boats} boats · ${meta.num_steps} steps · dt ${meta.dt} s · sea: ${meta.profile_source}`;
      $('legend').innerHTML = meta.npc_state_names.map((s, i) => `<span style="background:${meta.npc_state_colors[i]}"></span>${s}`).join('') +
        '<span style="background:#ff6d00"></span>player<span style="background:#ffeb40"></span>selected';
      status(meta.notes.length ? 'notes:\n' + meta.notes.join('\n') : '');
      buildStatic();
      fitCamera();
      bindUI();
      setFrame(0);
      render();
      W.ready = true;
      requestAnimationFrame(loop);
    } catch (e) {
      W.errors.push(String(e && e.stack || e));
      status('error: ' + e);
    }
  }

  // test hooks
  Object.assign(W, {
    setFrame: (f) => setFrame(f), play: () => play(), pause: () => pause(), select: (b) => select(b),
    boatPosition: (b) => boatPos(W.frame, b), boatScreen: (b) => boatScreen(b),
    height: (x, z, t, amp) => {
      const L = effectiveLayers(meta.profile, amp === undefined ? meta.profile.amplitude_multiplier : amp);
      return seaHeight(L, x, z, t);
    },
    /* height for any profile (the JSON form of the server) and sampling settings */
    heightFor: (profile, amp, x, z, t, iterations, exact, exactIterations) =>
      height(effectiveLayers(profile, amp), x, z, t, iterations, !!exact, exactIterations || 12),
    camera: cam, info: () => $('info').textContent,
    meta: () => meta,
  });
  window.addEventListener('load', start);
}());
