// motionfix report: 3D playback of the before / after (/ ground truth) skeletons, overlaid, on a <canvas>.
// Plain JavaScript, no libraries. Data: the JSON in <script id="motion-data" type="application/json">:
//   {fps, frames, points: [names], parents: [index or -1], tracks: [{name, label, color, positions: flat ints (mm),
//    T*P*3}], contacts: {points: [point index], mask: flat 0/1 T*C} | null, ground: {point: [3], normal: [3]}}
// Controls: play/pause (space), step (arrows, buttons), scrub slider, speed, track toggles, drag to orbit, wheel to zoom,
// "follow" root; clicking a time plot seeks there.
// ?autoplay in the page URL starts playback on load. window.motionfixPlayer exposes the state (used by tests).
(function () {
  "use strict";
  var el = document.getElementById("motion-data");
  var canvas = document.getElementById("player-canvas");
  if (!el || !canvas) { return; }
  var data = JSON.parse(el.textContent);
  var ctx = canvas.getContext("2d");
  var T = data.frames, P = data.points.length;
  var ui = {
    play: document.getElementById("player-play"),
    scrub: document.getElementById("player-scrub"),
    speed: document.getElementById("player-speed"),
    follow: document.getElementById("player-follow"),
    readout: document.getElementById("player-readout"),
    toggles: document.getElementById("player-tracks")
  };
  var state = {
    frame: 0, playing: false, speed: 1.0, yaw: 0.9, pitch: 0.25, dist: 3.3, follow: true,
    visible: data.tracks.map(function () { return true; }), framesDrawn: 0, lastTime: null, acc: 0
  };
  window.motionfixPlayer = state;

  function pos(track, f, p) {
    var a = track.positions, i = (f * P + p) * 3;
    return [a[i] / 1000, a[i + 1] / 1000, a[i + 2] / 1000];
  }

  // clip centre (for the camera target when not following the root)
  var centre = [0, 0, 0];
  (function () {
    var tr = data.tracks[data.tracks.length - 1], n = 0;
    for (var f = 0; f < T; f += Math.max(1, Math.floor(T / 50))) {
      var r = pos(tr, f, 0); centre[0] += r[0]; centre[1] += r[1]; centre[2] += r[2]; n++;
    }
    centre = centre.map(function (v) { return v / n; });
  })();

  function groundY(x, z) {
    var g = data.ground, n = g.normal;
    if (Math.abs(n[1]) < 1e-6) { return g.point[1]; }
    return g.point[1] - (n[0] * (x - g.point[0]) + n[2] * (z - g.point[2])) / n[1];
  }

  function camera(target) {
    var cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
    var fwd = [-cp * Math.sin(state.yaw), -sp, -cp * Math.cos(state.yaw)];  // eye looks along fwd
    var eye = [target[0] - fwd[0] * state.dist, target[1] - fwd[1] * state.dist, target[2] - fwd[2] * state.dist];
    var right = [-fwd[2], 0, fwd[0]];  // fwd x world up (+y)
    var rn = Math.hypot(right[0], right[2]) || 1;
    right = [right[0] / rn, 0, right[2] / rn];
    var up = [right[1] * fwd[2] - right[2] * fwd[1], right[2] * fwd[0] - right[0] * fwd[2],
              right[0] * fwd[1] - right[1] * fwd[0]];  // right x fwd
    var w = canvas.width, h = canvas.height, focal = 0.9 * Math.min(w, h) * 1.4;
    return function (p) {
      var v = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
      var z = v[0] * fwd[0] + v[1] * fwd[1] + v[2] * fwd[2];
      if (z < 0.05) { return null; }
      var x = v[0] * right[0] + v[1] * right[1] + v[2] * right[2];
      var y = v[0] * up[0] + v[1] * up[1] + v[2] * up[2];
      return [w / 2 + focal * x / z, h / 2 - focal * y / z, z];
    };
  }

  function line(proj, a, b) {
    var pa = proj(a), pb = proj(b);
    if (!pa || !pb) { return; }
    ctx.beginPath(); ctx.moveTo(pa[0], pa[1]); ctx.lineTo(pb[0], pb[1]); ctx.stroke();
  }

  function drawGround(proj, target) {
    var step = 0.5, half = 4, cx = Math.round(target[0] / step) * step, cz = Math.round(target[2] / step) * step;
    ctx.lineWidth = 1;
    for (var i = -half / step; i <= half / step; i++) {
      ctx.strokeStyle = i === 0 ? "rgba(120,130,150,0.55)" : "rgba(120,130,150,0.22)";
      var x = cx + i * step, z = cz + i * step;
      line(proj, [x, groundY(x, cz - half), cz - half], [x, groundY(x, cz + half), cz + half]);
      line(proj, [cx - half, groundY(cx - half, z), z], [cx + half, groundY(cx + half, z), z]);
    }
  }

  function contactAt(f, p) {
    var c = data.contacts;
    if (!c) { return false; }
    var k = c.points.indexOf(p);
    return k >= 0 && c.mask[f * c.points.length + k] === 1;
  }

  function draw() {
    var f = state.frame;
    var w = canvas.clientWidth, h = canvas.clientHeight, dpr = window.devicePixelRatio || 1;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
    }
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#f7f8fb"; ctx.fillRect(0, 0, canvas.width, canvas.height);
    var lastTrack = data.tracks[data.tracks.length - 1];
    var target = state.follow ? pos(lastTrack, f, 0) : centre.slice();
    target[1] = groundY(target[0], target[2]) + 0.8;
    var proj = camera(target);
    drawGround(proj, target);
    data.tracks.forEach(function (tr, ti) {
      if (!state.visible[ti]) { return; }
      // shadow on the ground
      ctx.strokeStyle = "rgba(0,0,0,0.08)"; ctx.lineWidth = 5 * dpr; ctx.lineCap = "round";
      for (var p = 1; p < P; p++) {
        var a = pos(tr, f, p), b = pos(tr, f, data.parents[p]);
        line(proj, [a[0], groundY(a[0], a[2]), a[2]], [b[0], groundY(b[0], b[2]), b[2]]);
      }
      ctx.strokeStyle = tr.color; ctx.lineWidth = 3.2 * dpr; ctx.globalAlpha = tr.alpha || 1.0;
      for (p = 1; p < P; p++) { line(proj, pos(tr, f, p), pos(tr, f, data.parents[p])); }
      for (p = 0; p < P; p++) {
        var s = proj(pos(tr, f, p));
        if (!s) { continue; }
        var isHead = data.points[p].indexOf("neck_tip") === 0;
        var r = (isHead ? 0.09 : 0.022) * canvas.height * 1.3 / s[2];
        ctx.beginPath(); ctx.arc(s[0], s[1], Math.max(r, 1.5), 0, 2 * Math.PI);
        ctx.fillStyle = tr.color; ctx.fill();
        if (ti === data.tracks.length - 1 && contactAt(f, p)) {
          ctx.beginPath(); ctx.arc(s[0], s[1], Math.max(r, 1.5) + 3 * dpr, 0, 2 * Math.PI);
          ctx.strokeStyle = "#2ca02c"; ctx.lineWidth = 2 * dpr; ctx.stroke();
          ctx.strokeStyle = tr.color; ctx.lineWidth = 3.2 * dpr;
        }
      }
      ctx.globalAlpha = 1.0;
    });
    ctx.fillStyle = "#445"; ctx.font = (12 * dpr) + "px sans-serif";
    ctx.fillText("drag to orbit, wheel to zoom, space to play, arrows to step", 10 * dpr, canvas.height - 10 * dpr);
    ui.scrub.value = String(f);
    ui.readout.textContent = "frame " + (f + 1) + " / " + T + "  (" + (f / data.fps).toFixed(2) + " s)";
    canvas.setAttribute("data-frame", String(f));
    moveCursors(f / data.fps);
    state.framesDrawn++;
  }

  // time plots: a cursor line at the current frame; a click seeks there
  var timePlots = Array.prototype.slice.call(document.querySelectorAll("svg.time-plot"));
  function plotMap(svg) {
    var d = svg.dataset;
    return { x0: parseFloat(d.x0), x1: parseFloat(d.x1), p0: parseFloat(d.px0), p1: parseFloat(d.px1) };
  }
  function moveCursors(t) {
    timePlots.forEach(function (svg) {
      var m = plotMap(svg), line = svg.querySelector("line.cursor");
      if (!line || !(m.x1 > m.x0)) { return; }
      var x = m.p0 + (Math.min(Math.max(t, m.x0), m.x1) - m.x0) / (m.x1 - m.x0) * (m.p1 - m.p0);
      line.setAttribute("x1", x.toFixed(1)); line.setAttribute("x2", x.toFixed(1));
    });
  }
  timePlots.forEach(function (svg) {
    svg.addEventListener("click", function (e) {
      var m = plotMap(svg), box = svg.getBoundingClientRect(), vb = svg.viewBox.baseVal;
      var px = (e.clientX - box.left) / box.width * vb.width;
      if (px < m.p0 || px > m.p1) { return; }
      var t = m.x0 + (px - m.p0) / (m.p1 - m.p0) * (m.x1 - m.x0);
      state.frame = Math.max(0, Math.min(T - 1, Math.round(t * data.fps))); draw();
    });
  });

  function tick(now) {
    if (state.playing) {
      if (state.lastTime !== null) {
        state.acc += (now - state.lastTime) / 1000 * data.fps * state.speed;
        var adv = Math.floor(state.acc);
        if (adv > 0) { state.acc -= adv; state.frame = (state.frame + adv) % T; draw(); }
      }
      state.lastTime = now;
      window.requestAnimationFrame(tick);
    }
  }

  function setPlaying(on) {
    state.playing = on && T > 1;
    ui.play.textContent = state.playing ? "\u275a\u275a pause" : "\u25b6 play";
    ui.play.setAttribute("aria-pressed", state.playing ? "true" : "false");
    state.lastTime = null;
    if (state.playing) { window.requestAnimationFrame(tick); }
  }

  ui.scrub.max = String(T - 1);
  ui.scrub.addEventListener("input", function () { state.frame = parseInt(ui.scrub.value, 10) || 0; draw(); });
  ui.play.addEventListener("click", function () { setPlaying(!state.playing); });
  ui.speed.addEventListener("change", function () { state.speed = parseFloat(ui.speed.value) || 1; });
  ui.follow.addEventListener("change", function () { state.follow = ui.follow.checked; draw(); });
  data.tracks.forEach(function (tr, ti) {
    var lab = document.createElement("label"), box = document.createElement("input");
    var sw = document.createElement("span");
    box.type = "checkbox"; box.checked = true; box.setAttribute("data-track", tr.name);
    box.addEventListener("change", function () { state.visible[ti] = box.checked; draw(); });
    sw.className = "swatch"; sw.style.background = tr.color;
    lab.appendChild(box); lab.appendChild(sw); lab.appendChild(document.createTextNode(tr.label));
    ui.toggles.appendChild(lab);
  });
  var drag = null;
  canvas.addEventListener("pointerdown", function (e) {
    drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointerup", function () { drag = null; });
  canvas.addEventListener("pointermove", function (e) {
    if (!drag) { return; }
    state.yaw -= (e.clientX - drag[0]) * 0.01;
    state.pitch = Math.max(-0.2, Math.min(1.4, state.pitch + (e.clientY - drag[1]) * 0.01));
    drag = [e.clientX, e.clientY]; draw();
  });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault(); state.dist = Math.max(1.0, Math.min(30, state.dist * Math.exp(e.deltaY * 0.001))); draw();
  }, { passive: false });
  function step(n) { setPlaying(false); state.frame = ((state.frame + n) % T + T) % T; draw(); }
  document.addEventListener("keydown", function (e) {
    if (e.target !== document.body) { return; }
    if (e.code === "Space") { e.preventDefault(); setPlaying(!state.playing); }
    else if (e.code === "ArrowRight") { e.preventDefault(); step(1); }
    else if (e.code === "ArrowLeft") { e.preventDefault(); step(-1); }
  });
  var prev = document.getElementById("player-prev"), next = document.getElementById("player-next");
  if (prev) { prev.addEventListener("click", function () { step(-1); }); }
  if (next) { next.addEventListener("click", function () { step(1); }); }
  window.addEventListener("resize", draw);
  draw();
  if (/[?&]autoplay\b/.test(window.location.search)) { setPlaying(true); }
})();
