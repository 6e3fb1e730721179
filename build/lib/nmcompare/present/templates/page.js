// nmcompare report page: A/B views on canvases, plain JavaScript, no build step.
// Pixel data (see nmcompare/page.py): base64 of zlib-compressed little-endian float16,
// interleaved RGB (radiance) or XYZ (normals), row-major from the top row.
"use strict";

const HALF = (() => {
  const t = new Float32Array(65536);
  for (let h = 0; h < 65536; h++) {
    const s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 31, f = h & 1023;
    if (e === 0) t[h] = s * 2 ** -14 * (f / 1024);
    else if (e === 31) t[h] = f ? NaN : s * Infinity;
    else t[h] = s * 2 ** (e - 15) * (1 + f / 1024);
  }
  return t;
})();

async function decodeLayer(layer) {
  const bin = atob(layer.data);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
  const view = new DataView(await new Response(stream).arrayBuffer());
  const out = new Float32Array(view.byteLength / 2);
  for (let i = 0; i < out.length; i++) out[i] = HALF[view.getUint16(2 * i, true)];
  return out;
}

function srgb8(v) {
  if (!(v > 0)) return 0; // also NaN-safe; NaN pixels are painted separately
  if (v >= 1) return 255;
  const c = v <= 0.0031308 ? 12.92 * v : 1.055 * Math.pow(v, 1 / 2.4) - 0.055;
  return Math.round(c * 255);
}

function unit8(v) {
  return Math.round(Math.min(Math.max(v * 0.5 + 0.5, 0), 1) * 255);
}

// One pixel of `src` at index i (times 3) into `rgba` at j (times 4).
function paint(rgba, j, src, i, kind, gain) {
  const r = src[i], g = src[i + 1], b = src[i + 2];
  if (Number.isNaN(r) || Number.isNaN(g) || Number.isNaN(b)) {
    rgba[j] = 255; rgba[j + 1] = 0; rgba[j + 2] = 255; rgba[j + 3] = 255;
    return;
  }
  if (kind === "radiance") {
    rgba[j] = srgb8(r * gain); rgba[j + 1] = srgb8(g * gain); rgba[j + 2] = srgb8(b * gain);
  } else {
    rgba[j] = unit8(r); rgba[j + 1] = unit8(g); rgba[j + 2] = unit8(b);
  }
  rgba[j + 3] = 255;
}

function fmt(v) {
  return Number.isFinite(v) ? Number(v.toPrecision(4)).toString() : String(v);
}

class Viewer {
  constructor(spec, root, pixels) {
    this.spec = spec;
    this.root = root;
    this.pixels = pixels; // key -> Float32Array
    this.layers = Object.fromEntries(spec.layers.map((l) => [l.key, l]));
    this.w = spec.layers[0].width;
    this.h = spec.layers[0].height;
    this.kind = spec.layers[0].kind;
    this.a = spec.a;
    this.b = spec.b;
    this.split = 0.5;
    this.flipped = false;
    this.stops = 0;
    this.canvas = root.querySelector("canvas.view");
    this.canvas.width = this.w;
    this.canvas.height = this.h;
    this.ctx = this.canvas.getContext("2d");
    this.strip = [];
    this.bind();
    this.buildStrip();
    this.draw();
  }

  bind() {
    const q = (s) => this.root.querySelector(s);
    q(".sel-a").addEventListener("change", (e) => { this.a = e.target.value; this.draw(); });
    q(".sel-b").addEventListener("change", (e) => { this.b = e.target.value; this.draw(); });
    const exposure = q(".exposure");
    if (exposure) {
      exposure.addEventListener("input", (e) => {
        this.stops = Number(e.target.value);
        q(".stops").textContent = (this.stops >= 0 ? "+" : "") + this.stops;
        this.draw();
        this.drawStrip();
      });
    }
    this.splitInput = q(".split");
    this.splitInput.addEventListener("input", (e) => this.setSplit(Number(e.target.value)));
    q(".flip").addEventListener("click", () => this.flip());
    const c = this.canvas;
    let dragging = false;
    c.addEventListener("pointerdown", (e) => {
      dragging = true;
      c.setPointerCapture(e.pointerId);
      this.setSplit(this.fraction(e));
    });
    c.addEventListener("pointermove", (e) => {
      if (dragging) this.setSplit(this.fraction(e));
      this.readout(e);
    });
    c.addEventListener("pointerup", () => { dragging = false; });
    this.root.addEventListener("pointerenter", () => { Viewer.active = this; });
    this.root.addEventListener("focusin", () => { Viewer.active = this; });
  }

  fraction(e) {
    const r = this.canvas.getBoundingClientRect();
    return Math.min(Math.max((e.clientX - r.left) / r.width, 0), 1);
  }

  setSplit(s) {
    this.split = s;
    this.splitInput.value = String(s);
    this.root.querySelector(".divider").style.left = `${100 * s}%`;
    this.draw();
  }

  flip() {
    this.flipped = !this.flipped;
    this.root.querySelector(".tag-left").textContent = this.flipped ? "B" : "A";
    this.root.querySelector(".tag-right").textContent = this.flipped ? "A" : "B";
    this.root.dataset.flipped = this.flipped ? "1" : "0";
    this.draw();
  }

  draw() {
    const img = this.ctx.createImageData(this.w, this.h);
    const A = this.pixels[this.a], B = this.pixels[this.b];
    const cut = Math.round(this.split * this.w), gain = 2 ** this.stops;
    for (let y = 0; y < this.h; y++) {
      for (let x = 0; x < this.w; x++) {
        const p = y * this.w + x;
        paint(img.data, 4 * p, (x < cut) !== this.flipped ? A : B, 3 * p, this.kind, gain);
      }
    }
    this.ctx.putImageData(img, 0, 0);
  }

  buildStrip() {
    const host = document.querySelector(`[data-strip="${this.spec.id}"]`);
    if (!host) return;
    for (const l of this.spec.layers) {
      const fig = document.createElement("figure");
      const c = document.createElement("canvas");
      c.width = this.w;
      c.height = this.h;
      c.dataset.layer = l.key;
      const cap = document.createElement("figcaption");
      cap.textContent = l.label;
      fig.append(c, cap);
      fig.addEventListener("click", () => {
        this.b = this.a;
        this.a = l.key;
        this.root.querySelector(".sel-a").value = this.a;
        this.root.querySelector(".sel-b").value = this.b;
        this.draw();
      });
      host.append(fig);
      this.strip.push([c, l.key]);
    }
    this.drawStrip();
  }

  drawStrip() {
    const gain = 2 ** this.stops;
    for (const [c, key] of this.strip) {
      const ctx = c.getContext("2d"), img = ctx.createImageData(this.w, this.h);
      const src = this.pixels[key];
      for (let p = 0; p < this.w * this.h; p++) paint(img.data, 4 * p, src, 3 * p, this.kind, gain);
      ctx.putImageData(img, 0, 0);
    }
  }

  readout(e) {
    const r = this.canvas.getBoundingClientRect();
    const x = Math.floor(((e.clientX - r.left) / r.width) * this.w);
    const y = Math.floor(((e.clientY - r.top) / r.height) * this.h);
    if (x < 0 || y < 0 || x >= this.w || y >= this.h) return;
    const i = 3 * (y * this.w + x);
    const a = Array.from(this.pixels[this.a].subarray(i, i + 3));
    const b = Array.from(this.pixels[this.b].subarray(i, i + 3));
    const el = this.root.querySelector(".readout");
    Object.assign(el.dataset, { x, y, a: JSON.stringify(a), b: JSON.stringify(b) });
    const what = this.kind === "radiance" ? "linear RGB" : "normal XYZ";
    el.textContent = `pixel (${x}, ${y}), ${what}: A ${this.layers[this.a].label} ` +
      `${a.map(fmt).join(" ")} | B ${this.layers[this.b].label} ${b.map(fmt).join(" ")}`;
  }
}
Viewer.active = null;

document.addEventListener("keydown", (e) => {
  if (e.code !== "Space" || e.target.tagName === "SELECT" || e.target.tagName === "BUTTON") return;
  const v = Viewer.active || Viewer.all[0];
  if (!v) return;
  e.preventDefault();
  v.flip();
});

Viewer.all = [];
(async () => {
  const specs = JSON.parse(document.getElementById("nm-data").textContent);
  for (const spec of specs) {
    const pixels = {};
    for (const l of spec.layers) pixels[l.key] = await decodeLayer(l);
    Viewer.all.push(new Viewer(spec, document.getElementById(spec.id), pixels));
  }
  document.body.dataset.ready = "1";
})().catch((err) => {
  document.body.dataset.ready = "error";
  console.error(err);
});
