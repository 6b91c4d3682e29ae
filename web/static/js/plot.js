// A small canvas plotter: line series over a time (or numeric) x axis with ticks and labels, horizontal
// limit lines, shaded x ranges, a legend and min/max autoscaling. Sized to its CSS box at the screen's
// pixel ratio; long series are reduced to one min/max pair per pixel column while drawing, so a redraw
// costs O(points) and allocates nothing per point.

export const COLORS = ["#1f5fbf", "#b35900", "#2e7d32", "#7b3fa0", "#00838f", "#5d4037"];
const LIMIT_COLOR = "#c62828";
const SHADE_COLOR = "rgba(230, 126, 0, 0.22)";
const AXIS_COLOR = "#444";
const GRID_COLOR = "#e3e3e3";
const FONT = "12px system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif";
const PAD = { left: 58, right: 12, top: 24, bottom: 20 };
const TIME_STEPS = [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600];

/** A "nice" step (1, 2 or 5 times a power of ten) giving about `n` intervals over `span`. */
function niceStep(span, n) {
  const raw = span / Math.max(1, n);
  const p = 10 ** Math.floor(Math.log10(raw));
  const f = raw / p;
  return (f <= 1 ? 1 : f <= 2 ? 2 : f <= 5 ? 5 : 10) * p;
}

function ticks(lo, hi, step) {
  const out = [];
  const first = Math.ceil(lo / step - 1e-9) * step;
  for (let v = first; v <= hi + step * 1e-9 && out.length < 50; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

function decimals(step) {
  return Math.max(0, Math.min(6, -Math.floor(Math.log10(step) + 1e-9)));
}

function timeLabel(v, step) {
  if (Math.abs(v) >= 120 && step >= 1) {
    const s = Math.round(v);
    const sign = s < 0 ? "-" : "";
    const a = Math.abs(s);
    return `${sign}${Math.floor(a / 60)}:${String(a % 60).padStart(2, "0")}`;
  }
  return v.toFixed(decimals(step));
}

export class Plot {
  /**
   * canvas: a <canvas> sized by CSS. options:
   *  title, series: [{label, color?, step?, marker?}], limits: [{value, label}], shadeLabel,
   *  xAxis: "time" (seconds) | "number", xLabel, yDigits (fixed label decimals), yMin/yMax (fixed),
   *  yTicks (fixed tick values), emptyText (shown while no series has a point).
   */
  constructor(canvas, options = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.o = { xAxis: "time", xLabel: "t [s]", limits: [], series: [], ...options };
    this.data = this.o.series.map(() => ({ x: [], y: [], n: 0 }));
    this.shaded = [];
    this.xRange = null;
    this.xOrigin = 0;
    this.width = 0;
    this.height = 0;
    this.dpr = 0;
    canvas.setAttribute("role", "img");
    canvas.setAttribute("aria-label", this.o.title || "plot");
    canvas.dataset.shadedRanges = "0";
    this.resize = new ResizeObserver(() => this.draw());
    this.resize.observe(canvas);
  }

  /** Series i: x and y arrays (plain or typed; null/NaN in y breaks the line); `n` points (default all). */
  set(i, x, y, n = Math.min(x.length, y.length)) {
    this.data[i] = { x, y, n };
  }

  /** Shaded x ranges [[x0, x1], ...], e.g. singular stretches. */
  shade(ranges) {
    this.shaded = ranges || [];
  }

  /** A fixed visible x interval [lo, hi] instead of the data's extent; tick labels read x - origin. */
  window(lo, hi, origin = 0) {
    this.xRange = [lo, hi];
    this.xOrigin = origin;
  }

  destroy() {
    this.resize.disconnect();
  }

  _size() {
    const dpr = window.devicePixelRatio || 1;
    const w = this.canvas.clientWidth;
    const hgt = this.canvas.clientHeight;
    if (w !== this.width || hgt !== this.height || this.dpr !== dpr) {
      this.width = w;
      this.height = hgt;
      this.dpr = dpr;
      this.canvas.width = Math.max(1, Math.round(w * dpr));
      this.canvas.height = Math.max(1, Math.round(hgt * dpr));
    }
    this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  }

  _xExtent() {
    if (this.xRange) return this.xRange;
    let lo = Infinity;
    let hi = -Infinity;
    for (const d of this.data) {
      if (d.n) {
        lo = Math.min(lo, d.x[0]);
        hi = Math.max(hi, d.x[d.n - 1]);
      }
    }
    if (!Number.isFinite(lo)) return [0, 1];
    return hi > lo ? [lo, hi] : [lo - 0.5, hi + 0.5];
  }

  _yExtent(x0, x1) {
    let lo = Infinity;
    let hi = -Infinity;
    for (const d of this.data) {
      const { x, y, n } = d;
      for (let k = 0; k < n; k++) {
        const v = y[k];
        if (v === null || x[k] < x0 || x[k] > x1 || !Number.isFinite(v)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
    }
    for (const l of this.o.limits) {
      lo = Math.min(lo, l.value);
      hi = Math.max(hi, l.value);
    }
    if (this.o.yMin !== undefined) lo = this.o.yMin;
    if (this.o.yMax !== undefined) hi = this.o.yMax;
    if (!Number.isFinite(lo)) return [0, 1];
    if (hi - lo < 1e-12) {
      const pad = Math.abs(lo) * 0.1 || 1;
      return [lo - pad, hi + pad];
    }
    const pad = (hi - lo) * 0.06;
    return [this.o.yMin !== undefined ? lo : lo - pad, this.o.yMax !== undefined ? hi : hi + pad];
  }

  draw() {
    this._size();
    const { ctx, width: W, height: H } = this;
    if (W < 40 || H < 40) return;
    ctx.clearRect(0, 0, W, H);
    const left = PAD.left;
    const right = W - PAD.right;
    const title = this.o.title || "";
    ctx.font = `600 ${FONT}`;
    const titleEnd = left + ctx.measureText(title).width + 12;
    ctx.font = FONT;
    const legend = this._legendItems();
    const legendWidth = legend.reduce((a, it) => a + it.width + 36, -14);
    // A legend that does not fit beside the title goes on a line of its own above the box.
    const legendLine = right - legendWidth < titleEnd ? PAD.top + 8 : PAD.top - 8;
    const top = legendLine > PAD.top ? PAD.top + 16 : PAD.top;
    const bottom = H - PAD.bottom;
    const [x0, x1] = this._xExtent();
    const [y0, y1] = this._yExtent(x0, x1);
    const sx = (right - left) / (x1 - x0);
    const sy = (bottom - top) / (y1 - y0);
    const px = (v) => left + (v - x0) * sx;
    const py = (v) => bottom - (v - y0) * sy;

    // shaded stretches first, under the grid and the lines
    ctx.fillStyle = SHADE_COLOR;
    let drawn = 0;
    for (const [a, b] of this.shaded) {
      const xa = Math.max(left, px(Math.min(a, b)));
      const xb = Math.min(right, px(Math.max(a, b)));
      if (xb < left || xa > right) continue;
      ctx.fillRect(xa, top, Math.max(2, xb - xa), bottom - top);
      drawn++;
    }
    this.canvas.dataset.shadedRanges = String(drawn);

    // grid and tick labels
    const yStep = niceStep(y1 - y0, Math.max(2, Math.floor((bottom - top) / 26)));
    const yDigits = this.o.yDigits ?? decimals(yStep);
    ctx.strokeStyle = GRID_COLOR;
    ctx.lineWidth = 1;
    ctx.fillStyle = AXIS_COLOR;
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    ctx.beginPath();
    for (const v of this.o.yTicks || ticks(y0, y1, yStep)) {
      const y = Math.round(py(v)) + 0.5;
      ctx.moveTo(left, y);
      ctx.lineTo(right, y);
      ctx.fillText(v.toFixed(yDigits), left - 6, y);
    }
    const xIntervals = Math.max(2, Math.floor((right - left) / 60));
    let xStep = niceStep(x1 - x0, xIntervals);
    if (this.o.xAxis === "time") xStep = TIME_STEPS.find((s) => (x1 - x0) / s <= xIntervals) ?? xStep;
    if (this.o.xAxis === "number") xStep = Math.max(1, xStep);
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    const o = this.xOrigin;
    for (const v of ticks(x0 - o, x1 - o, xStep)) {
      const x = Math.round(px(v + o)) + 0.5;
      ctx.moveTo(x, top);
      ctx.lineTo(x, bottom);
      ctx.fillText(this.o.xAxis === "time" ? timeLabel(v, xStep) : v.toFixed(decimals(xStep)), x, bottom + 5);
    }
    ctx.stroke();
    ctx.strokeStyle = AXIS_COLOR;
    ctx.strokeRect(left + 0.5, top + 0.5, right - left, bottom - top);
    ctx.textAlign = "left";
    ctx.fillText(this.o.xLabel, 4, bottom + 7);
    if (!this.data.some((d) => d.n)) {
      ctx.textAlign = "center";
      ctx.textBaseline = "middle";
      ctx.fillText(this.o.emptyText || "no data yet", (left + right) / 2, (top + bottom) / 2);
    }

    // limit lines
    ctx.setLineDash([6, 4]);
    ctx.strokeStyle = LIMIT_COLOR;
    ctx.lineWidth = 1.5;
    for (const l of this.o.limits) {
      const y = py(l.value);
      ctx.beginPath();
      ctx.moveTo(left, y);
      ctx.lineTo(right, y);
      ctx.stroke();
    }
    ctx.setLineDash([]);

    // series, clipped to the plot box
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, right - left, bottom - top);
    ctx.clip();
    ctx.lineWidth = 1.6;
    ctx.lineJoin = "round";
    this.data.forEach((d, i) => {
      const s = this.o.series[i];
      ctx.strokeStyle = ctx.fillStyle = s.color || COLORS[i % COLORS.length];
      this._line(d, px, py, x0, x1, s.step);
      if (s.marker) this._markers(d, px, py);
    });
    ctx.restore();

    // title and legend
    ctx.textBaseline = "alphabetic";
    ctx.textAlign = "left";
    ctx.fillStyle = "#111";
    ctx.font = `600 ${FONT}`;
    ctx.fillText(title, left, PAD.top - 8);
    ctx.font = FONT;
    this._legend(legend, right, legendLine);
  }

  _legendItems() {
    const items = this.o.series.map((s, i) => ({ label: s.label, color: s.color || COLORS[i % COLORS.length] }));
    for (const l of this.o.limits) items.push({ label: l.label, color: LIMIT_COLOR, kind: "dash" });
    if (this.o.shadeLabel) items.push({ label: this.o.shadeLabel, color: SHADE_COLOR, kind: "box" });
    for (const it of items) it.width = this.ctx.measureText(it.label).width;
    return items;
  }

  // Right-aligned on the baseline `base`: swatch then label per item.
  _legend(items, right, base) {
    const { ctx } = this;
    let x = right;
    for (let k = items.length - 1; k >= 0; k--) {
      const { label, color, kind, width } = items[k];
      x -= width;
      ctx.fillStyle = "#222";
      ctx.fillText(label, x, base);
      x -= 22;
      ctx.strokeStyle = color;
      ctx.fillStyle = color;
      ctx.lineWidth = 2;
      ctx.setLineDash(kind === "dash" ? [4, 3] : []);
      if (kind === "box") ctx.fillRect(x, base - 9, 16, 10);
      else {
        ctx.beginPath();
        ctx.moveTo(x, base - 4);
        ctx.lineTo(x + 16, base - 4);
        ctx.stroke();
      }
      ctx.setLineDash([]);
      x -= 14;
    }
  }

  _markers(d, px, py) {
    for (let k = 0; k < d.n; k++) {
      const v = d.y[k];
      if (v !== null && Number.isFinite(v)) this.ctx.fillRect(px(d.x[k]) - 2.5, py(v) - 2.5, 5, 5);
    }
  }

  // One series: consecutive points falling in the same pixel column collapse to their min and max.
  _line(d, px, py, x0, x1, step) {
    const { ctx } = this;
    const { x, y, n } = d;
    ctx.beginPath();
    let pen = false;
    let col = NaN;
    let cMin = 0;
    let cMax = 0;
    let cLast = 0;
    const flush = () => {
      if (cMin !== cMax) {
        ctx.lineTo(col, cMin);
        ctx.lineTo(col, cMax);
      }
      ctx.lineTo(col, cLast);
    };
    for (let k = 0; k < n; k++) {
      const xv = x[k];
      const v = y[k];
      if (xv < x0 && k + 1 < n && x[k + 1] < x0) continue;
      if (xv > x1 && k > 0 && x[k - 1] > x1) break;
      if (v === null || !Number.isFinite(v)) {
        if (pen) flush();
        pen = false;
        col = NaN;
        continue;
      }
      const X = Math.round(px(xv));
      const Y = py(v);
      if (!pen) {
        ctx.moveTo(X, Y);
        pen = true;
        col = X;
        cMin = cMax = cLast = Y;
        continue;
      }
      if (X === col) {
        if (Y < cMin) cMin = Y;
        if (Y > cMax) cMax = Y;
        cLast = Y;
        continue;
      }
      flush();
      if (step) ctx.lineTo(X, cLast);
      col = X;
      cMin = cMax = cLast = Y;
    }
    if (pen) flush();
    ctx.stroke();
  }
}

/** A <figure class="plot"> holding a canvas (id `id`) and its Plot, disposed when `page` is left. */
export function plotFigure(page, id, options) {
  const canvas = document.createElement("canvas");
  if (id) canvas.id = id;
  const fig = document.createElement("figure");
  fig.className = "plot";
  fig.append(canvas);
  const plot = new Plot(canvas, options);
  page.onLeave(() => plot.destroy());
  return { fig, plot };
}
