// The 3-D view: floor grid, the skeleton as bones and joints, sensors coloured by their state,
// orbit with the mouse. Draws whatever state.js's skeleton() gives; knows nothing of messages.
import * as THREE from "three";
import { OrbitControls } from "./vendor/OrbitControls.js";

const COLOURS = { ok: 0x3fb950, warn: 0xd29922, bad: 0xf85149, off: 0x8b949e };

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
    this.bones = null;
    this.ghost = null; // the ground truth's bones, when the daemon runs against the emulator
    this.showGhost = true;
    this.ghostSeen = null;
    this.joints = [];
    this.sensorMarks = [];
    this.frames = 0; // frames drawn (the page's frame rate)
    this.jointsSeen = null; // the joint positions last drawn, for tests: they must change
    this.followed = null; // the pelvis position the camera follows
  }

  build(count, sensorSegments) {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(count * 2 * 3), 3));
    this.bones = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: 0xc9d1d9 }));
    this.scene.add(this.bones);
    const ball = new THREE.SphereGeometry(0.025, 12, 8);
    for (let i = 0; i < count; i++) {
      const m = new THREE.Mesh(ball, new THREE.MeshStandardMaterial({ color: 0x8b949e }));
      this.joints.push(m);
      this.scene.add(m);
    }
    const box = new THREE.BoxGeometry(0.05, 0.05, 0.05);
    this.sensorMarks = sensorSegments.map(() => {
      const m = new THREE.Mesh(box, new THREE.MeshStandardMaterial({ color: COLOURS.off }));
      this.scene.add(m);
      return m;
    });
    this.sensorSegments = sensorSegments;
  }

  update(skel, rows, sensorSegments) {
    if (!skel) return;
    if (!this.bones) this.build(skel.joints.length, sensorSegments);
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
    // follow the body over the floor: the camera keeps its place relative to the pelvis
    const root = skel.joints[0];
    if (this.followed) {
      const dx = root[0] - this.followed[0], dz = root[2] - this.followed[2];
      this.camera.position.x += dx;
      this.camera.position.z += dz;
      this.controls.target.x += dx;
      this.controls.target.z += dz;
    } else {
      this.controls.target.set(root[0], 0.9, root[2]);
      this.camera.position.set(root[0] + 2.2, 1.6, root[2] + 3.2);
    }
    this.followed = [root[0], root[1], root[2]];
    this.jointsSeen = skel.joints;
  }

  // Draw a frame (every animation frame: the camera moves smoothly between poses too).
  updateGhost(skel) {
    if (!skel) return;
    if (!this.ghost) {
      const g = new THREE.BufferGeometry();
      g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(skel.bones.length * 6), 3));
      this.ghost = new THREE.LineSegments(g, new THREE.LineBasicMaterial({
        color: 0x58a6ff, transparent: true, opacity: 0.55 }));
      this.scene.add(this.ghost);
    }
    fillBones(this.ghost.geometry, skel);
    this.ghost.visible = this.showGhost;
    this.ghostSeen = skel.joints;
  }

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
