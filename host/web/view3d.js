// The 3-D view: floor grid, a skeleton per actor as bones and joints, sensors coloured by their
// state, orbit with the mouse, the camera following the selected actor. Draws whatever
// state.js's skeleton() gives; knows nothing of messages.
import * as THREE from "three";
import { OrbitControls } from "./vendor/OrbitControls.js";

const COLOURS = { ok: 0x3fb950, warn: 0xd29922, bad: 0xf85149, off: 0x8b949e };
// the actors' bones, in turn (the first is the single suit's)
const BONE_COLOURS = [0xc9d1d9, 0xf0883e, 0xbc8cff, 0x39c5cf, 0xdb61a2, 0xe3b341];

// Each bone is a line from its parent's joint to its child's.
function fillBones(geometry, skel) {
  const pos = geometry.attributes.position.array;
  skel.bones.forEach(([p, c], k) => {
    pos.set(skel.joints[p], k * 6);
    pos.set(skel.joints[c], k * 6 + 3);
  });
  geometry.attributes.position.needsUpdate = true;
  geometry.computeBoundingSphere();
}

function lines(count, material) {
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(count * 6), 3));
  return new THREE.LineSegments(g, material);
}

// The actor's name above its head (a canvas texture: no image to fetch).
function label(text, colour) {
  const canvas = document.createElement("canvas");
  canvas.width = 256;
  canvas.height = 64;
  const ctx = canvas.getContext("2d");
  ctx.font = "36px sans-serif";
  ctx.fillStyle = `#${colour.toString(16).padStart(6, "0")}`;
  ctx.textAlign = "center";
  ctx.fillText(text, 128, 44);
  const sprite = new THREE.Sprite(new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(canvas) }));
  sprite.scale.set(0.6, 0.15, 1);
  return sprite;
}

// One actor: bones, joints, sensor marks, its ground truth's bones when there is one.
class Figure {
  constructor(scene, name, index, count, boneCount, sensorSegments) {
    this.scene = scene;
    this.colour = BONE_COLOURS[index % BONE_COLOURS.length];
    this.bones = lines(boneCount, new THREE.LineBasicMaterial({ color: this.colour }));
    scene.add(this.bones);
    const ball = new THREE.SphereGeometry(0.025, 12, 8);
    this.joints = Array.from({ length: count }, () => {
      const m = new THREE.Mesh(ball, new THREE.MeshStandardMaterial({ color: 0x8b949e }));
      scene.add(m);
      return m;
    });
    const box = new THREE.BoxGeometry(0.05, 0.05, 0.05);
    this.sensorSegments = sensorSegments;
    this.sensorMarks = sensorSegments.map(() => {
      const m = new THREE.Mesh(box, new THREE.MeshStandardMaterial({ color: COLOURS.off }));
      scene.add(m);
      return m;
    });
    this.label = name ? label(name, this.colour) : null;
    if (this.label) scene.add(this.label);
    this.ghost = null;
    this.jointsSeen = null;
    this.ghostSeen = null;
  }

  update(skel, rows) {
    fillBones(this.bones.geometry, skel);
    skel.joints.forEach((j, i) => this.joints[i].position.set(j[0], j[1], j[2]));
    this.sensorMarks.forEach((m, s) => {
      // half way down the sensor's segment, as the suit's straps sit
      const seg = this.sensorSegments[s];
      const child = skel.bones.find(([p]) => p === seg);
      const a = skel.joints[seg];
      const b = child ? skel.joints[child[1]] : a;
      m.position.set((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, (a[2] + b[2]) / 2);
      const row = rows[s];
      m.material.color.setHex(COLOURS[row ? row.level : "off"]);
    });
    if (this.label) {
      const top = skel.joints.reduce((hi, j) => (j[1] > hi[1] ? j : hi), skel.joints[0]);
      this.label.position.set(top[0], top[1] + 0.25, top[2]);
    }
    this.jointsSeen = skel.joints;
  }

  updateGhost(skel, visible) {
    if (!this.ghost) {
      this.ghost = lines(skel.bones.length, new THREE.LineBasicMaterial({
        color: 0x58a6ff, transparent: true, opacity: 0.55 }));
      this.scene.add(this.ghost);
    }
    fillBones(this.ghost.geometry, skel);
    this.ghost.visible = visible;
    this.ghostSeen = skel.joints;
  }
}

export class SkeletonView {
  constructor(canvas) {
    // no antialiasing, one pixel per CSS pixel: a laptop's integrated GPU (or a software
    // renderer) draws a frame in a few ms, and the page keeps up with 60-120 poses a second
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x0d1117);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.05, 100);
    this.camera.position.set(2.2, 1.6, 3.2);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.set(0, 0.9, 0);
    this.controls.update();
    this.scene.add(new THREE.GridHelper(10, 20, 0x30363d, 0x21262d));
    this.scene.add(new THREE.AxesHelper(0.3));
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x222222, 2.0));
    this.figures = new Map(); // actor name -> Figure ("" for a daemon's one suit)
    this.showGhost = true;
    this.frames = 0; // frames drawn (the page's frame rate)
    this.jointsSeen = null; // the followed actor's joints last drawn, for tests: they must change
    this.ghostSeen = null;
    this.followed = null; // the followed actor and its pelvis position
  }

  figure(name, skel, sensorSegments) {
    let f = this.figures.get(name);
    if (!f) {
      f = new Figure(this.scene, name, this.figures.size, skel.joints.length, skel.bones.length,
        sensorSegments);
      this.figures.set(name, f);
    }
    return f;
  }

  // Draw an actor's newest pose; follow: the camera keeps its place relative to this actor's
  // pelvis (the selected actor), and moves to it when the selection changes.
  update(skel, rows, sensorSegments, name = "", follow = true) {
    if (!skel) return;
    const f = this.figure(name, skel, sensorSegments);
    f.update(skel, rows);
    if (!follow) return;
    const root = skel.joints[0];
    if (this.followed && this.followed.name === name) {
      const dx = root[0] - this.followed.at[0], dz = root[2] - this.followed.at[2];
      this.camera.position.x += dx;
      this.camera.position.z += dz;
      this.controls.target.x += dx;
      this.controls.target.z += dz;
    } else {
      this.controls.target.set(root[0], 0.9, root[2]);
      this.camera.position.set(root[0] + 2.2, 1.6, root[2] + 3.2);
    }
    this.followed = { name, at: [root[0], root[1], root[2]] };
    this.jointsSeen = skel.joints;
  }

  updateGhost(skel, name = "", follow = true) {
    if (!skel) return;
    const f = this.figures.get(name);
    if (!f) return; // drawn beside its actor, once the actor is
    f.updateGhost(skel, this.showGhost);
    if (follow) this.ghostSeen = skel.joints;
  }

  setGhostVisible(visible) {
    this.showGhost = visible;
    for (const f of this.figures.values()) if (f.ghost) f.ghost.visible = visible;
  }

  // Draw a frame (every animation frame: the camera moves smoothly between poses too).
  render() {
    const canvas = this.renderer.domElement;
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.floor(w * this.renderer.getPixelRatio()) ||
        canvas.height !== Math.floor(h * this.renderer.getPixelRatio())) {
      this.renderer.setSize(w, h, false);
      this.camera.aspect = w / Math.max(h, 1);
      this.camera.updateProjectionMatrix();
    }
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
    this.frames += 1;
  }
}
