// bbw-mj interactive report: draws the embedded JSON (bbw_mj/plots/interactive.py) as SVG.
// No network: everything it needs is in this page.
(function () {
  "use strict";
  var NS = "http://www.w3.org/2000/svg";
  var data = JSON.parse(document.getElementById("report-data").textContent);
  var DEG = 180 / Math.PI;

  function el(name, attrs, parent) {
    var e = document.createElementNS(NS, name);
    for (var k in attrs) { e.setAttribute(k, attrs[k]); }
    if (parent) { parent.appendChild(e); }
    return e;
  }
  function html(name, attrs, parent, text) {
    var e = document.createElement(name);
    for (var k in attrs) { e.setAttribute(k, attrs[k]); }
    if (text !== undefined) { e.textContent = text; }
    if (parent) { parent.appendChild(e); }
    return e;
  }
  function rect(x0, x1, half, attrs, parent) {
    attrs.x = x0; attrs.y = -half; attrs.width = x1 - x0; attrs.height = 2 * half;
    return el("rect", attrs, parent);
  }

  // ------------------------------------------------------------------ schematics
  var ext = data.extent;               // [x_min, z_min, x_max, z_max], mm
  var span = Math.max(ext[2] - ext[0], ext[3] - ext[1]);
  var parts = [];
  data.testbeds.forEach(function (tb, i) {
    var fig = html("figure", {"class": "schematic", id: "schematic-" + i},
                   document.getElementById("schematics"));
    var svg = el("svg", {viewBox: [ext[0], -ext[3], ext[2] - ext[0], ext[3] - ext[1]].join(" "),
                         role: "img", "aria-label": "to-scale linkage schematic of " + tb.label},
                 fig);
    var s = tb.shape;
    var w = el("g", {transform: "scale(1,-1)"}, svg);      // x forward, z up, mm
    var arc = s.arc.map(function (p) { return p[0] + "," + p[1]; }).join(" ");
    el("polyline", {points: arc, fill: "none", stroke: tb.color, "stroke-width": span / 400,
                    "stroke-dasharray": span / 100 + " " + span / 150}, w);
    var cyl = el("g", {id: "cylinder-" + i}, w);
    rect(0, s.closed, 0.5 * s.bore + s.wall, {fill: "#bfbfbf"}, cyl);
    rect(s.wall, s.closed, 0.5 * s.bore, {fill: "#f3e6b3"}, cyl);
    var rod = el("g", {id: "rod-" + i}, cyl);
    rect(0, s.stroke, 0.5 * s.rod, {fill: "#595959"}, rod);
    rect(-0.5 * s.piston, 0.5 * s.piston, 0.5 * s.bore, {fill: "#262626"}, rod);
    el("circle", {id: "rod-tip-" + i, cx: s.stroke, cy: 0, r: span / 250, fill: "#000"}, rod);
    var lever = el("g", {id: "lever-" + i}, w);
    el("line", {x1: 0, y1: 0, x2: 0, y2: -s.r2, stroke: tb.color, "stroke-width": span / 90,
                "stroke-linecap": "round"}, lever);
    el("circle", {id: "eye-" + i, cx: 0, cy: -s.r1, r: span / 110, fill: "#d62728"}, lever);
    var pad = span / 45;
    el("rect", {x: -pad / 2, y: -s.r2 - pad / 2, width: pad, height: pad, fill: tb.color}, lever);
    [[0, 0], s.C].forEach(function (p) {                   // hinge O and mount C
      var h = span / 40;
      el("path", {d: "M" + p[0] + "," + p[1] + " l" + (-h / 2) + "," + (-h) + " h" + h + " z",
                  fill: "#000"}, w);
    });
    var fs = span / 28;
    el("text", {x: span / 40, y: -span / 60, "font-size": fs}, svg).textContent = "O";
    el("text", {x: s.C[0] + span / 40, y: -s.C[1] + fs, "font-size": fs}, svg).textContent = "C";
    var bar = Math.pow(10, Math.floor(Math.log10(span / 4)));   // 1, 2 or 5 × 10^n mm
    bar *= span / 4 >= 5 * bar ? 5 : span / 4 >= 2 * bar ? 2 : 1;
    var bx = ext[2] - span / 30 - bar, by = -ext[3] + span / 12;     // top right
    el("line", {x1: bx, y1: by, x2: bx + bar, y2: by, stroke: "#000",
                "stroke-width": span / 250}, svg);
    el("text", {x: bx, y: by - span / 60, "font-size": fs}, svg).textContent = bar + " mm";
    var cap = html("figcaption", {}, fig);
    html("b", {}, cap, tb.label);
    var read = html("span", {id: "schematic-readout-" + i}, cap,
                    tb.status === "ok" ? "" : " — " + tb.status + ", drawn at rest");
    parts.push({tb: tb, lever: lever, cyl: cyl, rod: rod, read: read});
  });

  // ------------------------------------------------------------------------ plots
  var W = 440, H = 260, M = {l: 62, r: 12, t: 10, b: 44};
  function niceTicks(lo, hi, n) {
    var step = Math.pow(10, Math.floor(Math.log10((hi - lo) / n)));
    var err = (hi - lo) / n / step;
    step *= err >= 7.5 ? 10 : err >= 3.5 ? 5 : err >= 1.5 ? 2 : 1;
    var out = [];
    for (var v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) {
      out.push(Math.abs(v) < 1e-12 * step ? 0 : v);
    }
    return out;
  }
  function fmt(v) { return String(Number(v.toPrecision(6))); }
  function range(arrs) {
    var lo = Infinity, hi = -Infinity;
    arrs.forEach(function (a) {
      a.forEach(function (v) { if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); } });
    });
    if (!isFinite(lo)) { lo = 0; hi = 1; }
    if (hi - lo < 1e-12 * Math.max(1, Math.abs(hi))) { lo -= 0.5; hi += 0.5; }
    var m = 0.04 * (hi - lo);
    return [lo - m, hi + m];
  }
  var cursors = [];
  data.plots.forEach(function (p) {
    var fig = html("figure", {"class": "plot", id: "plot-" + p.id}, document.getElementById("plots"));
    html("figcaption", {}, fig, p.title);
    var svg = el("svg", {viewBox: "0 0 " + W + " " + H, role: "img",
                         "aria-label": p.title + ": " + p.ylabel + " against " + p.xlabel}, fig);
    var xs = p.series.map(function (s) { return s.x; });
    var ys = p.series.map(function (s) { return s.y; });
    if (p.kind === "time") { xs.push([data.time[0], data.time[data.time.length - 1]]); }
    var xr = range(xs), yr = range(ys);
    if (p.kind === "time") { xr = [data.time[0], data.time[data.time.length - 1]]; }
    if (xr[1] <= xr[0]) { xr = [xr[0] - 0.5, xr[0] + 0.5]; }
    var X = function (v) { return M.l + (v - xr[0]) / (xr[1] - xr[0]) * (W - M.l - M.r); };
    var Y = function (v) { return H - M.b - (v - yr[0]) / (yr[1] - yr[0]) * (H - M.t - M.b); };
    var grid = el("g", {"class": "grid"}, svg), axis = el("g", {"class": "axis"}, svg);
    niceTicks(xr[0], xr[1], 6).forEach(function (v) {
      el("line", {x1: X(v), x2: X(v), y1: M.t, y2: H - M.b}, grid);
      el("text", {x: X(v), y: H - M.b + 14, "text-anchor": "middle"}, axis).textContent = fmt(v);
    });
    niceTicks(yr[0], yr[1], 5).forEach(function (v) {
      el("line", {x1: M.l, x2: W - M.r, y1: Y(v), y2: Y(v)}, grid);
      el("text", {x: M.l - 4, y: Y(v) + 4, "text-anchor": "end"}, axis).textContent = fmt(v);
    });
    el("rect", {x: M.l, y: M.t, width: W - M.l - M.r, height: H - M.t - M.b, fill: "none",
                stroke: "#888"}, axis);
    el("text", {x: (M.l + W - M.r) / 2, y: H - 8, "text-anchor": "middle"}, axis).textContent = p.xlabel;
    el("text", {x: -(M.t + H - M.b) / 2, y: 14, "text-anchor": "middle",
                transform: "rotate(-90)"}, axis).textContent = p.ylabel;
    var legend = html("ul", {"class": "legend"}, fig);
    p.series.forEach(function (s) {
      var segs = [], cur = [];
      for (var j = 0; j < s.x.length; j++) {
        if (s.x[j] === null || s.y[j] === null) { if (cur.length) { segs.push(cur); } cur = []; }
        else { cur.push(X(s.x[j]).toFixed(1) + "," + Y(s.y[j]).toFixed(1)); }
      }
      if (cur.length) { segs.push(cur); }
      segs.forEach(function (seg) {
        el("polyline", {points: seg.join(" "), fill: "none", stroke: s.color, "stroke-width": 1.3,
                        "stroke-dasharray": s.dash || "none"}, svg);
      });
      var li = html("li", {}, legend);
      html("span", {"class": "swatch", style: "border-top-color:" + s.color +
                    (s.dash ? ";border-top-style:dashed" : "")}, li);
      li.appendChild(document.createTextNode(s.label));
    });
    if (p.kind === "time") {
      var line = el("line", {"class": "cursor", id: "cursor-" + p.id, y1: M.t, y2: H - M.b}, svg);
      cursors.push(function (k) {
        var t = data.time[k];
        line.setAttribute("x1", X(t)); line.setAttribute("x2", X(t));
        line.setAttribute("data-time", t);
      });
    } else {
      (p.markers || []).forEach(function (mk, j) {
        var c = el("circle", {id: "marker-" + p.id + "-" + j, r: 4.5, fill: mk.color,
                              stroke: "#000"}, svg);
        cursors.push(function (k) {
          if (mk.x[k] === null || mk.y[k] === null) { return; }
          c.setAttribute("cx", X(mk.x[k])); c.setAttribute("cy", Y(mk.y[k]));
          c.setAttribute("data-x", mk.x[k]); c.setAttribute("data-y", mk.y[k]);
        });
      });
    }
  });

  // ------------------------------------------------------------- slider, playback
  var slider = document.getElementById("time-slider");
  var readout = document.getElementById("time-readout");
  var play = document.getElementById("play");
  function show(k) {
    var t = data.time[k], text = "t = " + t.toFixed(4) + " s";
    readout.textContent = text;
    readout.setAttribute("data-time", t);
    slider.setAttribute("aria-valuetext", text);
    parts.forEach(function (pt) {
      var f = pt.tb.frames || pt.tb.rest, j = pt.tb.frames ? k : 0;   // a failed run: at rest
      var phi = f.phi[j], th = f.theta[j], sk = f.s_k[j], s = pt.tb.shape;
      pt.lever.setAttribute("transform", "rotate(" + (phi * DEG).toFixed(6) + ")");
      pt.lever.setAttribute("data-angle", phi);
      pt.cyl.setAttribute("transform", "translate(" + s.C[0] + "," + s.C[1] + ") rotate(" +
                          (th * DEG).toFixed(6) + ")");
      pt.rod.setAttribute("transform", "translate(" + (s.closed - s.stroke + sk) + ",0)");
      if (!pt.tb.frames) { return; }
      pt.read.textContent = ": pedal angle φ = " + (phi * DEG).toFixed(3) + " deg, piston s_k = " +
        sk.toFixed(3) + " mm" + (t > pt.tb.end_time ? " (run ended at " +
        pt.tb.end_time.toFixed(4) + " s)" : "");
    });
    cursors.forEach(function (c) { c(k); });
  }
  slider.addEventListener("input", function () { show(Number(slider.value)); });
  var timer = null, last = 0, PLAY_S = 10;       // the whole run plays in 10 s
  function stop() {
    if (timer !== null) { cancelAnimationFrame(timer); timer = null; }
    play.textContent = "Play"; play.setAttribute("aria-pressed", "false");
  }
  function tick(now) {
    var n = data.time.length, step = (now - last) / 1000 / PLAY_S * (n - 1);
    if (step >= 1) {
      var k = Math.min(n - 1, Number(slider.value) + Math.floor(step));
      last = now; slider.value = k; show(k);
      if (k >= n - 1) { stop(); return; }
    }
    timer = requestAnimationFrame(tick);
  }
  play.addEventListener("click", function () {
    if (timer !== null) { stop(); return; }
    if (Number(slider.value) >= data.time.length - 1) { slider.value = 0; show(0); }
    play.textContent = "Pause"; play.setAttribute("aria-pressed", "true");
    last = performance.now(); timer = requestAnimationFrame(tick);
  });
  if (data.time.length < 2) { play.disabled = true; slider.disabled = true; }  // one sample
  show(Number(slider.value));
  document.body.setAttribute("data-ready", "true");
})();
