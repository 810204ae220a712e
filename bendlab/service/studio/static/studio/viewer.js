// The studio's 3D view: the mesh with its per-vertex colours and flag stripes, the skeleton (polylines and
// sample spheres, drawn on top), the hovered section's loop, the hollowed result with a clipping plane.
// Renders on demand (after a change), not in a loop, so that a live update costs one draw.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const FREE_COLOUR = new THREE.Color(0xff8c1a);
const PINNED_COLOUR = new THREE.Color(0x8c8c8c);
const HOVER_COLOUR = new THREE.Color(0xffff33);
const DRAG_COLOUR = new THREE.Color(0xffffff);
const ROOT_COLOUR = new THREE.Color(0x5a2d00);
export const LOOP_COLOUR = 0x00ffff;

// The field mesh: its own small shader so that the colours shown are exactly the colour attribute (the
// matplotlib jet bytes, no colour-space conversion), lit by a headlight; flagged vertices get stripes
// (magenta: the design asks beyond the printable walls; white: the model extrapolates).
const FIELD_VERTEX = /* glsl */`
attribute vec3 rgb;
attribute float flags;
varying vec3 vRgb;
varying float vPrint;
varying float vExtra;
varying vec3 vNormal;
varying vec3 vViewPos;
void main() {
  vRgb = rgb;
  vPrint = mod(flags, 4.0) > 0.5 ? 1.0 : 0.0;
  vExtra = flags > 3.5 ? 1.0 : 0.0;
  vec4 mv = modelViewMatrix * vec4(position, 1.0);
  vViewPos = mv.xyz;
  vNormal = normalize(normalMatrix * normal);
  gl_Position = projectionMatrix * mv;
}`;
const FIELD_FRAGMENT = /* glsl */`
uniform float showPrint;
uniform float showExtra;
varying vec3 vRgb;
varying float vPrint;
varying float vExtra;
varying vec3 vNormal;
varying vec3 vViewPos;
void main() {
  vec3 n = normalize(vNormal);
  vec3 v = normalize(-vViewPos);
  float light = 0.38 + 0.62 * abs(dot(n, v));
  vec3 c = vRgb;
  float a = mod(gl_FragCoord.x + gl_FragCoord.y, 10.0);
  float b = mod(gl_FragCoord.x - gl_FragCoord.y, 12.0);
  if (showPrint > 0.5 && vPrint > 0.5 && a < 4.0) c = vec3(1.0, 0.0, 1.0);
  else if (showExtra > 0.5 && vExtra > 0.5 && b < 1.5) c = mix(c, vec3(1.0), 0.6);
  gl_FragColor = vec4(c * light, 1.0);
}`;

export class Viewer {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(2, window.devicePixelRatio || 1));
    this.renderer.localClippingEnabled = true;
    this.renderer.setClearColor(0x20242b, 1);
    this.canvas = this.renderer.domElement;
    this.canvas.setAttribute("data-testid", "canvas");
    container.appendChild(this.canvas);

    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.1, 10000);
    this.camera.position.set(0, 0, 300);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.enableDamping = false;
    this.controls.addEventListener("change", () => this.requestRender());

    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x404048, 1.6));
    this.headlight = new THREE.DirectionalLight(0xffffff, 1.8);
    this.camera.add(this.headlight);
    this.headlight.position.set(0.3, 0.5, 1);
    this.scene.add(this.camera);

    this.designGroup = new THREE.Group();
    this.hollowGroup = new THREE.Group();
    this.hollowGroup.visible = false;
    this.scene.add(this.designGroup, this.hollowGroup);

    this.mesh = null;
    this.skeleton = null;       // {lines, restLines, spheres, index: [[b, i]...], offsets: [start per branch]}
    this.loop = null;
    this.clipPlane = new THREE.Plane(new THREE.Vector3(-1, 0, 0), 0);
    this.clipAxis = 0;
    this.hollowBounds = null;
    this._renderPending = false;
    this._raycaster = new THREE.Raycaster();

    this._resize = () => {
      const w = Math.max(1, container.clientWidth), h = Math.max(1, container.clientHeight);
      this.renderer.setSize(w, h, true);
      this.camera.aspect = w / h;
      this.camera.updateProjectionMatrix();
      this.renderNow();
    };
    new ResizeObserver(this._resize).observe(container);
    this._resize();
  }

  requestRender() {
    if (this._renderPending) return;
    this._renderPending = true;
    requestAnimationFrame(() => { this._renderPending = false; this.renderNow(); });
  }

  renderNow() {
    this.renderer.render(this.scene, this.camera);
  }

  // ---- the design mesh -----------------------------------------------------------------------------

  setMesh(geom) {
    if (this.mesh) {
      this.designGroup.remove(this.mesh);
      this.mesh.geometry.dispose();
      this.mesh.material.dispose();
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(geom.positions, 3));
    g.setIndex(new THREE.BufferAttribute(geom.faces, 1));
    g.computeVertexNormals();
    const rgb = new Uint8Array(geom.nV * 3).fill(170);
    const rgbAttr = new THREE.BufferAttribute(rgb, 3, true);
    rgbAttr.setUsage(THREE.DynamicDrawUsage);
    g.setAttribute("rgb", rgbAttr);
    const flagAttr = new THREE.BufferAttribute(new Uint8Array(geom.nV), 1, false);
    flagAttr.setUsage(THREE.DynamicDrawUsage);
    g.setAttribute("flags", flagAttr);
    g.computeBoundingBox();
    g.computeBoundingSphere();
    const mat = new THREE.ShaderMaterial({
      vertexShader: FIELD_VERTEX, fragmentShader: FIELD_FRAGMENT,
      uniforms: { showPrint: { value: this.showPrint ?? 1 }, showExtra: { value: this.showExtra ?? 1 } },
      polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
    });
    this.mesh = new THREE.Mesh(g, mat);
    this.designGroup.add(this.mesh);
    this.fit(g.boundingBox);
    this.requestRender();
  }

  // the colour attribute (uint8 RGB per vertex) and flags, written in place by the caller
  get colours() { return this.mesh ? this.mesh.geometry.getAttribute("rgb").array : null; }
  get flags() { return this.mesh ? this.mesh.geometry.getAttribute("flags").array : null; }

  coloursChanged() {
    if (!this.mesh) return;
    this.mesh.geometry.getAttribute("rgb").needsUpdate = true;
    this.mesh.geometry.getAttribute("flags").needsUpdate = true;
    this.requestRender();
  }

  // stripes on the vertices flagged too soft / too stiff (print) and on those where the model extrapolates
  setShowFlags({ print, extrapolates } = {}) {
    if (print !== undefined) this.showPrint = print ? 1 : 0;
    if (extrapolates !== undefined) this.showExtra = extrapolates ? 1 : 0;
    if (this.mesh) {
      this.mesh.material.uniforms.showPrint.value = this.showPrint ?? 1;
      this.mesh.material.uniforms.showExtra.value = this.showExtra ?? 1;
      this.requestRender();
    }
  }

  // look at the mesh from one side: "front" (+z), "back", "left", "right", "top"
  lookFrom(side) {
    const box = this.mesh ? this.mesh.geometry.boundingBox : null;
    if (!box) return;
    const dirs = { front: [0, 0, 1], back: [0, 0, -1], right: [1, 0, 0], left: [-1, 0, 0], top: [0, 1, 0.0001] };
    const d = new THREE.Vector3(...(dirs[side] || dirs.front)).normalize();
    const center = box.getCenter(new THREE.Vector3());
    const dist = this.camera.position.distanceTo(this.controls.target);
    this.aim(center, d, dist);
  }

  // look at `center` from `dist` along the unit direction `d`, y up
  aim(center, d, dist) {
    this.controls.target.copy(center);
    this.camera.position.copy(center).addScaledVector(d, dist);
    this.camera.up.set(0, 1, 0);
    this.controls.update();
    this.requestRender();
  }

  fit(box) {
    const center = box.getCenter(new THREE.Vector3());
    const size = box.getSize(new THREE.Vector3());
    const radius = 0.5 * size.length() || 1;
    this.sceneRadius = radius;
    const fov = THREE.MathUtils.degToRad(this.camera.fov);
    const fitH = radius / Math.sin(fov / 2);
    const fitW = fitH / Math.min(1, this.camera.aspect);
    const dist = 1.05 * Math.max(fitH, fitW);
    this.camera.near = dist / 100;
    this.camera.far = dist * 20;
    this.camera.position.copy(center).add(new THREE.Vector3(0, 0, dist));
    this.camera.up.set(0, 1, 0);
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(center);
    this.controls.update();
    this.requestRender();
  }

  // ---- skeleton ------------------------------------------------------------------------------------

  setSkeleton(rest, current, free) {
    if (this.skeleton) {
      for (const o of [...this.skeleton.lines, ...this.skeleton.restLines, this.skeleton.spheres]) {
        this.designGroup.remove(o);
        o.geometry.dispose();
        o.material.dispose();
      }
    }
    const radius = 0.007 * (this.sceneRadius || 100);
    this.sphereRadius = radius;
    const lines = [], restLines = [], index = [], offsets = [];
    rest.forEach((pts, b) => {
      offsets.push(index.length);
      pts.forEach((_, i) => index.push([b, i]));
      const rg = new THREE.BufferGeometry();
      rg.setAttribute("position", new THREE.BufferAttribute(new Float32Array(pts.flat()), 3));
      const rl = new THREE.Line(rg, new THREE.LineBasicMaterial({
        color: 0x9aa4b0, transparent: true, opacity: 0.45, depthTest: false }));
      rl.renderOrder = 10;
      rl.visible = false;
      restLines.push(rl);
      const cg = new THREE.BufferGeometry();
      const attr = new THREE.BufferAttribute(new Float32Array(pts.length * 3), 3);
      attr.setUsage(THREE.DynamicDrawUsage);
      cg.setAttribute("position", attr);
      const cl = new THREE.Line(cg, new THREE.LineBasicMaterial({ color: 0xffb347, depthTest: false }));
      cl.renderOrder = 11;
      lines.push(cl);
    });
    const sg = new THREE.SphereGeometry(radius, 12, 8);
    const spheres = new THREE.InstancedMesh(sg, new THREE.MeshBasicMaterial({ depthTest: false }), index.length);
    spheres.renderOrder = 12;
    spheres.instanceMatrix.setUsage(THREE.DynamicDrawUsage);
    spheres.frustumCulled = false;
    this.designGroup.add(...restLines, ...lines, spheres);
    this.skeleton = { lines, restLines, spheres, index, offsets, rest, current, free, hover: null, drag: null };
    rest.forEach((_, b) => this.updateBranch(b));
    this.refreshSkeletonColours();
  }

  // current[b] changed: move its line and spheres
  updateBranch(b) {
    const s = this.skeleton;
    if (!s) return;
    const pts = s.current[b];
    const attr = s.lines[b].geometry.getAttribute("position");
    const m = new THREE.Matrix4();
    let moved = false;
    pts.forEach((p, i) => {
      attr.setXYZ(i, p[0], p[1], p[2]);
      const r = s.rest[b][i];
      if (r[0] !== p[0] || r[1] !== p[1] || r[2] !== p[2]) moved = true;
      const k = s.offsets[b] + i;
      const scale = i === pts.length - 1 ? 1.5 : 1;
      m.makeScale(scale, scale, scale).setPosition(p[0], p[1], p[2]);
      s.spheres.setMatrixAt(k, m);
    });
    attr.needsUpdate = true;
    s.lines[b].geometry.computeBoundingSphere();
    s.restLines[b].visible = moved;
    s.spheres.instanceMatrix.needsUpdate = true;
    this.requestRender();
  }

  refreshSkeletonColours() {
    const s = this.skeleton;
    if (!s) return;
    s.index.forEach(([b, i], k) => {
      let c = s.free[b] ? FREE_COLOUR : PINNED_COLOUR;
      if (i === 0) c = s.free[b] ? ROOT_COLOUR : PINNED_COLOUR;
      if (s.hover && s.hover[0] === b && s.hover[1] === i) c = HOVER_COLOUR;
      if (s.drag && s.drag[0] === b && s.drag[1] === i) c = DRAG_COLOUR;
      s.spheres.setColorAt(k, c);
    });
    s.lines.forEach((l, b) => l.material.color.set(s.free[b] ? 0xffb347 : 0x8c8c8c));
    if (s.spheres.instanceColor) s.spheres.instanceColor.needsUpdate = true;
    this.requestRender();
  }

  setHover(hit) {
    if (!this.skeleton) return;
    this.skeleton.hover = hit ? [hit.branch, hit.index] : null;
    this.refreshSkeletonColours();
  }

  setDragging(hit) {
    if (!this.skeleton) return;
    this.skeleton.drag = hit ? [hit.branch, hit.index] : null;
    this.refreshSkeletonColours();
  }

  setSkeletonVisible(on) {
    if (!this.skeleton) return;
    for (const o of [...this.skeleton.lines, this.skeleton.spheres]) o.visible = on;
    this.requestRender();
  }

  // ---- screen <-> world ----------------------------------------------------------------------------

  // page (client) pixel coordinates of a world point; visible: in front of the camera and in the canvas
  screenOf(p) {
    this.camera.updateMatrixWorld();
    const v = new THREE.Vector3(p[0], p[1], p[2]).project(this.camera);
    const r = this.canvas.getBoundingClientRect();
    const x = r.left + (v.x + 1) / 2 * r.width, y = r.top + (1 - v.y) / 2 * r.height;
    return { x, y, depth: v.z, visible: v.z > -1 && v.z < 1 && x >= r.left && x <= r.right && y >= r.top && y <= r.bottom };
  }

  ndc(clientX, clientY) {
    const r = this.canvas.getBoundingClientRect();
    return new THREE.Vector2((clientX - r.left) / r.width * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
  }

  // the sample point under the pointer: the nearest on screen within its sphere's radius (at least 7 px),
  // the one nearer the camera on a tie
  pick(clientX, clientY) {
    const s = this.skeleton;
    if (!s || !s.spheres.visible) return null;
    this.camera.updateMatrixWorld();
    const r = this.canvas.getBoundingClientRect();
    const focal = r.height / 2 / Math.tan(THREE.MathUtils.degToRad(this.camera.fov) / 2);
    const v = new THREE.Vector3();
    let best = null;
    for (const [b, i] of s.index) {
      const p = s.current[b][i];
      v.set(p[0], p[1], p[2]);
      const dist = this.camera.position.distanceTo(v);
      v.project(this.camera);
      if (!(v.z > -1 && v.z < 1)) continue;
      const x = r.left + (v.x + 1) / 2 * r.width, y = r.top + (1 - v.y) / 2 * r.height;
      const scale = i === s.current[b].length - 1 ? 1.5 : 1;
      const rad = Math.max(7, focal * this.sphereRadius * scale / Math.max(dist, 1e-9));
      const d = Math.hypot(x - clientX, y - clientY);
      if (d > rad) continue;
      if (!best || d < best.d - 0.5 || (Math.abs(d - best.d) <= 0.5 && v.z < best.depth)) {
        best = { branch: b, index: i, d, depth: v.z };
      }
    }
    return best && { branch: best.branch, index: best.index };
  }

  // the intersection of the pointer's ray with a plane (THREE.Plane), or null
  rayOnPlane(clientX, clientY, plane) {
    this._raycaster.setFromCamera(this.ndc(clientX, clientY), this.camera);
    const out = new THREE.Vector3();
    return this._raycaster.ray.intersectPlane(plane, out) ? [out.x, out.y, out.z] : null;
  }

  // the drag plane through p: facing the camera ("view"), or the XY / YZ / XZ plane
  dragPlane(p, kind) {
    const point = new THREE.Vector3(p[0], p[1], p[2]);
    let n;
    if (kind === "xy") n = new THREE.Vector3(0, 0, 1);
    else if (kind === "yz") n = new THREE.Vector3(1, 0, 0);
    else if (kind === "xz") n = new THREE.Vector3(0, 1, 0);
    else n = this.camera.getWorldDirection(new THREE.Vector3());
    return new THREE.Plane().setFromNormalAndCoplanarPoint(n, point);
  }

  // ---- tip loads: an arrow at each loaded branch's tip, along the force ----------------------------

  setLoadArrows(list) {
    if (this.arrows) for (const a of this.arrows) { this.designGroup.remove(a); a.dispose(); }
    this.arrows = [];
    for (const { origin, force } of list) {
      const dir = new THREE.Vector3(force[0], force[1], force[2]);
      if (!(dir.length() > 0)) continue;
      dir.normalize();
      const len = 0.18 * (this.sceneRadius || 100);
      const a = new THREE.ArrowHelper(dir, new THREE.Vector3(origin[0], origin[1], origin[2]), len, 0x33ff77,
        0.25 * len, 0.12 * len);
      a.traverse((o) => { if (o.material) { o.material.depthTest = false; } o.renderOrder = 13; });
      this.arrows.push(a);
      this.designGroup.add(a);
    }
    this.requestRender();
  }

  // ---- the hovered section's loop -------------------------------------------------------------------

  showLoop(segments) {
    if (this.loop) {
      this.designGroup.remove(this.loop);
      this.loop.geometry.dispose();
      this.loop.material.dispose();
      this.loop = null;
    }
    if (segments && segments.length) {
      const g = new THREE.BufferGeometry();
      g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(segments.flat(2)), 3));
      this.loop = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: LOOP_COLOUR, depthTest: false }));
      this.loop.renderOrder = 9;
      this.designGroup.add(this.loop);
    }
    this.requestRender();
  }

  // ---- the hollowed result -------------------------------------------------------------------------

  setHollow(geom) {
    for (const c of [...this.hollowGroup.children]) {
      this.hollowGroup.remove(c);
      c.geometry.dispose();
      (Array.isArray(c.material) ? c.material : [c.material]).forEach((m) => m.dispose());
    }
    // faces sorted by shell: group 0 the outer shell, group 1 the inner one(s)
    const nF = geom.nF;
    const index = new Uint32Array(nF * 3);
    let k = 0, nOuter = 0;
    for (const inner of [false, true]) {
      for (let f = 0; f < nF; f++) {
        if ((geom.shells[f] !== 0) !== inner) continue;
        index[k++] = geom.faces[3 * f]; index[k++] = geom.faces[3 * f + 1]; index[k++] = geom.faces[3 * f + 2];
      }
      if (!inner) nOuter = k;
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(geom.positions, 3));
    g.setIndex(new THREE.BufferAttribute(index, 1));
    g.addGroup(0, nOuter, 0);
    g.addGroup(nOuter, nF * 3 - nOuter, 1);
    g.computeVertexNormals();
    g.computeBoundingBox();
    // both sides drawn (DoubleSide, as two meshes so the far side of a wall seen through the cut is darker):
    // the outer shell grey, the inner shell orange
    const mat = (color, side) => new THREE.MeshLambertMaterial({ color, side, clippingPlanes: [this.clipPlane] });
    const front = new THREE.Mesh(g, [mat(0xc8ccd2, THREE.FrontSide), mat(0xff7a1a, THREE.FrontSide)]);
    const back = new THREE.Mesh(g, [mat(0x5d6470, THREE.BackSide), mat(0xa8440a, THREE.BackSide)]);
    this.hollowGroup.add(front, back);
    const size = g.boundingBox.getSize(new THREE.Vector3());
    this.longestAxis = size.x >= size.y && size.x >= size.z ? 0 : (size.y >= size.z ? 1 : 2);
    this.clipAxis = this.longestAxis;
    this.hollowBounds = g.boundingBox.clone();
    this.hollowCounts = { outerFaces: nOuter / 3, innerFaces: nF - nOuter / 3 };
    this.requestRender();
    return this.hollowCounts;
  }

  // the clipping plane at fraction t (0..1) along the longest axis: what lies beyond it is cut away
  setClip(t) {
    if (!this.hollowBounds) return null;
    const lo = this.hollowBounds.min.getComponent(this.clipAxis), hi = this.hollowBounds.max.getComponent(this.clipAxis);
    const at = lo + t * (hi - lo) + (t >= 1 ? 1e-3 * (hi - lo) + 1e-6 : 0);
    const n = new THREE.Vector3(0, 0, 0).setComponent(this.clipAxis, -1);
    this.clipPlane.set(n, at);     // keeps points with coordinate <= at
    this.requestRender();
    return { axis: "xyz"[this.clipAxis], at_mm: at };
  }

  setClipAxis(axis) {
    this.clipAxis = axis === "longest" || axis === undefined ? this.longestAxis : { x: 0, y: 1, z: 2 }[axis];
    return this.clipAxis;
  }

  // the camera where it sees the cut face (which faces +axis) at an angle, the whole part in view
  lookAtCut() {
    if (!this.hollowBounds) return;
    const center = this.hollowBounds.getCenter(new THREE.Vector3());
    const radius = 0.5 * this.hollowBounds.getSize(new THREE.Vector3()).length();
    const d = [new THREE.Vector3(1, 0.35, 0.9), new THREE.Vector3(0.3, 0.9, 1), new THREE.Vector3(0.35, 0.3, 1)][this.clipAxis]
      .normalize();
    const fov = THREE.MathUtils.degToRad(this.camera.fov);
    const dist = 1.1 * radius / Math.sin(fov / 2) / Math.min(1, this.camera.aspect);
    this.aim(center, d, dist);
  }

  showView(which) {
    this.designGroup.visible = which === "design";
    this.hollowGroup.visible = which === "hollow";
    this.requestRender();
  }
}
