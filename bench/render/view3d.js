// The interactive 3-D view of bench render --interactive (bench/render/interactive.py writes
// the data this reads from the page's <script id="grasp-data">). Plain WebGL 1, no library:
// the page works offline. Drag to orbit, wheel to zoom, a grasp's button (or the arrow keys)
// to show it, "all" (or opening the page as ...html#all) to overlay every grasp at its scale.
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("grasp-data").textContent);
  const canvas = document.getElementById("view");
  const gl = canvas.getContext("webgl", { antialias: true, preserveDrawingBuffer: true });
  const body = document.body;
  if (!gl) {
    body.dataset.webgl = "no";
    document.getElementById("status").textContent = "This browser has no WebGL: the 3-D view cannot be drawn.";
    return;
  }
  body.dataset.webgl = "yes";
  const uint32 = gl.getExtension("OES_element_index_uint");

  function decode(b64, Type) {
    const bin = atob(b64);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Type(bytes.buffer);
  }

  // vertices: int16 in units of data.quantum metres -> float32 metres; per-vertex normals from faces
  function mesh(verticesB64, faces, quantum) {
    const q = decode(verticesB64, Int16Array);
    const v = new Float32Array(q.length);
    for (let i = 0; i < q.length; i++) v[i] = q[i] * quantum;
    const n = new Float32Array(v.length);
    for (let f = 0; f < faces.length; f += 3) {
      const a = 3 * faces[f], b = 3 * faces[f + 1], c = 3 * faces[f + 2];
      const ux = v[b] - v[a], uy = v[b + 1] - v[a + 1], uz = v[b + 2] - v[a + 2];
      const wx = v[c] - v[a], wy = v[c + 1] - v[a + 1], wz = v[c + 2] - v[a + 2];
      const nx = uy * wz - uz * wy, ny = uz * wx - ux * wz, nz = ux * wy - uy * wx;
      for (const k of [a, b, c]) { n[k] += nx; n[k + 1] += ny; n[k + 2] += nz; }
    }
    const pos = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, pos);
    gl.bufferData(gl.ARRAY_BUFFER, v, gl.STATIC_DRAW);
    const nor = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, nor);
    gl.bufferData(gl.ARRAY_BUFFER, n, gl.STATIC_DRAW);
    return { pos, nor };
  }

  function indices(facesB64, wide) {
    if (wide && !uint32) throw new Error("the object mesh needs 32-bit indices (OES_element_index_uint)");
    const f = decode(facesB64, wide ? Uint32Array : Uint16Array);
    const buf = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, buf);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, f, gl.STATIC_DRAW);
    return { buf, count: f.length, type: wide ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT, faces: f };
  }

  const vs = `attribute vec3 p; attribute vec3 n; uniform mat4 mvp; uniform float s; varying vec3 vn;
    void main() { vn = n; gl_Position = mvp * vec4(p * s, 1.0); }`;
  const fs = `precision mediump float; varying vec3 vn; uniform vec3 colour; uniform vec3 eye;
    void main() { float l = abs(dot(normalize(vn), eye)); gl_FragColor = vec4(colour * (0.35 + 0.65 * l), 1.0); }`;
  function shader(type, src) {
    const sh = gl.createShader(type);
    gl.shaderSource(sh, src);
    gl.compileShader(sh);
    if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
    return sh;
  }
  const prog = gl.createProgram();
  gl.attachShader(prog, shader(gl.VERTEX_SHADER, vs));
  gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, fs));
  gl.linkProgram(prog);
  gl.useProgram(prog);
  const at = { p: gl.getAttribLocation(prog, "p"), n: gl.getAttribLocation(prog, "n") };
  const un = {};
  for (const k of ["mvp", "s", "colour", "eye"]) un[k] = gl.getUniformLocation(prog, k);

  const objFaces = indices(data.object.faces, data.object.wide);
  const obj = mesh(data.object.vertices, objFaces.faces, data.quantum);
  const handFaces = indices(data.hand_faces, false);
  const hands = data.grasps.map(g => g.vertices ? mesh(g.vertices, handFaces.faces, data.quantum) : null);

  // camera: orbit about the origin (the object's frame)
  // the page opened as ...html#all starts with every grasp shown
  let yaw = 0.6, pitch = 0.35, dist = data.radius * 3.2, current = 0, all = location.hash === "#all";
  document.getElementById("all").checked = all;
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), r = 1 / (near - far);
    return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * r, -1, 0, 0, 2 * far * near * r, 0];
  }
  function multiply(a, b) {  // column-major 4x4: a * b
    const o = new Array(16).fill(0);
    for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) o[4 * c + r] += a[4 * k + r] * b[4 * c + k];
    return o;
  }
  function view() {
    const e = [dist * Math.cos(pitch) * Math.sin(yaw), dist * Math.sin(pitch), dist * Math.cos(pitch) * Math.cos(yaw)];
    const len = Math.hypot(...e), z = e.map(x => x / len);
    let x = [z[2], 0, -z[0]];  // up = +y
    const lx = Math.hypot(...x) || 1;
    x = x.map(v => v / lx);
    const y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]];
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    return { m: [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, e), -dot(y, e), -dot(z, e), 1], eye: z };
  }
  function drawMesh(m, idx, colour, scale) {
    gl.bindBuffer(gl.ARRAY_BUFFER, m.pos);
    gl.vertexAttribPointer(at.p, 3, gl.FLOAT, false, 0, 0);
    gl.enableVertexAttribArray(at.p);
    gl.bindBuffer(gl.ARRAY_BUFFER, m.nor);
    gl.vertexAttribPointer(at.n, 3, gl.FLOAT, false, 0, 0);
    gl.enableVertexAttribArray(at.n);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, idx.buf);
    gl.uniform3fv(un.colour, colour);
    gl.uniform1f(un.s, scale);
    gl.drawElements(gl.TRIANGLES, idx.count, idx.type, 0);
    return idx.count / 3;
  }
  function draw() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    gl.viewport(0, 0, w, h);
    gl.clearColor(0.97, 0.97, 0.96, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    const v = view();
    gl.uniformMatrix4fv(un.mvp, false, multiply(perspective(0.8, w / h, dist / 50, dist * 10), v.m));
    gl.uniform3fv(un.eye, v.eye);
    // "all": the grasps at the shown grasp's scale (the object is drawn at one scale)
    const shown = all ? data.grasps.map((g, i) => i).filter(i => data.grasps[i].scale === data.grasps[current].scale)
      : [current];
    let triangles = drawMesh(obj, objFaces, data.object.colour, data.grasps[current].scale);
    for (const i of shown) if (hands[i]) triangles += drawMesh(hands[i], handFaces, data.grasps[i].colour, 1.0);
    body.dataset.triangles = String(triangles);
    const g = data.grasps[current];
    document.getElementById("status").textContent = all ? `all ${shown.length} grasps at scale ${g.scale}` :
      `grasp #${g.index} (scale ${g.scale}): ${g.label}`;
  }

  const list = document.getElementById("grasps");
  data.grasps.forEach((g, i) => {
    const b = document.createElement("button");
    b.textContent = `#${g.index}`;
    b.title = g.label;
    b.style.borderColor = g.css;
    b.onclick = () => { current = i; all = false; document.getElementById("all").checked = false; draw(); };
    list.appendChild(b);
  });
  document.getElementById("all").onchange = e => { all = e.target.checked; draw(); };
  let drag = null;
  canvas.onmousedown = e => { drag = [e.clientX, e.clientY]; };
  window.onmouseup = () => { drag = null; };
  window.onmousemove = e => {
    if (!drag) return;
    yaw -= (e.clientX - drag[0]) * 0.01;
    pitch = Math.max(-1.5, Math.min(1.5, pitch + (e.clientY - drag[1]) * 0.01));
    drag = [e.clientX, e.clientY];
    draw();
  };
  canvas.onwheel = e => { e.preventDefault(); dist *= Math.exp(e.deltaY * 0.001); draw(); };
  window.onkeydown = e => {
    if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
      current = (current + (e.key === "ArrowRight" ? 1 : data.grasps.length - 1)) % data.grasps.length;
      draw();
    }
  };
  window.onresize = draw;
  draw();
  body.dataset.drawn = "yes";
})();
