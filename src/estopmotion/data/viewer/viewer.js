// report.html's 3D viewer: the animation's GLB (embedded) in three.js, a frame slider, play/pause.
// The three.js modules are embedded (vendored, unmodified, in picker/static/vendor/), gzip-
// compressed in base64 like the GLB; a file:// page cannot import files, so each becomes a
// blob: module whose import specifiers point at the blobs of its dependencies.  Nothing is
// fetched from the network.
const text = (id) => document.getElementById(id).textContent;
async function unpack(id) {  // base64 -> gzip -> bytes, by the browser's own DecompressionStream
  const packed = Uint8Array.from(atob(text(id).trim()), (c) => c.charCodeAt(0));
  const stream = new Blob([packed]).stream().pipeThrough(new DecompressionStream("gzip"));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}
const sources = {};
const blobUrl = (code) => URL.createObjectURL(new Blob([code], { type: "text/javascript" }));
function link(id, deps) {
  let code = sources[id];
  for (const [spec, url] of Object.entries(deps)) code = code.split(`'${spec}'`).join(JSON.stringify(url));
  return blobUrl(code);
}
const status = document.getElementById("esm-viewer-status");
try {
  const ids = ["esm-three-core", "esm-three", "esm-three-bgu", "esm-three-sku", "esm-three-gltf", "esm-three-orbit"];
  const decoder = new TextDecoder();
  for (const id of ids) sources[id] = decoder.decode(await unpack(id));
  const core = link("esm-three-core", {});
  const three = link("esm-three", { "./three.core.js": core });
  const bgu = link("esm-three-bgu", { three });
  const sku = link("esm-three-sku", { three });
  const gltf = link("esm-three-gltf", { three, "../utils/BufferGeometryUtils.js": bgu, "../utils/SkeletonUtils.js": sku });
  const orbit = link("esm-three-orbit", { three });
  const THREE = await import(three);
  const { GLTFLoader } = await import(gltf);
  const { OrbitControls } = await import(orbit);

  const bytes = await unpack("esm-glb");
  const model = await new GLTFLoader().parseAsync(bytes.buffer, "");
  const extras = (model.parser.json.scenes || [{}])[0].extras || model.parser.json.asset.extras || {};
  const fps = Number(extras.fps || 12), hold = Number(extras.hold || 1);
  let mesh = null;
  model.scene.traverse((o) => { if (o.isMesh && !mesh) mesh = o; });
  const k = mesh.morphTargetInfluences.length;

  const canvas = document.getElementById("esm-viewer-canvas");
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf4f1ec);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x666666, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 2.0);
  sun.position.set(1, 2, 3);
  scene.add(sun);
  scene.add(model.scene);
  const box = new THREE.Box3().setFromObject(mesh);
  const size = box.getSize(new THREE.Vector3()).length() || 1;
  const center = box.getCenter(new THREE.Vector3());
  const camera = new THREE.PerspectiveCamera(35, 1, size / 100, size * 100);
  camera.position.copy(center).add(new THREE.Vector3(0.75, 0.35, 0.9).multiplyScalar(size * 1.0));
  const controls = new OrbitControls(camera, canvas);
  controls.target.copy(center);
  controls.update();

  const slider = document.getElementById("esm-frame");
  const label = document.getElementById("esm-frame-label");
  const play = document.getElementById("esm-play");
  slider.max = String(k - 1);
  const mixer = new THREE.AnimationMixer(model.scene);
  const clip = model.animations[0];
  const action = clip ? mixer.clipAction(clip) : null;
  if (action) action.play();
  let playing = false, current = 0, last = null;

  let show = function (i) {  // frame i exactly: the GLB's own animation at key time i * hold / fps
    current = Math.max(0, Math.min(k - 1, Math.round(i)));
    if (action) mixer.setTime(current * hold / fps + 1e-6);
    else mesh.morphTargetInfluences.forEach((_, j, w) => { w[j] = j === current ? 1 : 0; });
    slider.value = String(current);
    label.textContent = `frame ${current + 1} / ${k}`;
  };
  function resize() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.floor(w * renderer.getPixelRatio()) || canvas.height !== Math.floor(h * renderer.getPixelRatio())) {
      renderer.setSize(w, h, false);
      camera.aspect = w / h;
      camera.updateProjectionMatrix();
    }
  }
  function tick(t) {
    if (playing && action) {
      const dt = last === null ? 0 : (t - last) / 1000;
      mixer.update(dt);
      current = Math.floor((action.time * fps) / hold + 1e-6) % k;
      slider.value = String(current);
      label.textContent = `frame ${current + 1} / ${k}`;
      paintFit();
    }
    last = t;
    resize();
    renderer.render(scene, camera);
    requestAnimationFrame(tick);
  }
  slider.addEventListener("input", () => { playing = false; play.textContent = "Play"; show(Number(slider.value)); });
  play.addEventListener("click", () => {
    playing = !playing;
    play.textContent = playing ? "Pause" : "Play";
    if (playing) mixer.setTime(current * hold / fps + 1e-6);
  });
  // fit map (when the key poses carry one): colours of the last key pose at or before the frame shown
  const fits = JSON.parse(text("esm-fit-data") || "[]").map((f) => ({
    frame: f.frame, name: f.name,
    rgb: Float32Array.from(atob(f.rgb), (c) => c.charCodeAt(0) / 255),
  }));
  const fitBox = document.getElementById("esm-fit");
  const fitLabel = document.getElementById("esm-fit-label");
  const texMap = mesh.material.map;
  let fitOn = false;
  function fitFor(i) {
    let f = fits[0];
    for (const g of fits) if (g.frame <= i) f = g;
    return f;
  }
  function paintFit() {
    if (!fitOn || !fits.length) return;
    const f = fitFor(current);
    mesh.geometry.setAttribute("color", new THREE.BufferAttribute(f.rgb, 3));
    if (fitLabel) fitLabel.textContent = `(pose ${f.name})`;
  }
  function setFit(on) {
    fitOn = Boolean(on) && fits.length > 0;
    mesh.material.vertexColors = fitOn;
    mesh.material.map = fitOn ? null : texMap;
    mesh.material.needsUpdate = true;
    if (fitOn) paintFit();
    else if (fitLabel) fitLabel.textContent = "";
    if (fitBox) fitBox.checked = fitOn;
  }
  if (fitBox) fitBox.addEventListener("change", () => setFit(fitBox.checked));
  const showFrame = show;
  show = (i) => { showFrame(i); paintFit(); };
  show(0);
  requestAnimationFrame(tick);
  status.textContent = `${k} frames at ${fps} fps, ${hold === 1 ? "on ones" : hold === 2 ? "on twos" : `held ${hold}`}; drag to turn, scroll to zoom.`;
  // for tests and the curious: the frame shown and any vertex as it is drawn (morphs applied)
  window.estopmotionViewer = {
    ready: true, frames: k, fps, hold,
    frame: () => current,
    show: (i) => show(i),
    fitMaps: fits.length,
    fitMap: (on) => setFit(on),
    fitShown: () => fitOn,
    color: (j) => { const c = mesh.geometry.getAttribute("color"); return fitOn && c ? [c.getX(j), c.getY(j), c.getZ(j)] : null; },
    vertex: (j) => mesh.getVertexPosition(j, new THREE.Vector3()).toArray(),
    render: () => renderer.render(scene, camera),
  };
} catch (err) {
  status.textContent = `The 3D viewer could not start here (${err && err.message ? err.message : err}).`;
  window.estopmotionViewer = { ready: false, error: String(err) };
}
