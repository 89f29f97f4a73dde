// E-StopMotion landmark picker: template (left) and scan (right), click pairs, Save.
//
// State is a list of pairs in the file's own spelling ({source_vertex, target_vertex} or
// {source_vertex, target_point}); every edit replaces it and pushes the old list on the undo
// stack, markers and the list are rebuilt from it.  The server validates and writes; the page
// never names a file.  window.picker is a small hook for tests (project, snapAt, pairs, timings).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const TOKEN = document.querySelector('meta[name="picker-token"]').content;
const FORMAT = 'estopmotion.landmarks/1';
const PALETTE = ['#e6194b', '#3cb44b', '#ffe119', '#4363d8', '#f58231', '#42d4f4', '#f032e6', '#bfef45',
  '#fabed4', '#469990', '#dcbeff', '#9a6324', '#fffac8', '#aaffc3', '#808000', '#ffd8b1'];
const CLICK_SLOP = 5;      // px a press may move and still be a click
const GRAB_RADIUS = 12;    // px around a marker that grabs it
const MARK_SIZE = 0.016;   // marker radius as a fraction of the mesh's bounding-sphere radius
const colourOf = (i) => PALETTE[i % PALETTE.length];

const $ = (sel) => document.querySelector(sel);
const statusBar = $('#status');

function say(text, kind = '') {
  statusBar.textContent = text;
  statusBar.className = kind;
}

// ---------------------------------------------------------------------------------------
// loading

async function fetchMesh(side) {
  const res = await fetch(`/api/mesh/${side}`);
  if (!res.ok) throw new Error(`cannot load the ${side}: HTTP ${res.status}`);
  const buf = await res.arrayBuffer();
  const magic = new TextDecoder().decode(new Uint8Array(buf, 0, 4));
  if (magic !== 'ESMP') throw new Error(`the ${side} is not a picker mesh`);
  const [, nv, nf, nuv] = new Uint32Array(buf, 4, 4);
  let o = 20;
  const take = (Type, n) => { const a = new Type(buf, o, n); o += n * 4; return a; };
  const V = take(Float32Array, nv * 3);
  const F = take(Uint32Array, nf * 3);
  const UV = nuv ? take(Float32Array, nuv * 2) : null;
  const FUV = nuv ? take(Uint32Array, nf * 3) : null;
  return { V, F, UV, FUV, nv, nf };
}

function vertexNormals(V, F, nv) {
  const N = new Float32Array(nv * 3);
  for (let f = 0; f < F.length; f += 3) {
    const a = F[f] * 3, b = F[f + 1] * 3, c = F[f + 2] * 3;
    const ux = V[b] - V[a], uy = V[b + 1] - V[a + 1], uz = V[b + 2] - V[a + 2];
    const vx = V[c] - V[a], vy = V[c + 1] - V[a + 1], vz = V[c + 2] - V[a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx; // area-weighted
    for (const i of [a, b, c]) { N[i] += nx; N[i + 1] += ny; N[i + 2] += nz; }
  }
  for (let i = 0; i < N.length; i += 3) {
    const l = Math.hypot(N[i], N[i + 1], N[i + 2]) || 1;
    N[i] /= l; N[i + 1] /= l; N[i + 2] /= l;
  }
  return N;
}

// One vertex per face corner, so per-corner UVs (seams) survive and faceIndex is the file's face.
function buildGeometry(m) {
  const nc = m.nf * 3;
  const pos = new Float32Array(nc * 3), nor = new Float32Array(nc * 3);
  const N = vertexNormals(m.V, m.F, m.nv);
  const uv = m.UV ? new Float32Array(nc * 2) : null;
  for (let c = 0; c < nc; c++) {
    const v = m.F[c] * 3;
    pos[3 * c] = m.V[v]; pos[3 * c + 1] = m.V[v + 1]; pos[3 * c + 2] = m.V[v + 2];
    nor[3 * c] = N[v]; nor[3 * c + 1] = N[v + 1]; nor[3 * c + 2] = N[v + 2];
    if (uv) { const t = m.FUV[c] * 2; uv[2 * c] = m.UV[t]; uv[2 * c + 1] = m.UV[t + 1]; }
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  g.setAttribute('normal', new THREE.BufferAttribute(nor, 3));
  if (uv) g.setAttribute('uv', new THREE.BufferAttribute(uv, 2));
  g.computeBoundingSphere();
  g.computeBoundingBox();
  return { geometry: g, normals: N };
}

// ---------------------------------------------------------------------------------------
// one side: renderer, camera, controls, the mesh and its markers

class View {
  constructor(side, section, data, texture) {
    this.side = side;
    this.section = section;
    this.data = data;
    this.canvas = section.querySelector('canvas');
    this.marks = section.querySelector('.marks');
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(side === 'template' ? '#2b3038' : '#2f2b33');
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
    this.camera.position.set(0, 0, 3.0);
    this.scene.add(this.camera);
    this.scene.add(new THREE.HemisphereLight('#ffffff', '#404048', 1.6));
    const sun = new THREE.DirectionalLight('#ffffff', 1.8);
    sun.position.set(1, 1.5, 2);
    this.camera.add(sun);  // the light follows the camera: the side you look at is lit

    const { geometry, normals } = buildGeometry(data);
    this.normals = normals;
    const material = new THREE.MeshLambertMaterial({
      color: texture ? '#ffffff' : (side === 'template' ? '#a9b8c9' : '#c9a27e'),
      map: texture || null, side: THREE.DoubleSide,
    });
    this.mesh = new THREE.Mesh(geometry, material);
    const s = geometry.boundingSphere;
    this.radius = s.radius || 1;
    this.model = new THREE.Group();  // file coordinates inside, a unit sphere at the origin outside
    this.model.scale.setScalar(1 / this.radius);
    this.model.position.copy(s.center).multiplyScalar(-1 / this.radius);
    this.model.add(this.mesh);
    this.markers = new THREE.Group();
    this.model.add(this.markers);
    this.scene.add(this.model);
    this.model.updateMatrixWorld(true);
    this.sphere = new THREE.SphereGeometry(MARK_SIZE * this.radius, 16, 12);
    this.materials = new Map();
    this.raycaster = new THREE.Raycaster();
    this.items = [];  // [{pos: Vector3 (file coords), normal|null, colour, label, cls, pair}]
    // compile the mesh's and the markers' shaders now, not on the first click (~200 ms in software GL)
    this.markers.add(new THREE.Mesh(this.sphere, this.material(PALETTE[0])));
    this.renderer.compile(this.scene, this.camera);
    this.renderer.render(this.scene, this.camera);  // software GL also builds its pipelines on first draw
    this.markers.clear();
    this.renderPending = false;
    section.querySelector('.size').textContent = `${data.nv} vertices, ${data.nf} faces`;
  }

  attachControls() {  // after the page's own pointer listeners, so a marker drag can disable orbiting
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.enableDamping = false;
    this.controls.addEventListener('change', () => { this.requestRender(); this.onCamera?.(this); });
  }

  resize() {
    const w = this.section.clientWidth, h = this.section.clientHeight;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  requestRender() {
    if (this.renderPending) return;
    this.renderPending = true;
    requestAnimationFrame(() => { this.renderPending = false; this.render(); });
  }

  render() {
    this.renderer.render(this.scene, this.camera);
    this.placeLabels();
  }

  vertex(id) {
    const V = this.data.V;
    return new THREE.Vector3(V[3 * id], V[3 * id + 1], V[3 * id + 2]);
  }

  vertexNormal(id) {
    const N = this.normals;
    return new THREE.Vector3(N[3 * id], N[3 * id + 1], N[3 * id + 2]);
  }

  // file coordinates -> [clientX, clientY] and whether it is in front of the camera
  toScreen(p) {
    const w = this.model.localToWorld(p.clone()).project(this.camera);
    const r = this.canvas.getBoundingClientRect();
    return { x: r.left + (w.x + 1) / 2 * r.width, y: r.top + (1 - w.y) / 2 * r.height, front: w.z < 1 };
  }

  // the mesh under a screen point: {vertex (nearest corner of the hit face), point (file coords), normal}
  hit(clientX, clientY) {
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2((clientX - r.left) / r.width * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
    this.raycaster.setFromCamera(ndc, this.camera);
    const hits = this.raycaster.intersectObject(this.mesh, false);
    if (!hits.length) return null;
    const h = hits[0];
    const p = this.mesh.worldToLocal(h.point.clone());
    const F = this.data.F;
    let best = -1, bestD = Infinity;
    for (let k = 0; k < 3; k++) {
      const v = F[3 * h.faceIndex + k];
      const d = this.vertex(v).distanceToSquared(p);
      if (d < bestD) { bestD = d; best = v; }
    }
    return { vertex: best, point: p, normal: h.face ? h.face.normal.clone() : null };
  }

  material(colour) {
    if (!this.materials.has(colour)) {
      this.materials.set(colour, new THREE.MeshBasicMaterial({ color: colour }));
    }
    return this.materials.get(colour);
  }

  setItems(items) {
    this.items = items;
    this.markers.clear();
    for (const it of items) {
      const m = new THREE.Mesh(this.sphere, this.material(it.colour));
      m.position.copy(it.pos);
      if (it.cls.includes('sel')) m.scale.setScalar(1.6);
      this.markers.add(m);
    }
    this.marks.replaceChildren(...items.map((it) => {
      const el = document.createElement('span');
      el.className = `mark ${it.cls}`;
      el.textContent = it.label;
      if (!it.cls.includes('pending')) el.style.background = it.colour;
      return el;
    }));
  }

  placeLabels() {
    const r = this.canvas.getBoundingClientRect();
    const eye = this.camera.position;
    this.items.forEach((it, i) => {
      const el = this.marks.children[i];
      if (!el) return;
      const s = this.toScreen(it.pos);
      el.style.display = s.front ? '' : 'none';
      el.style.left = `${s.x - r.left}px`;
      el.style.top = `${s.y - r.top}px`;
      if (it.normal) {  // dim the numbers of markers on the far side of the mesh
        const wp = this.model.localToWorld(it.pos.clone());
        el.classList.toggle('back', it.normal.dot(eye.clone().sub(wp)) < 0);
      }
    });
  }

  // index into items of the marker nearest to a screen point (within GRAB_RADIUS), or -1
  itemAt(clientX, clientY) {
    let best = -1, bestD = GRAB_RADIUS;
    this.items.forEach((it, i) => {
      if (it.pair < 0) return;
      const s = this.toScreen(it.pos);
      const d = Math.hypot(s.x - clientX, s.y - clientY);
      if (s.front && d <= bestD) { bestD = d; best = i; }
    });
    return best;
  }
}

// ---------------------------------------------------------------------------------------
// the editor: pairs, pending half pair, selection, undo/redo, save

class Picker {
  constructor(views, pairs) {
    this.views = views;
    this.pairs = pairs;
    this.pending = null;   // {side: 'template', source_vertex} | {side: 'scan', target: {...}}
    this.selected = -1;
    this.undoStack = [];
    this.redoStack = [];
    this.dirty = false;
    this.pairMs = [];
    this.lastPairMs = null;
    this.suggested = new Map();  // source_vertex -> confidence of suggested pairs not yet accepted
  }

  get snap() { return $('#snap').checked; }

  commit(newPairs, selected = -1) {
    this.undoStack.push(this.pairs);
    this.redoStack = [];
    this.pairs = newPairs;
    this.selected = selected;
    this.dirty = true;
    this.refresh();
  }

  undo() {
    if (this.pending) { this.pending = null; this.refresh(); say('half pair cancelled'); return; }
    if (!this.undoStack.length) return;
    this.redoStack.push(this.pairs);
    this.pairs = this.undoStack.pop();
    this.selected = -1;
    this.dirty = true;
    this.refresh();
    say(`undone: ${this.pairs.length} pairs`);
  }

  redo() {
    if (!this.redoStack.length) return;
    this.undoStack.push(this.pairs);
    this.pairs = this.redoStack.pop();
    this.selected = -1;
    this.dirty = true;
    this.refresh();
    say(`redone: ${this.pairs.length} pairs`);
  }

  // suggested pairs (GET /api/suggestions): added in one undoable step, marked until accepted
  async addSuggestions() {
    const reply = await (await fetch('/api/suggestions')).json();
    const used = new Set(this.pairs.map((p) => p.source_vertex));
    const fresh = reply.pairs.filter((p) => !used.has(p.source_vertex));
    for (const p of fresh) this.suggested.set(p.source_vertex, p.confidence);
    if (!fresh.length) { say('no new suggestions'); return; }
    this.commit([...this.pairs, ...fresh.map((p) => ({ source_vertex: p.source_vertex, target_vertex: p.target_vertex }))]);
    say(`${fresh.length} suggested pairs added: accept (\u2713) or reject (\u00d7) each`);
  }

  accept(i) {
    this.suggested.delete(this.pairs[i]?.source_vertex);
    this.refresh();
  }

  remove(i) {
    if (i < 0 || i >= this.pairs.length) return;
    this.commit(this.pairs.filter((_, k) => k !== i));
    say(`pair ${i + 1} deleted`);
  }

  select(i) {
    this.selected = i;
    this.refresh();
  }

  target(hit) {
    if (this.snap) return { target_vertex: hit.vertex };
    return { target_point: [hit.point.x, hit.point.y, hit.point.z] };
  }

  // a click on a mesh (not on a marker)
  click(view, hit) {
    if (view.side === 'template') {
      const used = this.pairs.findIndex((p) => p.source_vertex === hit.vertex);
      if (used >= 0) { this.select(used); say(`template vertex ${hit.vertex} is already pair ${used + 1}`); return; }
      if (this.pending?.side === 'scan') return this.add({ source_vertex: hit.vertex, ...this.pending.target });
      this.pending = { side: 'template', source_vertex: hit.vertex };
      say(`template vertex ${hit.vertex}: now click its place on the scan`);
    } else {
      const t = this.target(hit);
      if (this.pending?.side === 'template') return this.add({ source_vertex: this.pending.source_vertex, ...t });
      this.pending = { side: 'scan', target: t };
      say('scan point chosen: now click the matching template vertex');
    }
    this.refresh();
  }

  add(pair) {
    this.pending = null;
    this.commit([...this.pairs, pair], this.pairs.length);
    say(`pair ${this.pairs.length} added: template ${pair.source_vertex} -> scan ${describeTarget(pair)}`);
  }

  // move one end of pair i onto hit
  move(i, side, hit) {
    const p = { ...this.pairs[i] };
    if (side === 'template') {
      const used = this.pairs.findIndex((q, k) => k !== i && q.source_vertex === hit.vertex);
      if (used >= 0) { say(`template vertex ${hit.vertex} is already pair ${used + 1}`, 'error'); this.refresh(); return; }
      p.source_vertex = hit.vertex;
    } else {
      delete p.target_vertex; delete p.target_point;
      Object.assign(p, this.target(hit));
    }
    this.commit(this.pairs.map((q, k) => (k === i ? p : q)), i);
    say(`pair ${i + 1} moved: template ${p.source_vertex} -> scan ${describeTarget(p)}`);
  }

  targetPos(p) {
    return 'target_vertex' in p ? this.views.scan.vertex(p.target_vertex) : new THREE.Vector3(...p.target_point);
  }

  // markers, labels, list, buttons from the state; renders both views now
  refresh() {
    const tItems = [], sItems = [];
    this.pairs.forEach((p, i) => {
      const cls = i === this.selected ? 'sel' : '';
      const colour = colourOf(i);
      tItems.push({ pos: this.views.template.vertex(p.source_vertex), normal: this.views.template.vertexNormal(p.source_vertex),
        colour, label: String(i + 1), cls, pair: i });
      sItems.push({ pos: this.targetPos(p), normal: 'target_vertex' in p ? this.views.scan.vertexNormal(p.target_vertex) : null,
        colour, label: String(i + 1), cls, pair: i });
    });
    const next = String(this.pairs.length + 1);
    if (this.pending?.side === 'template') {
      const v = this.pending.source_vertex;
      tItems.push({ pos: this.views.template.vertex(v), normal: null, colour: '#ffffff', label: next, cls: 'pending', pair: -1 });
    } else if (this.pending?.side === 'scan') {
      sItems.push({ pos: this.targetPos(this.pending.target), normal: null, colour: '#ffffff', label: next, cls: 'pending', pair: -1 });
    }
    this.views.template.setItems(tItems);
    this.views.scan.setItems(sItems);
    for (const v of Object.values(this.views)) v.section.classList.toggle('pending', !!this.pending);
    this.renderList();
    $('#undo').disabled = !this.undoStack.length && !this.pending;
    $('#redo').disabled = !this.redoStack.length;
    $('#delete').disabled = this.selected < 0;
    $('#save').classList.toggle('dirty', this.dirty);
    this.views.template.render();
    this.views.scan.render();
  }

  renderList() {
    const ol = $('#pairs');
    const rows = this.pairs.map((p, i) => {
      const li = document.createElement('li');
      li.className = i === this.selected ? 'sel' : '';
      li.dataset.index = String(i);
      const sw = document.createElement('span'); sw.className = 'sw'; sw.style.background = colourOf(i);
      const num = document.createElement('span'); num.className = 'num'; num.textContent = String(i + 1);
      const txt = document.createElement('span'); txt.className = 'txt';
      txt.textContent = `T ${p.source_vertex} \u2192 S ${describeTarget(p)}`;
      const x = document.createElement('button'); x.className = 'x'; x.textContent = '\u00d7'; x.title = 'Delete this pair';
      x.addEventListener('click', (e) => { e.stopPropagation(); this.remove(i); });
      li.append(sw, num, txt);
      if (this.suggested.has(p.source_vertex)) {
        li.classList.add('suggested');
        txt.textContent += ` (suggested, confidence ${this.suggested.get(p.source_vertex).toFixed(2)})`;
        const ok = document.createElement('button'); ok.className = 'ok'; ok.textContent = '\u2713'; ok.title = 'Accept this suggestion';
        ok.addEventListener('click', (e) => { e.stopPropagation(); this.accept(i); });
        li.append(ok);
      }
      li.append(x);
      li.addEventListener('click', () => this.select(i));
      return li;
    });
    if (this.pending) {
      const li = document.createElement('li'); li.className = 'pending';
      li.textContent = this.pending.side === 'template'
        ? `${this.pairs.length + 1}: T ${this.pending.source_vertex} \u2192 (click the scan)`
        : `${this.pairs.length + 1}: (click the template) \u2192 S ${describeTarget(this.pending.target)}`;
      rows.push(li);
    }
    ol.replaceChildren(...rows);
    $('#count').textContent = String(this.pairs.length);
  }

  async save() {
    const body = JSON.stringify({ format: FORMAT, pairs: this.pairs });
    let res, reply;
    try {
      res = await fetch('/api/save', { method: 'POST', headers: { 'Content-Type': 'application/json', 'X-Picker-Token': TOKEN }, body });
      reply = await res.json();
    } catch (e) {
      say(`not saved: the picker server does not answer (${e.message})`, 'error');
      return false;
    }
    if (!res.ok || !reply.ok) { say(reply.error || `not saved: HTTP ${res.status}`, 'error'); return false; }
    this.dirty = false;
    $('#save').classList.remove('dirty');
    say(reply.message, 'ok');
    return true;
  }

  async done() {
    if (this.dirty && !(await this.save())) return;
    await fetch('/api/done', { method: 'POST', headers: { 'Content-Type': 'application/json', 'X-Picker-Token': TOKEN }, body: '{}' });
    document.body.classList.add('finished');
    say('Done: the picker has stopped; you can close this tab.', 'ok');
    for (const b of document.querySelectorAll('button')) b.disabled = true;
  }
}

function describeTarget(p) {
  if ('target_vertex' in p) return String(p.target_vertex);
  return `(${p.target_point.map((x) => x.toFixed(3)).join(', ')})`;
}

// ---------------------------------------------------------------------------------------
// pointer, keyboard and toolbar wiring

function wirePointer(picker, view) {
  let press = null;  // {x, y, item (drag candidate index into view.items), moved, hit}
  view.canvas.addEventListener('pointerdown', (e) => {
    if (e.button !== 0) return;
    const item = view.itemAt(e.clientX, e.clientY);
    press = { x: e.clientX, y: e.clientY, item, moved: false, hit: null };
    if (item >= 0) {
      view.controls.enabled = false;  // this press drags a marker, not the camera
      view.canvas.setPointerCapture(e.pointerId);
    }
  });
  view.canvas.addEventListener('pointermove', (e) => {
    if (!press) return;
    if (Math.hypot(e.clientX - press.x, e.clientY - press.y) > CLICK_SLOP) press.moved = true;
    if (press.item < 0 || !press.moved) return;
    const hit = view.hit(e.clientX, e.clientY);
    if (!hit) return;
    press.hit = hit;
    const snapped = view.side === 'template' || picker.snap;
    view.markers.children[press.item]?.position.copy(snapped ? view.vertex(hit.vertex) : hit.point);
    view.items[press.item].pos = snapped ? view.vertex(hit.vertex) : hit.point;
    view.requestRender();
  });
  view.canvas.addEventListener('pointercancel', () => {  // e.g. the window lost the pointer mid-drag
    if (!press) return;
    press = null;
    view.controls.enabled = true;
    picker.refresh();
  });
  view.canvas.addEventListener('pointerup', (e) => {
    if (!press || e.button !== 0) return;
    const p = press;
    press = null;
    view.controls.enabled = true;
    if (p.item >= 0) {
      const pair = view.items[p.item].pair;
      const drop = p.moved ? (view.hit(e.clientX, e.clientY) || p.hit) : null;  // where it was let go
      if (drop) picker.move(pair, view.side, drop);
      else if (p.moved) picker.refresh();  // dragged off the mesh: put it back
      else picker.select(pair);
      return;
    }
    if (p.moved) return;  // that was an orbit
    const t0 = e.timeStamp;  // same clock as performance.now()
    const completes = picker.pending && picker.pending.side !== view.side;
    const hit = view.hit(e.clientX, e.clientY);
    if (!hit) { say(`missed the ${view.side}: click on the mesh`); return; }
    picker.click(view, hit);
    if (completes && !picker.pending) {
      picker.lastPairMs = performance.now() - t0;
      picker.pairMs.push(picker.lastPairMs);
    }
  });
}

function wireCameras(views) {
  let syncing = false;
  const follow = (from) => {
    if (syncing || !$('#link').checked) return;
    const to = from === views.template ? views.scan : views.template;
    syncing = true;
    to.camera.position.copy(from.camera.position);
    to.camera.quaternion.copy(from.camera.quaternion);
    to.camera.up.copy(from.camera.up);
    to.controls.target.copy(from.controls.target);
    to.controls.update();
    to.requestRender();
    syncing = false;
  };
  for (const v of Object.values(views)) v.onCamera = follow;
  $('#link').addEventListener('change', () => { if ($('#link').checked) follow(views.template); });
}

function wireKeys(picker) {
  window.addEventListener('keydown', (e) => {
    if (e.target instanceof HTMLInputElement && e.target.type === 'text') return;
    const ctrl = e.ctrlKey || e.metaKey;
    const k = e.key.toLowerCase();
    if (ctrl && k === 'z' && !e.shiftKey) { e.preventDefault(); picker.undo(); }
    else if (ctrl && (k === 'y' || (k === 'z' && e.shiftKey))) { e.preventDefault(); picker.redo(); }
    else if (ctrl && k === 's') { e.preventDefault(); picker.save(); }
    else if ((e.key === 'Delete' || e.key === 'Backspace') && picker.selected >= 0) { e.preventDefault(); picker.remove(picker.selected); }
    else if (e.key === 'Escape') { picker.pending = null; picker.select(-1); }
  });
  $('#undo').addEventListener('click', () => picker.undo());
  $('#redo').addEventListener('click', () => picker.redo());
  $('#delete').addEventListener('click', () => picker.remove(picker.selected));
  $('#save').addEventListener('click', () => picker.save());
  $('#suggest').addEventListener('click', () => picker.addSuggestions());
  $('#done').addEventListener('click', () => picker.done());
  window.addEventListener('beforeunload', (e) => { if (picker.dirty) e.preventDefault(); });
}

async function loadTexture(side, has) {
  if (!has) return null;
  try {
    const tex = await new THREE.TextureLoader().loadAsync(`/api/texture/${side}`);
    tex.colorSpace = THREE.SRGBColorSpace;
    tex.anisotropy = 4;
    return tex;
  } catch {
    return null;  // shown untextured
  }
}

async function main() {
  const info = await (await fetch('/api/session')).json();
  const [tm, sm, tt, st] = await Promise.all([fetchMesh('template'), fetchMesh('scan'),
    loadTexture('template', info.template.has_texture), loadTexture('scan', info.scan.has_texture)]);
  const views = { template: new View('template', $('#view-template'), tm, tt), scan: new View('scan', $('#view-scan'), sm, st) };
  const picker = new Picker(views, info.pairs);
  $('#suggest').hidden = !info.n_suggested;
  for (const v of Object.values(views)) { wirePointer(picker, v); v.attachControls(); }
  wireCameras(views);
  wireKeys(picker);
  const ro = new ResizeObserver(() => { for (const v of Object.values(views)) v.resize(); });
  for (const v of Object.values(views)) ro.observe(v.section);
  for (const v of Object.values(views)) v.resize();
  picker.refresh();
  say(info.pairs.length ? `${info.pairs.length} pairs loaded; Save writes ${info.out}`
    : 'Click a template vertex, then its place on the scan.');

  window.picker = Object.assign(window.picker, {
    ready: true,
    readyMs: performance.now(),
    // screen position (clientX, clientY) of a vertex, for tests
    project: (side, id) => { const s = views[side].toScreen(views[side].vertex(id)); return [s.x, s.y]; },
    // the vertex a click at (x, y) would snap to, or null
    snapAt: (side, x, y) => views[side].hit(x, y)?.vertex ?? null,
    pairs: () => JSON.parse(JSON.stringify(picker.pairs)),
    suggested: () => [...picker.suggested.keys()],
    count: (side) => views[side].data.nv,
    state: () => ({ pending: picker.pending, selected: picker.selected, dirty: picker.dirty,
      undo: picker.undoStack.length, redo: picker.redoStack.length }),
    timings: () => ({ readyMs: window.picker.readyMs, pairMs: [...picker.pairMs] }),
    camera: (side) => [...views[side].camera.position.toArray(), ...views[side].controls.target.toArray()],
  });
}

window.picker = { ready: false, error: null };
main().catch((e) => { window.picker.error = String(e); say(`error: ${e.message}`, 'error'); });
