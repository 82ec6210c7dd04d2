// The quaddqn 3D viewer: an episode (or an arena) drawn with three.js, the depth camera beside
// it. quaddqn/viz/web.py inlines this module, three.js and the document it shows into one
// HTML page; nothing is fetched. World frame as in quaddqn: x east, y north, z up (metres).
//
// window.quaddqn exposes the viewer's state and a few controls (play, pause, seek, setView),
// which the tests drive in headless Chromium.

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const data = JSON.parse(document.getElementById('quaddqn-data').textContent);
const isEpisode = data.kind === 'episode';
document.body.classList.add(isEpisode ? 'episode' : 'arena');

const COLORS = {
  background: 0xe9edf2,
  floor: 0xf7f7f5,
  wall: 0xdfe3e8,
  grid: 0xd2d6dc,
  gridMajor: 0xb4bac2,
  edges: 0x8c939c,
  obstacle: 0x9aa3ad,
  obstacleEdges: 0x4b535c,
  mover: 0xd62728,
  start: 0x2ca02c,
  goal: 0x1f77b4,
  checkpoint: 0xff7f0e,
  route: 0xff7f0e,
  trail: 0x1a9e3a,
  path: 0x1a9e3a,
  body: 0x30343a,
  front: 0xe4572e,
  rear: 0x5a6069,
  frustum: 0xf2b705,
};

const state = {
  kind: data.kind,
  ready: false,
  webgl: false,
  error: null,
  frame: 0,
  steps: isEpisode ? data.steps.count : 0,
  time_s: 0,
  playing: false,
  speed: 1,
  view: 'overview',
  renders: 0,
  depthReady: false,
  counts: {},
};
window.quaddqn = state;

// ------------------------------------------------------------------ the document's geometry

const scenes = isEpisode ? [data.scene] : data.scenes;
const period = isEpisode ? data.control_period_s : 0.2;
const lastStep = Math.max(state.steps - 1, 0);

function unionBounds(list) {
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (const b of list) {
    for (let a = 0; a < 3; a++) {
      lo[a] = Math.min(lo[a], b[0][a]);
      hi[a] = Math.max(hi[a], b[1][a]);
    }
  }
  return [lo, hi];
}
const worldBounds = unionBounds(scenes.map((s) => s.bounds));

/** Offsets of every box and cylinder at time t (s), as quaddqn.sim.scene.Scene.displacements. */
function displacement(movers, kind, index, t) {
  const out = [0, 0, 0];
  for (const m of movers) {
    if (m[0] !== kind || m[1] !== index) continue;
    const s = m[5] * Math.sin((2 * Math.PI * t) / m[6] + m[7]);
    out[0] += s * m[2];
    out[1] += s * m[3];
    out[2] += s * m[4];
  }
  return out;
}

// ------------------------------------------------------------------ renderer, cameras

THREE.Object3D.DEFAULT_UP.set(0, 0, 1);
const canvas = document.getElementById('scene3d');
const view = document.getElementById('view');
let renderer = null;
try {
  // preserveDrawingBuffer: a screenshot taken between two frames still sees the last one.
  renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  state.webgl = true;
} catch (err) {
  state.error = `WebGL is not available in this browser: ${err.message || err}`;
  const message = document.getElementById('message');
  message.textContent = state.error + ' (the depth frames and the step table still work).';
  message.hidden = false;
}

const scene = new THREE.Scene();
scene.background = new THREE.Color(COLORS.background);
const camera = new THREE.PerspectiveCamera(50, 1, 0.05, 2000);
const droneCamera = new THREE.PerspectiveCamera(60, 1, 0.05, 500);
const controls = new OrbitControls(camera, canvas);
controls.enableDamping = false;
controls.screenSpacePanning = true;
controls.addEventListener('change', requestRender);

scene.add(new THREE.HemisphereLight(0xffffff, 0x8d8a84, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.8);
sun.position.set(-0.45, -0.7, 1.0);
scene.add(sun);

let needsRender = true;
function requestRender() {
  needsRender = true;
}

// ------------------------------------------------------------------ labels

const labels = new THREE.Group();
scene.add(labels);

// Labels keep their size on screen: a height of 0.03 is about 3% of the view's height.
function makeLabel(text, color, height = 0.03) {
  const pad = 10;
  const fontPx = 44;
  const c = document.createElement('canvas');
  const g = c.getContext('2d');
  g.font = `600 ${fontPx}px system-ui, sans-serif`;
  const w = Math.ceil(g.measureText(text).width) + 2 * pad;
  c.width = w;
  c.height = fontPx + 2 * pad;
  g.font = `600 ${fontPx}px system-ui, sans-serif`;
  g.fillStyle = 'rgba(255, 255, 255, 0.82)';
  g.fillRect(0, 0, c.width, c.height);
  g.fillStyle = '#' + new THREE.Color(color).getHexString();
  g.textBaseline = 'middle';
  g.fillText(text, pad, c.height / 2 + 2);
  const texture = new THREE.CanvasTexture(c);
  texture.colorSpace = THREE.SRGBColorSpace;
  const material = new THREE.SpriteMaterial({ map: texture, depthTest: false,
    sizeAttenuation: false });
  const sprite = new THREE.Sprite(material);
  sprite.scale.set((height * c.width) / c.height, height, 1);
  sprite.renderOrder = 10;
  sprite.userData.role = 'label';
  return sprite;
}

function addLabel(text, color, x, y, z, height) {
  const label = makeLabel(text, color, height);
  label.position.set(x, y, z);
  labels.add(label);
  return label;
}

// ------------------------------------------------------------------ arena

const unitBox = new THREE.BoxGeometry(1, 1, 1);
const unitBoxEdges = new THREE.EdgesGeometry(unitBox);
const unitCylinder = new THREE.CylinderGeometry(1, 1, 1, 40, 1).rotateX(Math.PI / 2);
const unitCylinderEdges = new THREE.EdgesGeometry(unitCylinder, 30);
const materials = {
  obstacle: new THREE.MeshLambertMaterial({ color: COLORS.obstacle }),
  mover: new THREE.MeshLambertMaterial({ color: COLORS.mover }),
  edges: new THREE.LineBasicMaterial({ color: COLORS.obstacleEdges }),
  floor: new THREE.MeshLambertMaterial({ color: COLORS.floor }),
  wall: new THREE.MeshLambertMaterial({ color: COLORS.wall, side: THREE.BackSide }),
};

/** Movers of every drawn scene: {mesh, base, kind, index, movers}. */
const moving = [];
const obstacles = [];

function gridLines(lo, hi, z) {
  const minor = [];
  const major = [];
  const step = 1;
  for (let x = Math.ceil(lo[0]); x <= hi[0]; x += step) {
    (x % 5 === 0 ? major : minor).push(x, lo[1], z, x, hi[1], z);
  }
  for (let y = Math.ceil(lo[1]); y <= hi[1]; y += step) {
    (y % 5 === 0 ? major : minor).push(lo[0], y, z, hi[0], y, z);
  }
  const group = new THREE.Group();
  for (const [points, color] of [[minor, COLORS.grid], [major, COLORS.gridMajor]]) {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.Float32BufferAttribute(points, 3));
    group.add(new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color })));
  }
  return group;
}

function addScene(sceneDoc) {
  const group = new THREE.Group();
  const [lo, hi] = sceneDoc.bounds;
  const size = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
  const centre = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
  // The walls as a room seen from outside: only the faces turned away from the camera draw,
  // so the near walls and the ceiling never hide the inside.
  const room = new THREE.Mesh(unitBox, materials.wall);
  room.scale.set(...size);
  room.position.set(...centre);
  room.userData.role = 'bounds';
  group.add(room);
  const floor = new THREE.Mesh(new THREE.PlaneGeometry(size[0], size[1]), materials.floor);
  floor.position.set(centre[0], centre[1], lo[2] + 0.002);
  group.add(floor);
  group.add(gridLines(lo, hi, lo[2] + 0.004));
  const edges = new THREE.LineSegments(
    unitBoxEdges,
    new THREE.LineBasicMaterial({ color: COLORS.edges }),
  );
  edges.scale.set(...size);
  edges.position.set(...centre);
  group.add(edges);
  const movers = sceneDoc.movers;
  const isMover = (kind, index) => movers.some((m) => m[0] === kind && m[1] === index);
  const addObstacle = (kind, index, position, scale, yaw, geometry, edgeGeometry) => {
    const mover = isMover(kind, index);
    const mesh = new THREE.Mesh(geometry, mover ? materials.mover : materials.obstacle);
    mesh.position.set(...position);
    mesh.scale.set(...scale);
    mesh.rotation.z = yaw;
    mesh.userData = { role: 'obstacle', kind: kind === 0 ? 'box' : 'cylinder', index, mover };
    mesh.add(new THREE.LineSegments(edgeGeometry, materials.edges));
    group.add(mesh);
    obstacles.push(mesh);
    if (mover) {
      moving.push({ mesh, base: mesh.position.clone(), kind, index, movers });
    }
  };
  sceneDoc.boxes.forEach((b, i) => {
    addObstacle(0, i, [b[0], b[1], b[2]], [2 * b[3], 2 * b[4], 2 * b[5]], b[6], unitBox,
      unitBoxEdges);
  });
  sceneDoc.cylinders.forEach((c, i) => {
    addObstacle(1, i, [c[0], c[1], (c[3] + c[4]) / 2], [c[2], c[2], c[4] - c[3]], 0,
      unitCylinder, unitCylinderEdges);
  });
  scene.add(group);
  return group;
}

function placeMovers(t) {
  for (const m of moving) {
    const d = displacement(m.movers, m.kind, m.index, t);
    m.mesh.position.set(m.base.x + d[0], m.base.y + d[1], m.base.z + d[2]);
  }
}

const translucent = (color, opacity) =>
  new THREE.MeshLambertMaterial({ color, transparent: true, opacity, depthWrite: false });

function addStart(position, yaw, name) {
  const marker = new THREE.Mesh(new THREE.SphereGeometry(0.22, 20, 12),
    new THREE.MeshLambertMaterial({ color: COLORS.start }));
  marker.position.set(...position);
  marker.userData.role = 'start';
  scene.add(marker);
  const dir = new THREE.Vector3(Math.cos(yaw), Math.sin(yaw), 0);
  scene.add(new THREE.ArrowHelper(dir, marker.position, 1.6, COLORS.start, 0.45, 0.3));
  addLabel(name, COLORS.start, position[0], position[1], position[2] + 0.9);
}

function addGoal(position, radius, name) {
  const marker = new THREE.Mesh(new THREE.SphereGeometry(0.25, 20, 12),
    new THREE.MeshLambertMaterial({ color: COLORS.goal }));
  marker.position.set(...position);
  marker.userData.role = 'goal';
  scene.add(marker);
  if (radius > 0) {
    const zone = new THREE.Mesh(new THREE.SphereGeometry(radius, 32, 16),
      translucent(COLORS.goal, 0.16));
    zone.position.set(...position);
    scene.add(zone);
  }
  const pole = new THREE.BufferGeometry().setFromPoints([
    new THREE.Vector3(position[0], position[1], worldBounds[0][2]),
    new THREE.Vector3(position[0], position[1], worldBounds[1][2]),
  ]);
  scene.add(new THREE.Line(pole, new THREE.LineBasicMaterial({ color: COLORS.goal })));
  addLabel(name, COLORS.goal, position[0], position[1], position[2] + Math.max(radius, 0.5) + 0.5);
}

function addCheckpoint(row, number) {
  const [x, y, z, r] = row;
  const sphere = new THREE.Mesh(new THREE.SphereGeometry(r, 32, 16),
    translucent(COLORS.checkpoint, 0.13));
  sphere.position.set(x, y, z);
  sphere.userData.role = 'checkpoint';
  scene.add(sphere);
  const ring = new THREE.Mesh(new THREE.TorusGeometry(r, 0.03, 6, 64),
    new THREE.MeshBasicMaterial({ color: COLORS.checkpoint }));
  ring.position.set(x, y, z);
  scene.add(ring);
  addLabel(String(number), COLORS.checkpoint, x, y, z + r + 0.4, 0.026);
}

function addPolyline(points, color, dashed) {
  const geometry = new THREE.BufferGeometry().setFromPoints(
    points.map((p) => new THREE.Vector3(p[0], p[1], p[2])),
  );
  const material = dashed
    ? new THREE.LineDashedMaterial({ color, dashSize: 0.6, gapSize: 0.4 })
    : new THREE.LineBasicMaterial({ color });
  const line = new THREE.Line(geometry, material);
  if (dashed) line.computeLineDistances();
  scene.add(line);
  return line;
}

scenes.forEach(addScene);

// ------------------------------------------------------------------ the drone

function buildDrone(hfovDeg, aspect) {
  const drone = new THREE.Group();
  const model = new THREE.Group(); // what the drone size scales; the view cone keeps its size
  drone.add(model);
  const body = new THREE.Mesh(new THREE.BoxGeometry(0.16, 0.1, 0.05),
    new THREE.MeshLambertMaterial({ color: COLORS.body }));
  model.add(body);
  const armMaterial = new THREE.MeshLambertMaterial({ color: COLORS.body });
  for (const angle of [Math.PI / 4, -Math.PI / 4]) {
    const arm = new THREE.Mesh(new THREE.BoxGeometry(0.42, 0.022, 0.016), armMaterial);
    arm.rotation.z = angle;
    model.add(arm);
  }
  const a = 0.21 / Math.SQRT2;
  for (const [sx, sy] of [[1, 1], [1, -1], [-1, -1], [-1, 1]]) {
    const rotor = new THREE.Mesh(new THREE.CylinderGeometry(0.09, 0.09, 0.006, 28).rotateX(Math.PI / 2),
      new THREE.MeshLambertMaterial({
        color: sx > 0 ? COLORS.front : COLORS.rear, transparent: true, opacity: 0.75,
      }));
    rotor.position.set(sx * a, sy * a, 0.03);
    model.add(rotor);
  }
  const nose = new THREE.Mesh(new THREE.ConeGeometry(0.035, 0.12, 16).rotateZ(-Math.PI / 2),
    new THREE.MeshLambertMaterial({ color: COLORS.front }));
  nose.position.set(0.14, 0, 0);
  model.add(nose);
  // The depth camera's view cone: 1.5 m along body +x.
  const far = 1.5;
  const hx = far * Math.tan(THREE.MathUtils.degToRad(hfovDeg) / 2);
  const hz = hx / aspect;
  const c = [[far, hx, hz], [far, -hx, hz], [far, -hx, -hz], [far, hx, -hz]];
  const pts = [];
  for (let i = 0; i < 4; i++) {
    const p = c[i];
    const q = c[(i + 1) % 4];
    pts.push(0, 0, 0, ...p, ...p, ...q);
  }
  const frustumGeometry = new THREE.BufferGeometry();
  frustumGeometry.setAttribute('position', new THREE.Float32BufferAttribute(pts, 3));
  const frustum = new THREE.LineSegments(frustumGeometry,
    new THREE.LineBasicMaterial({ color: COLORS.frustum }));
  drone.add(frustum);
  drone.userData = { role: 'drone', frustum, model };
  return drone;
}

// Camera axes in the body frame (body x forward, y left, z up): a three.js camera looks along
// its -z with +y up, so camera x = body -y, camera y = body +z, camera z = body -x.
const CAMERA_IN_BODY = new THREE.Quaternion().setFromRotationMatrix(
  new THREE.Matrix4().makeBasis(
    new THREE.Vector3(0, -1, 0), new THREE.Vector3(0, 0, 1), new THREE.Vector3(-1, 0, 0),
  ),
);

/** The tube of the trail: a curve whose parameter runs through the steps evenly, so that the
 * tube's j-th ring sits at step j and a draw range shows the trail up to a step. */
class StepCurve extends THREE.Curve {
  constructor(points) {
    super();
    this.points = points;
  }

  getPoint(t, target = new THREE.Vector3()) {
    const n = this.points.length - 1;
    const f = Math.min(Math.max(t, 0), 1) * n;
    const i = Math.min(Math.floor(f), n - 1);
    return target.lerpVectors(this.points[i], this.points[i + 1], f - i);
  }

  getPointAt(u, target) {
    return this.getPoint(u, target);
  }

  getUtoTmapping(u) {
    return u;
  }
}

const TRAIL_SIDES = 6;
let drone = null;
let trail = null;
let wholePath = null;
let positions = [];
let quats = [];
if (isEpisode) {
  const s = data.steps;
  positions = s.positions.map((p) => new THREE.Vector3(p[0], p[1], p[2]));
  quats = s.quats.map((q) => new THREE.Quaternion(q[1], q[2], q[3], q[0]));
  // One camera's aspect: a rig of cameras side by side (wider than 2.5:1) shares the frame.
  const ratio = data.depth.width / data.depth.height;
  drone = buildDrone(data.hfov_deg, ratio >= 2.5 ? ratio / Math.round(ratio) : ratio);
  scene.add(drone);
  addStart(data.start, s.rpy_deg[0][2] * Math.PI / 180, 'start');
  if (data.goal) addGoal(data.goal, data.goal_radius_m, 'goal');
  data.checkpoints.forEach((row, i) => addCheckpoint(row, i + 1));
  if (positions.length >= 2) {
    wholePath = addPolyline(s.positions, COLORS.path, true);
    wholePath.material.opacity = 0.55;
    wholePath.material.transparent = true;
    const tube = new THREE.TubeGeometry(new StepCurve(positions), positions.length - 1, 0.035,
      TRAIL_SIDES, false);
    trail = new THREE.Mesh(tube, new THREE.MeshLambertMaterial({ color: COLORS.trail }));
    trail.userData.role = 'trail';
    scene.add(trail);
  }
} else {
  data.zones.forEach((z) => {
    addStart(z.start, z.start_yaw_rad, `${z.name} start`);
    z.goals.forEach((g, i) => addGoal(g, z.goal_radius_m,
      z.goals.length > 1 ? `${z.name} goal ${i + 1}` : `${z.name} goal`));
    z.checkpoints.forEach((row, i) => addCheckpoint(row, i + 1));
    z.routes.forEach((route) => addPolyline(route, COLORS.route, true));
    const b = scenes[z.scene].bounds;
    addLabel(`zone ${z.name}`, 0x1d2127, b[0][0] + 2.2, b[1][1] - 1.0, b[1][2] + 0.8, 0.04);
  });
}

state.counts = {
  obstacles: obstacles.length,
  boxes: obstacles.filter((m) => m.userData.kind === 'box').length,
  cylinders: obstacles.filter((m) => m.userData.kind === 'cylinder').length,
  movers: moving.length,
  checkpoints: 0,
  scenes: scenes.length,
  zones: isEpisode ? 1 : data.zones.length,
};
scene.traverse((o) => {
  if (o.userData.role === 'checkpoint') state.counts.checkpoints += 1;
});

// ------------------------------------------------------------------ views

const viewButtons = [...document.querySelectorAll('#views button')];

function fit(bounds, fromAbove) {
  const [lo, hi] = bounds;
  const centre = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
  // Straight down, or from the south-south-west 40 degrees up.
  const direction = fromAbove ? new THREE.Vector3(0, -0.001, 1)
    : new THREE.Vector3(-0.2, -0.98, 0.85);
  direction.normalize();
  const corners = [];
  for (const x of [lo[0], hi[0]]) {
    for (const y of [lo[1], hi[1]]) {
      for (const z of [lo[2], hi[2]]) corners.push(new THREE.Vector3(x, y, z));
    }
  }
  // Move back or closer until the bounds' corners just fill the view.
  let d = Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
  controls.target.copy(centre);
  const p = new THREE.Vector3();
  for (let i = 0; i < 12; i++) {
    camera.position.copy(centre).addScaledVector(direction, d);
    camera.lookAt(centre);
    camera.updateMatrixWorld();
    camera.updateProjectionMatrix();
    let reach = 0;
    for (const c of corners) {
      p.copy(c).project(camera);
      reach = Math.max(reach, Math.abs(p.x), Math.abs(p.y));
    }
    d *= 0.5 + 0.5 * (reach / 0.94);
  }
  controls.update();
}

function setView(name) {
  if (!isEpisode && (name === 'follow' || name === 'drone')) name = 'overview';
  state.view = name;
  viewButtons.forEach((b) => b.classList.toggle('on', b.dataset.view === name));
  controls.enabled = name !== 'drone';
  if (name === 'overview') fit(worldBounds, false);
  else if (name === 'top') fit(worldBounds, true);
  else if (name === 'follow') {
    const p = drone.position;
    // Behind the drone and above it, looking along its heading.
    const ahead = new THREE.Vector3(1, 0, 0).applyQuaternion(drone.quaternion);
    ahead.z = 0;
    if (ahead.lengthSq() < 1e-6) ahead.set(1, 0, 0);
    ahead.normalize();
    controls.target.copy(p);
    camera.position.set(p.x - 6.5 * ahead.x, p.y - 6.5 * ahead.y, p.z + 3.5);
    controls.update();
  }
  requestRender();
}
state.setView = setView;
viewButtons.forEach((b) => b.addEventListener('click', () => setView(b.dataset.view)));

function resize() {
  const w = Math.max(view.clientWidth, 1);
  const h = Math.max(view.clientHeight, 1);
  if (renderer) renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  droneCamera.aspect = w / h;
  if (isEpisode) {
    // The drone camera's horizontal field of view, whatever the window's shape.
    const halfH = THREE.MathUtils.degToRad(data.hfov_deg) / 2;
    droneCamera.fov = THREE.MathUtils.radToDeg(2 * Math.atan(Math.tan(halfH) / droneCamera.aspect));
  }
  droneCamera.updateProjectionMatrix();
  requestRender();
}
new ResizeObserver(resize).observe(view);

// ------------------------------------------------------------------ the depth panel

const depthCanvas = document.getElementById('depth');
const depthCtx = depthCanvas.getContext('2d');
let sheetPixels = null;
let sheetWidth = 0;
let depthImage = null;
let lut = null;
let shownDepth = -1;

function setupDepth() {
  if (!isEpisode) return Promise.resolve();
  const d = data.depth;
  depthCanvas.width = d.width;
  depthCanvas.height = d.height;
  depthImage = depthCtx.createImageData(d.width, d.height);
  lut = d.colormap;
  const bar = document.getElementById('colorbar');
  const barCtx = bar.getContext('2d');
  const barImage = barCtx.createImageData(256, 1);
  for (let i = 0; i < 256; i++) {
    barImage.data.set([...lut[i], 255], 4 * i);
  }
  barCtx.putImageData(barImage, 0, 0);
  document.getElementById('cb-far').textContent = `${data.max_range_m} m`;
  const img = new Image();
  img.src = `data:image/png;base64,${d.png}`;
  return img.decode().then(() => {
    const c = document.createElement('canvas');
    c.width = img.naturalWidth;
    c.height = img.naturalHeight;
    const g = c.getContext('2d', { willReadFrequently: true });
    g.drawImage(img, 0, 0);
    sheetWidth = c.width;
    sheetPixels = g.getImageData(0, 0, c.width, c.height).data;
    state.depthReady = true;
    shownDepth = -1;
  });
}

/** The quantised depth (0-255) of step k at (row, col), as the page decoded it. */
function depthValue(k, row, col) {
  if (!sheetPixels) return null;
  const d = data.depth;
  const r0 = Math.floor(k / d.columns) * d.height;
  const c0 = (k % d.columns) * d.width;
  return sheetPixels[4 * ((r0 + row) * sheetWidth + c0 + col)];
}
state.depthValue = depthValue;

function drawDepth(k) {
  if (!sheetPixels || shownDepth === k) return;
  const d = data.depth;
  const out = depthImage.data;
  for (let row = 0; row < d.height; row++) {
    for (let col = 0; col < d.width; col++) {
      const rgb = lut[depthValue(k, row, col)];
      const o = 4 * (row * d.width + col);
      out[o] = rgb[0];
      out[o + 1] = rgb[1];
      out[o + 2] = rgb[2];
      out[o + 3] = 255;
    }
  }
  depthCtx.putImageData(depthImage, 0, 0);
  shownDepth = k;
}

const readout = document.getElementById('depth-readout');
depthCanvas.addEventListener('mousemove', (event) => {
  const rect = depthCanvas.getBoundingClientRect();
  const col = Math.floor(((event.clientX - rect.left) / rect.width) * data.depth.width);
  const row = Math.floor(((event.clientY - rect.top) / rect.height) * data.depth.height);
  const v = depthValue(state.frame, row, col);
  if (v === null || v === undefined) return;
  const metres = (v / data.depth.levels) * data.max_range_m;
  readout.textContent = `row ${row}, column ${col}: ${metres.toFixed(2)} m` +
    (v === data.depth.levels ? ' (out of range)' : '');
});
depthCanvas.addEventListener('mouseleave', () => { readout.textContent = ''; });

// ------------------------------------------------------------------ the step table, timeline

const info = document.getElementById('info');
const fmt = (x, digits) => (x === null || x === undefined ? '-' : x.toFixed(digits));
const signed = (x, digits) => (x === null || x === undefined ? '-'
  : (x >= 0 ? '+' : '') + x.toFixed(digits));

function actionLabel(a) {
  if (a < 0) return '- (start)';
  const names = data.action_labels;
  return names && names[a] !== undefined ? `${a}: ${names[a]}` : String(a);
}

function showStep(k) {
  const s = data.steps;
  const p = s.positions[k];
  const rpy = s.rpy_deg[k];
  const rows = [
    ['step', `${k} / ${lastStep}`],
    ['time', `${(k * period).toFixed(1)} s`],
    ['action', actionLabel(s.actions[k])],
    ['reward', signed(s.rewards[k], 3)],
    ['return', signed(s.returns[k], 2)],
    ['position', `${fmt(p[0], 2)}, ${fmt(p[1], 2)} m`],
    ['height', `${fmt(p[2], 2)} m`],
    ['roll / pitch', `${signed(rpy[0], 1)}° / ${signed(rpy[1], 1)}°`],
    ['yaw', `${signed(rpy[2], 1)}°`],
    ['clearance', s.clearance_m[k] === null ? '-' : `${fmt(s.clearance_m[k], 2)} m`],
  ];
  if (k === lastStep && data.end_reason) rows.push(['end', data.end_reason]);
  info.replaceChildren(...rows.map(([name, value]) => {
    const tr = document.createElement('tr');
    const th = document.createElement('th');
    const td = document.createElement('td');
    th.textContent = name;
    td.textContent = value;
    tr.append(th, td);
    return tr;
  }));
}

const timeline = document.getElementById('timeline');
const CLEARANCE_CAP_M = 5;

function drawTimeline() {
  if (!isEpisode) return;
  const ratio = window.devicePixelRatio || 1;
  const w = Math.max(timeline.clientWidth, 10);
  const h = timeline.clientHeight || 54;
  if (timeline.width !== Math.round(w * ratio)) {
    timeline.width = Math.round(w * ratio);
    timeline.height = Math.round(h * ratio);
  }
  const g = timeline.getContext('2d');
  g.setTransform(ratio, 0, 0, ratio, 0, 0);
  g.clearRect(0, 0, w, h);
  const clear = data.steps.clearance_m;
  const x = (k) => (lastStep > 0 ? (k / lastStep) * (w - 1) : 0);
  const y = (m) => h - 4 - (Math.min(m, CLEARANCE_CAP_M) / CLEARANCE_CAP_M) * (h - 16);
  g.fillStyle = '#f0f2f5';
  g.fillRect(0, 0, w, h);
  g.strokeStyle = '#d0d4da';
  g.beginPath();
  g.moveTo(0, y(1));
  g.lineTo(w, y(1));
  g.stroke();
  g.strokeStyle = '#2b6f8f';
  g.lineWidth = 1.5;
  g.beginPath();
  let started = false;
  let minK = -1;
  clear.forEach((m, k) => {
    if (m === null) { started = false; return; }
    if (minK < 0 || m < clear[minK]) minK = k;
    if (started) g.lineTo(x(k), y(m)); else g.moveTo(x(k), y(m));
    started = true;
  });
  g.stroke();
  g.fillStyle = '#667080';
  g.font = '11px system-ui, sans-serif';
  g.textBaseline = 'top';
  let caption = `clearance to the nearest obstacle (0-${CLEARANCE_CAP_M} m; line at 1 m)`;
  if (minK >= 0) {
    caption += `; closest ${clear[minK].toFixed(2)} m at step ${minK}`;
    g.fillStyle = '#d62728';
    g.beginPath();
    g.arc(x(minK), y(clear[minK]), 3.5, 0, 2 * Math.PI);
    g.fill();
    g.fillStyle = '#667080';
  }
  g.fillText(caption, 4, 2);
  g.strokeStyle = '#1d2127';
  g.lineWidth = 1;
  g.beginPath();
  g.moveTo(x(state.frame) + 0.5, 0);
  g.lineTo(x(state.frame) + 0.5, h);
  g.stroke();
}

function timelineSeek(event) {
  const rect = timeline.getBoundingClientRect();
  const f = (event.clientX - rect.left) / rect.width;
  seek(Math.round(Math.min(Math.max(f, 0), 1) * lastStep));
}
timeline.addEventListener('mousedown', (event) => {
  timelineSeek(event);
  const move = (e) => timelineSeek(e);
  window.addEventListener('mousemove', move);
  window.addEventListener('mouseup', () => window.removeEventListener('mousemove', move),
    { once: true });
});
new ResizeObserver(drawTimeline).observe(timeline);

// ------------------------------------------------------------------ playback

const playButton = document.getElementById('play');
const scrub = document.getElementById('scrub');
const clock = document.getElementById('clock');
const speedSelect = document.getElementById('speed');
scrub.max = String(lastStep);
let playhead = 0; // in steps (episode) or seconds / period (arena); fractional
let shownStep = -1;
const interpolated = new THREE.Vector3();
const attitude = new THREE.Quaternion();

function applyPlayhead() {
  const t = playhead * period;
  state.time_s = t;
  placeMovers(t);
  if (isEpisode) {
    const k = Math.min(Math.floor(playhead), lastStep);
    const f = k < lastStep ? playhead - k : 0;
    const j = Math.min(k + 1, lastStep);
    interpolated.lerpVectors(positions[k], positions[j], f);
    attitude.slerpQuaternions(quats[k], quats[j], f);
    drone.position.copy(interpolated);
    drone.quaternion.copy(attitude);
    if (trail) {
      trail.geometry.setDrawRange(0, k * TRAIL_SIDES * 6);
    }
    if (state.view === 'follow') {
      const delta = interpolated.clone().sub(controls.target);
      controls.target.add(delta);
      camera.position.add(delta);
      controls.update();
    }
    if (k !== shownStep) {
      shownStep = k;
      state.frame = k;
      scrub.value = String(k);
      showStep(k);
      drawTimeline();
    }
    drawDepth(k);
    clock.textContent = `step ${k} / ${lastStep}   ${t.toFixed(1)} s`;
  } else {
    clock.textContent = `${t.toFixed(1)} s`;
  }
  requestRender();
}

function setPlaying(on) {
  if (on && isEpisode && playhead >= lastStep) playhead = 0;
  state.playing = on;
  playButton.innerHTML = on ? '&#10074;&#10074; Pause' : '&#9654; Play';
  lastTick = null;
}

function seek(k) {
  playhead = Math.min(Math.max(k, 0), lastStep);
  applyPlayhead();
}
state.play = () => setPlaying(true);
state.pause = () => setPlaying(false);
state.seek = (k) => seek(k);
state.dronePose = () => ({
  position: drone.position.toArray(),
  quaternion: [drone.quaternion.w, drone.quaternion.x, drone.quaternion.y, drone.quaternion.z],
});
state.moverPositions = () => moving.map((m) => m.mesh.position.toArray());
state.setSpeed = (x) => {
  state.speed = x;
  speedSelect.value = String(x);
};

playButton.addEventListener('click', () => setPlaying(!state.playing));
document.getElementById('step-back').addEventListener('click', () => {
  setPlaying(false);
  seek(Math.ceil(playhead) - 1);
});
document.getElementById('step-fwd').addEventListener('click', () => {
  setPlaying(false);
  seek(Math.floor(playhead) + 1);
});
scrub.addEventListener('input', () => seek(Number(scrub.value)));
speedSelect.addEventListener('change', () => { state.speed = Number(speedSelect.value); });

const speeds = [...speedSelect.options].map((o) => Number(o.value));
window.addEventListener('keydown', (event) => {
  if (event.target instanceof HTMLSelectElement || event.altKey || event.ctrlKey || event.metaKey) {
    return;
  }
  const key = event.key;
  const nudgeSpeed = (dir) => {
    const i = Math.min(Math.max(speeds.indexOf(state.speed) + dir, 0), speeds.length - 1);
    state.setSpeed(speeds[i]);
  };
  if (key === ' ') setPlaying(!state.playing);
  else if (key === 'ArrowRight' && isEpisode) { setPlaying(false); seek(Math.floor(playhead) + 1); }
  else if (key === 'ArrowLeft' && isEpisode) { setPlaying(false); seek(Math.ceil(playhead) - 1); }
  else if (key === 'Home') { setPlaying(false); seek(0); }
  else if (key === 'End' && isEpisode) { setPlaying(false); seek(lastStep); }
  else if (key === '+' || key === '=') nudgeSpeed(1);
  else if (key === '-') nudgeSpeed(-1);
  else if (key === 'o' || key === 'O') setView('overview');
  else if ((key === 'f' || key === 'F') && isEpisode) setView('follow');
  else if ((key === 'c' || key === 'C') && isEpisode) setView('drone');
  else if (key === 't' || key === 'T') setView('top');
  else return;
  event.preventDefault();
});

// ------------------------------------------------------------------ toggles

function setDroneScale(x) {
  drone.userData.model.scale.setScalar(x);
  const select = document.getElementById('drone-scale');
  if (![...select.options].some((o) => Number(o.value) === x)) {
    select.add(new Option(`${x}x`, String(x)));
  }
  select.value = String(x);
  requestRender();
}

function bindToggle(id, apply) {
  const box = document.getElementById(id);
  box.addEventListener('change', () => { apply(box.checked); requestRender(); });
}
bindToggle('show-labels', (on) => { labels.visible = on; });
if (isEpisode) {
  bindToggle('show-trail', (on) => { if (trail) trail.visible = on; });
  bindToggle('show-path', (on) => { if (wholePath) wholePath.visible = on; });
  bindToggle('show-frustum', (on) => { drone.userData.frustum.visible = on; });
  document.getElementById('drone-scale').addEventListener('change', (event) => {
    setDroneScale(Number(event.target.value));
  });
}

// ------------------------------------------------------------------ side panel, zones

document.getElementById('title').textContent = isEpisode
  ? `Episode${data.zone ? `, zone ${data.zone}` : ''}`
  : `Arena ${data.name}`;
document.getElementById('subtitle').textContent = isEpisode
  ? `${state.steps} steps of ${period} s` + (data.end_reason ? `, ended: ${data.end_reason}` : '') +
    (data.attitude_recorded ? '' : '; attitude not recorded (shown level)')
  : data.description || '';

if (!isEpisode) {
  const list = document.getElementById('zones');
  data.zones.forEach((z) => {
    const button = document.createElement('button');
    const name = document.createElement('strong');
    name.textContent = `Zone ${z.name}`;
    const detail = document.createElement('small');
    const goals = z.goals.length === 1 ? '1 goal' : `${z.goals.length} goals`;
    detail.textContent = ` ${z.description} [${z.obstacles} obstacles, ${z.moving} moving, ` +
      `${goals}, ${z.checkpoints.length} checkpoints]`;
    button.append(name, detail);
    button.addEventListener('click', () => {
      setView('overview');
      fit(scenes[z.scene].bounds, false);
      requestRender();
    });
    list.append(button);
  });
}

// ------------------------------------------------------------------ the loop

let lastTick = null;

function frameLoop(now) {
  if (state.playing) {
    if (lastTick !== null) {
      playhead += ((now - lastTick) / 1000) * state.speed / period;
      if (isEpisode && playhead >= lastStep) {
        playhead = lastStep;
        setPlaying(false);
      }
      applyPlayhead();
    }
    lastTick = now;
  }
  if (needsRender) renderNow();
  requestAnimationFrame(frameLoop);
}

function renderNow() {
  needsRender = false;
  if (!renderer) return;
  if (state.view === 'drone' && drone) {
    droneCamera.position.copy(drone.position);
    droneCamera.quaternion.copy(drone.quaternion).multiply(CAMERA_IN_BODY);
    drone.visible = false;
    renderer.render(scene, droneCamera);
    drone.visible = true;
  } else {
    renderer.render(scene, camera);
  }
  state.renders += 1;
}

// Options in the address's fragment: #step=120&view=follow&speed=2&play
function hashOptions() {
  const options = {};
  for (const part of window.location.hash.replace(/^#/, '').split('&')) {
    if (!part) continue;
    const [key, value] = part.split('=');
    options[decodeURIComponent(key)] = value === undefined ? true : decodeURIComponent(value);
  }
  return options;
}

resize();
setupDepth()
  .catch((err) => { state.error = `depth frames: ${err.message || err}`; })
  .finally(() => {
    const options = hashOptions();
    if (options.step !== undefined && isEpisode) playhead = Number(options.step) || 0;
    if (options.t !== undefined) playhead = (Number(options.t) || 0) / period;
    if (options.speed !== undefined) state.setSpeed(Number(options.speed) || 1);
    if (isEpisode) playhead = Math.min(Math.max(playhead, 0), lastStep);
    if (options.scale !== undefined && drone) setDroneScale(Number(options.scale) || 1);
    shownStep = -1;
    applyPlayhead();
    setView(['overview', 'follow', 'drone', 'top'].includes(options.view) ? options.view
      : 'overview');
    if (options.play) setPlaying(true);
    renderNow(); // at once, not at the next animation frame: a screenshot may come first
    state.ready = true;
    requestAnimationFrame(frameLoop);
  });
