/* prosumer-daemon status page: renders /status/data.json as tables and small SVG charts.
   Self-contained (no library, no CDN). Data is inserted as text nodes only, never as HTML. */
(function () {
  "use strict";
  var SVGNS = "http://www.w3.org/2000/svg";
  var REFRESH_MS = 30000;
  var TZ = "UTC";
  var PHASES = ["read", "estimate", "forecast", "solve", "envelope", "guard", "write", "record"];

  function el(tag, attrs) {
    var e = document.createElement(tag);
    setAttrs(e, attrs);
    for (var i = 2; i < arguments.length; i++) add(e, arguments[i]);
    return e;
  }
  function sv(tag, attrs) {
    var e = document.createElementNS(SVGNS, tag);
    setAttrs(e, attrs);
    for (var i = 2; i < arguments.length; i++) add(e, arguments[i]);
    return e;
  }
  function setAttrs(e, attrs) {
    if (!attrs) return;
    Object.keys(attrs).forEach(function (k) {
      if (attrs[k] !== null && attrs[k] !== undefined) e.setAttribute(k, attrs[k]);
    });
  }
  function add(e, kid) {
    if (kid === null || kid === undefined || kid === false) return;
    if (Array.isArray(kid)) { kid.forEach(function (k) { add(e, k); }); return; }
    e.appendChild(typeof kid === "object" ? kid : document.createTextNode(String(kid)));
  }
  function ms(iso) { return Date.parse(iso); }
  function fmt(iso, withDate) {
    if (!iso) return "–";
    var opts = { timeZone: TZ, hour: "2-digit", minute: "2-digit", hourCycle: "h23" };
    if (withDate) { opts.year = "numeric"; opts.month = "2-digit"; opts.day = "2-digit"; }
    try { return new Intl.DateTimeFormat("en-CA", opts).format(new Date(iso)).replace(",", ""); }
    catch (err) { return iso; }
  }
  function tzOffset(t) {  /* the site's UTC offset [ms] at t: ticks on local whole hours */
    try {
      var p = new Intl.DateTimeFormat("en-CA", { timeZone: TZ, hourCycle: "h23", year: "numeric",
        month: "2-digit", day: "2-digit", hour: "2-digit", minute: "2-digit" }).formatToParts(new Date(t));
      var v = {};
      p.forEach(function (x) { v[x.type] = +x.value; });
      return Date.UTC(v.year, v.month - 1, v.day, v.hour, v.minute) - Math.floor(t / 60000) * 60000;
    } catch (err) { return 0; }
  }
  function num(x, nd) { return (x === null || x === undefined) ? "–" : Number(x).toFixed(nd); }
  function badge(ok, text) { return el("span", { "class": "badge " + (ok ? "ok" : "bad") }, text); }
  function levelBadge(level) {
    return el("span", { "class": "level level-" + (level || "none") }, level || "no cycle yet");
  }
  function section(title, id) {
    var s = el("section", { id: id });
    s.appendChild(el("h2", null, title));
    return s;
  }
  function table(head, rows, cls) {
    return el("table", { "class": cls || "" },
      el("thead", null, el("tr", null, head.map(function (h) { return el("th", null, h); }))),
      el("tbody", null, rows.map(function (r) {
        return el("tr", null, r.map(function (c) { return el("td", null, c); }));
      })));
  }

  /* ---- charts ------------------------------------------------------------------------ */
  function ticks(lo, hi, n) {
    var span = hi - lo, raw = span / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    var step = [1, 2, 2.5, 5, 10].map(function (m) { return m * mag; })
      .find(function (s) { return span / s <= n; }) || raw;
    var out = [], t = Math.ceil(lo / step) * step;
    for (; t <= hi + 1e-9; t += step) out.push(Math.round(t / step) * step);
    return out;
  }
  /* opts: title, unit, x0, x1 (ms), series [{kind: line|band|step|bars, cls, label, ...}],
     windows [[t0, t1]], yMin, yMax, zero (draw y = 0) */
  function chart(opts) {
    var W = 430, H = 170, L = 44, R = 10, T = 8, B = 22;
    var pw = W - L - R, ph = H - T - B;
    var vals = [];
    opts.series.forEach(function (s) {
      (s.pts || []).forEach(function (p) { for (var i = 1; i < p.length; i++) if (p[i] !== null) vals.push(p[i]); });
      (s.values || []).forEach(function (v) { if (v !== null) vals.push(v); });
    });
    if (opts.zero) vals.push(0);
    var lo = opts.yMin !== undefined ? opts.yMin : Math.min.apply(null, vals);
    var hi = opts.yMax !== undefined ? opts.yMax : Math.max.apply(null, vals);
    if (!isFinite(lo) || !isFinite(hi)) { lo = 0; hi = 1; }
    if (hi - lo < 1e-6) { hi += 0.5; lo -= 0.5; }
    var pad = (hi - lo) * 0.08;
    if (opts.yMin === undefined) lo -= pad;
    if (opts.yMax === undefined) hi += pad;
    var x0 = opts.x0, x1 = opts.x1;
    function X(t) { return L + (t - x0) / (x1 - x0) * pw; }
    function Y(v) { return T + (hi - v) / (hi - lo) * ph; }
    var g = sv("svg", { viewBox: "0 0 " + W + " " + H, "class": "chart", role: "img",
      "aria-label": opts.title });
    (opts.windows || []).forEach(function (w) {
      var a = Math.max(X(w[0]), L), b = Math.min(X(w[1]), L + pw);
      if (b > a) g.appendChild(sv("rect", { x: a, y: T, width: b - a, height: ph, "class": "window" }));
    });
    ticks(lo, hi, 4).forEach(function (v) {
      g.appendChild(sv("line", { x1: L, x2: L + pw, y1: Y(v), y2: Y(v), "class": "grid" }));
      g.appendChild(sv("text", { x: L - 4, y: Y(v) + 3, "class": "ytick" }, String(+v.toFixed(2))));
    });
    var hour = 3600e3, stepH = (x1 - x0) > 30 * hour ? 6 : 3, off = tzOffset(x0);
    for (var t = Math.ceil((x0 + off) / (stepH * hour)) * stepH * hour - off; t <= x1; t += stepH * hour) {
      g.appendChild(sv("line", { x1: X(t), x2: X(t), y1: T, y2: T + ph, "class": "grid" }));
      g.appendChild(sv("text", { x: X(t), y: H - 6, "class": "xtick" }, fmt(new Date(t).toISOString())));
    }
    if (opts.zero && lo < 0 && hi > 0)
      g.appendChild(sv("line", { x1: L, x2: L + pw, y1: Y(0), y2: Y(0), "class": "zero" }));
    opts.series.forEach(function (s) {
      if (s.kind === "band") {
        var up = s.pts.filter(function (p) { return p[1] !== null && p[2] !== null; });
        if (!up.length) return;
        var d = up.map(function (p, i) { return (i ? "L" : "M") + X(p[0]).toFixed(1) + "," + Y(p[2]).toFixed(1); }).join("") +
          up.slice().reverse().map(function (p) { return "L" + X(p[0]).toFixed(1) + "," + Y(p[1]).toFixed(1); }).join("") + "Z";
        g.appendChild(sv("path", { d: d, "class": "band " + (s.cls || "") }));
      } else if (s.kind === "line") {
        var pts = s.pts.filter(function (p) { return p[1] !== null; });
        if (!pts.length) return;
        g.appendChild(sv("path", { d: pts.map(function (p, i) {
          return (i ? "L" : "M") + X(p[0]).toFixed(1) + "," + Y(p[1]).toFixed(1); }).join(""),
          "class": "line " + (s.cls || "") }));
      } else if (s.kind === "step") {  /* values[k] held over [edges[k], edges[k+1]) */
        var d2 = "";
        s.values.forEach(function (v, k) {
          if (v === null) return;
          var a = X(s.edges[k]), b = X(s.edges[k + 1]);
          d2 += (d2 ? "L" : "M") + a.toFixed(1) + "," + Y(v).toFixed(1) + "L" + b.toFixed(1) + "," + Y(v).toFixed(1);
        });
        if (d2) g.appendChild(sv("path", { d: d2, "class": "line " + (s.cls || "") }));
      } else if (s.kind === "bars") {
        s.values.forEach(function (v, k) {
          if (v === null || Math.abs(v) < 1e-9) return;
          var a = X(s.edges[k]), b = X(s.edges[k + 1]), y0 = Y(0), y1 = Y(v);
          g.appendChild(sv("rect", { x: a, width: Math.max(b - a - 0.5, 0.5), y: Math.min(y0, y1),
            height: Math.abs(y1 - y0), "class": "bar " + (s.cls || "") }));
        });
      }
    });
    g.appendChild(sv("rect", { x: L, y: T, width: pw, height: ph, "class": "frame" }));
    var legend = el("div", { "class": "legend" }, opts.series.filter(function (s) { return s.label; })
      .map(function (s) { return el("span", { "class": "key " + (s.cls || "") }, s.label); }),
      (opts.windows || []).length ? el("span", { "class": "key window" }, "DSO window") : null);
    return el("figure", { "class": "panel" },
      el("figcaption", null, opts.title, opts.unit ? el("span", { "class": "unit" }, " [" + opts.unit + "]") : null),
      g, legend);
  }

  /* ---- sections ------------------------------------------------------------------------ */
  function planSection(doc) {
    var s = section("Plan", "plan"), p = doc.plan;
    if (!p) { s.appendChild(el("p", { "class": "muted" }, "No plan yet (no cycle has solved the MPC).")); return s; }
    var b = p.boundaries_utc.map(ms), x0 = b[0], x1 = b[b.length - 1];
    var windows = ((doc.dso && doc.dso.windows) || [])
      .filter(function (w) { return w.state === "SCHEDULED" || w.state === "STARTED"; })
      .map(function (w) { return [ms(w.start_utc), ms(w.end_utc)]; });
    function line(arr) { return arr.map(function (v, i) { return [b[i], v]; }); }
    function band(lo, hi) { return lo.map(function (v, i) { return [b[i], v, hi[i]]; }); }
    s.appendChild(el("p", { "class": "muted" }, (p.current ? "This cycle's plan" : "The plan in force (from an earlier cycle)") +
      " from " + fmt(p.t0_utc, true) + " (" + TZ + "), " + (p.dt_h.length) + " steps, " +
      p.report.solver + " " + p.report.status + " in " + num(p.report.wall_s, 2) + " s, planned emission " +
      num(p.report.emissions_kg, 2) + " kg."));
    var grid = el("div", { "class": "charts" });
    Object.keys(p.rooms).forEach(function (r) {
      var room = p.rooms[r];
      grid.appendChild(chart({ title: "Room " + r, unit: "°C", x0: x0, x1: x1, windows: windows, series: [
        { kind: "band", pts: band(room.lo_c, room.hi_c), cls: "comfort", label: "comfort band" },
        { kind: "line", pts: line(room.t_room_c), cls: "temp", label: "planned temperature" }] }));
    });
    grid.appendChild(chart({ title: "Hot-water tank", unit: "°C", x0: x0, x1: x1, windows: windows, series: [
      { kind: "band", pts: band(p.dhw.lo_c, p.dhw.hi_c), cls: "comfort", label: "band" },
      { kind: "line", pts: line(p.dhw.t_dhw_c), cls: "temp", label: "planned temperature" }] }));
    grid.appendChild(chart({ title: "Battery state of charge", unit: "%", x0: x0, x1: x1, yMin: 0, yMax: 100,
      windows: windows, series: [
        { kind: "line", pts: line(p.battery.soc_pct.map(function () { return p.battery.min_pct; })), cls: "limit", label: "SOC min" },
        { kind: "line", pts: line(p.battery.soc_pct), cls: "soc", label: "planned SOC" }] }));
    var plugged = p.ev.connected.map(function (c) { return c ? 100 : null; });
    grid.appendChild(chart({ title: "EV state of charge", unit: "%", x0: x0, x1: x1, yMin: 0, yMax: 100,
      windows: windows, series: [
        { kind: "bars", edges: b, values: plugged, cls: "plugged", label: "plugged in" },
        { kind: "line", pts: line(p.ev.soc_pct), cls: "soc", label: "planned SOC" }] }));
    grid.appendChild(chart({ title: "Grid power", unit: "kW", x0: x0, x1: x1, zero: true, windows: windows, series: [
      { kind: "bars", edges: b, values: p.grid.import_kw, cls: "import", label: "import" },
      { kind: "bars", edges: b, values: p.grid.export_kw, cls: "export", label: "export" }] }));
    grid.appendChild(chart({ title: "Grid carbon intensity", unit: "g/kWh", x0: x0, x1: x1, windows: windows, series: [
      { kind: "step", edges: b, values: p.ci_g_per_kwh, cls: "ci", label: "carbon intensity (forecast)" }] }));
    s.appendChild(grid);
    return s;
  }

  function phaseBar(t) {
    var total = PHASES.reduce(function (a, p) { return a + (t[p] || 0); }, 0), x = 0, W = 160;
    var g = sv("svg", { viewBox: "0 0 " + W + " 12", "class": "phases", role: "img",
      "aria-label": PHASES.map(function (p) { return p + " " + num(t[p] || 0, 3) + " s"; }).join(", ") });
    PHASES.forEach(function (p, i) {
      var w = total > 0 ? (t[p] || 0) / total * W : 0;
      if (w > 0) g.appendChild(sv("rect", { x: x, y: 0, width: w, height: 12, "class": "ph" + i },
        sv("title", null, p + ": " + num(t[p] || 0, 3) + " s")));
      x += w;
    });
    return g;
  }

  function cyclesSection(doc) {
    var s = section("Last cycles", "cycles");
    if (!doc.cycles.length) { s.appendChild(el("p", { "class": "muted" }, "No cycle has run yet.")); return s; }
    s.appendChild(table(["cycle (" + TZ + ")", "fallback level", "setpoints from", "solve", "solve s",
      "total s", "phases", "written / refused", "degraded", "reason"],
      doc.cycles.map(function (c) {
        return [fmt(c.t0_utc, true), levelBadge(c.level), c.source || "–",
          c.solve_status || "–", num(c.solve_wall_s, 3), num(c.timings_s.total, 3),
          phaseBar(c.timings_s), c.setpoints_written + " / " + c.setpoints_refused,
          Object.keys(c.degraded).length ? Object.keys(c.degraded).join(", ") : "none",
          el("span", { "class": "reason" }, c.reason || "")];
      }), "cycles"));
    s.appendChild(el("div", { "class": "legend" }, PHASES.map(function (p, i) {
      return el("span", { "class": "key ph" + i }, p); })));
    return s;
  }

  function healthSection(doc) {
    var s = section("Signals and sources", "health");
    var rows = doc.signals.map(function (x) { return ["signal", x.name, badge(x.ok, x.ok ? "ok" : "degraded"), x.detail || ""]; })
      .concat(doc.sources.map(function (x) { return ["source", x.name, badge(x.ok, x.ok ? "ok" : "failed"), x.detail || ""]; }));
    if (!rows.length) { s.appendChild(el("p", { "class": "muted" }, "Nothing measured yet.")); return s; }
    s.appendChild(table(["kind", "name", "health", "detail"], rows, "health"));
    return s;
  }

  function dsoSection(doc) {
    var s = section("DSO flexibility", "dso"), d = doc.dso || {};
    var nw = d.next_window;
    s.appendChild(el("p", { id: "next-window", "class": "next" }, nw ?
      ["Next DSO window: ", el("strong", null, fmt(nw.start_utc, true) + "–" + fmt(nw.end_utc)),
        " at " + num(nw.power_kw, 2) + " kW ± " + num(nw.tolerance_kw, 2) + " kW (" + nw.state + ")"] :
      "No accepted DSO window ahead."));
    if ((d.windows || []).length)
      s.appendChild(table(["request", "window (" + TZ + ")", "power kW", "tolerance kW", "state"],
        d.windows.map(function (w) {
          return [w.request_id.slice(0, 8) + " r" + w.revision, fmt(w.start_utc, true) + "–" + fmt(w.end_utc),
            num(w.power_kw, 2), num(w.tolerance_kw, 2), w.state];
        }), "windows"));
    var e = d.envelope;
    if (e) {
      var edges = e.starts_utc.map(ms);
      s.appendChild(el("p", { "class": "muted" }, "Latest envelope #" + e.sequence + " (" + e.envelope_id.slice(0, 8) +
        "), valid " + fmt(e.valid_from_utc, true) + " until " + fmt(e.valid_until_utc, true) + "."));
      var windows = (d.windows || []).filter(function (w) { return w.state === "SCHEDULED" || w.state === "STARTED"; })
        .map(function (w) { return [ms(w.start_utc), ms(w.end_utc)]; });
      var mid = edges.slice(0, -1).map(function (t, k) { return t; });
      s.appendChild(el("div", { "class": "charts" },
        chart({ title: "Envelope: power limits and committed power", unit: "kW", x0: edges[0],
          x1: edges[edges.length - 1], zero: true, windows: windows, series: [
            { kind: "band", pts: mid.map(function (t, k) { return [t, e.p_min_kw[k], e.p_max_kw[k]]; }), cls: "env", label: "feasible power" },
            { kind: "step", edges: edges, values: e.committed_kw, cls: "committed", label: "committed (plan)" }] }),
        chart({ title: "Envelope: cumulative energy bounds", unit: "kWh", x0: edges[0],
          x1: edges[edges.length - 1], zero: true, windows: windows, series: [
            { kind: "band", pts: edges.map(function (t, k) { return [t, e.lower_kwh[k], e.upper_kwh[k]]; }), cls: "env", label: "E↓ … E↑" },
            { kind: "line", pts: edges.map(function (t, k) { return [t, e.committed_cum_kwh[k]]; }), cls: "committed", label: "committed" }] })));
    } else {
      s.appendChild(el("p", { "class": "muted" }, "No envelope published yet."));
    }
    return s;
  }

  function configSection(doc) {
    var s = section("Configuration", "config"), c = doc.config || {};
    s.appendChild(table(["", ""], [
      ["site file", c.path || "–"],
      ["version in force", el("code", null, c.version || "–")],
      ["in force since", fmt(c.since_utc, true) + " (" + c.reloads + " hot reload(s) since start)"],
      ["file on disk", c.rejected_now ? badge(false, "rejected: the last good version runs") : badge(true, "in force")],
      ["warnings", (c.warnings || []).length ? el("ul", null, c.warnings.map(function (w) { return el("li", null, w); })) : "none"]
    ], "kv"));
    var r = c.last_rejected;
    s.appendChild(r ? el("div", { "class": "rejected" }, el("p", null, "Last rejected edit" + (r.version ? " (version " + r.version + ")" : "") +
        " at " + fmt(r.at_utc, true) + (c.rejected_now ? ", still on disk:" : ", since replaced by a good version:")),
      el("pre", null, r.reason)) : el("p", { "class": "muted" }, "No edit has been rejected since start."));
    return s;
  }

  function totalsSection(doc) {
    var s = section("Since start", "totals"), t = doc.totals;
    var lv = Object.keys(t.by_level).map(function (k) { return k + " " + t.by_level[k]; }).join(", ") || "–";
    s.appendChild(table(["", ""], [
      ["cycles", t.cycles + " (" + lv + ")"],
      ["setpoints written / refused", t.setpoints_written + " / " + t.setpoints_refused],
      ["metered import / export", num(t.import_kwh, 2) + " / " + num(t.export_kwh, 2) + " kWh"],
      ["emission of the import", num(t.emission_kg, 3) + " kg CO₂-eq"],
      ["quarter hours metered", (t.meter_intervals.ok || 0) + " ok, " + (t.meter_intervals.missing || 0) + " missing"]
    ], "kv"));
    return s;
  }

  function render(doc, stale) {
    TZ = doc.timezone || "UTC";
    var head = document.getElementById("headline");
    head.textContent = "";
    var last = doc.last_cycle;
    add(head, ["Fallback level: ", levelBadge(doc.fallback_level),
      last ? " · last cycle " + fmt(last.t0_utc, true) + " (" + TZ + "), setpoints from " + (last.source || "none") +
        (last.solve_status ? ", solve " + last.solve_status : "") : "",
      " · version " + doc.version + " · updated " + fmt(doc.generated_utc, true),
      stale ? el("span", { "class": "badge bad" }, " not refreshed: " + stale) : null]);
    if (last && last.reason) add(head, el("div", { "class": "reason" }, last.reason));
    var degraded = doc.degraded_inputs ? Object.keys(doc.degraded_inputs) : [];
    if (degraded.length) {
      add(head, el("div", { "class": "reason" }, "Planned on degraded inputs: " +
        degraded.map(function (k) { return k + " (" + doc.degraded_inputs[k] + ")"; }).join("; ")));
    }
    var app = document.getElementById("app");
    app.textContent = "";
    [planSection, cyclesSection, healthSection, dsoSection, configSection, totalsSection]
      .forEach(function (f) { app.appendChild(f(doc)); });
    document.body.setAttribute("data-rendered", doc.generated_utc);
  }

  var current = JSON.parse(document.getElementById("status-data").textContent);
  render(current);
  setInterval(function () {
    fetch("/status/data.json", { credentials: "same-origin", cache: "no-store" })
      .then(function (r) { if (!r.ok) throw new Error("HTTP " + r.status); return r.json(); })
      .then(function (doc) { current = doc; render(doc); })
      .catch(function (err) { render(current, String(err.message || err)); });
  }, REFRESH_MS);
})();
