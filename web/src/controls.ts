// Orbit, fly and zoom with mouse, touch (pointer events) and keys. Every gesture edits the
// interactive camera (eye, look-at point, up, field of view) and asks for a redraw.
//
// mouse: drag orbits around the look-at point, right/shift drag pans, wheel zooms (field of
// view), shift + wheel dollies; touch: one finger orbits, two pinch-zoom and pan; keys:
// W/S forward/back, A/D left/right, Q/E down/up, arrows orbit, +/- zoom.

import { add, cross, norm, scale, sub, unit, type Orbit, type V3 } from "./geometry";

function rotate(v: V3, axis: V3, ang: number): V3 {
  // Rodrigues' rotation of v about the unit axis
  const c = Math.cos(ang);
  const s = Math.sin(ang);
  const k = unit(axis);
  const kv = cross(k, v);
  const d = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
  return [0, 1, 2].map((i) => v[i]! * c + kv[i]! * s + k[i]! * d * (1 - c)) as V3;
}

export function orbitBy(o: Orbit, dx: number, dy: number): Orbit {
  const off = sub(o.eye, o.look);
  const fwd = unit(scale(off, -1));
  const right = unit(cross(scale(o.up, -1), fwd));
  let v = rotate(off, o.up, -dx);
  const r2 = rotate(right, o.up, -dx);
  const v2 = rotate(v, r2, dy);
  // keep away from the poles, where "up" and the view direction would coincide
  const cosUp = Math.abs((v2[0] * o.up[0] + v2[1] * o.up[1] + v2[2] * o.up[2]) / (norm(v2) * norm(o.up)));
  if (cosUp < 0.995) v = v2;
  return { ...o, eye: add(o.look, v) };
}

/** Move eye and look-at point together: forward, right, up in units of the eye's distance. */
export function fly(o: Orbit, f: number, r: number, u: number): Orbit {
  const off = sub(o.look, o.eye);
  const dist = norm(off);
  const fwd = unit(off);
  const right = unit(cross(scale(o.up, -1), fwd));
  const up = unit(cross(fwd, right));
  const d = add(add(scale(fwd, f * dist), scale(right, r * dist)), scale(up, -u * dist));
  return { ...o, eye: add(o.eye, d), look: add(o.look, d) };
}

export const zoom = (o: Orbit, factor: number): Orbit => {
  const t = Math.tan((o.fov * Math.PI) / 360) * factor;
  return { ...o, fov: Math.min(150, Math.max(0.5, (Math.atan(t) * 360) / Math.PI)) };
};

/** Move the eye towards (factor < 1) or away from the look-at point. */
export const dolly = (o: Orbit, factor: number): Orbit => ({ ...o, eye: add(o.look, scale(sub(o.eye, o.look), factor)) });

export function attachControls(canvas: HTMLCanvasElement, get: () => Orbit | null, set: (o: Orbit) => void): void {
  const pts = new Map<number, { x: number; y: number }>();
  let pan = false;
  const rad = (px: number): number => (px / Math.max(200, canvas.clientHeight)) * Math.PI;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    pts.set(e.pointerId, { x: e.clientX, y: e.clientY });
    pan = e.button === 2 || e.shiftKey;
    canvas.focus();
  });
  const end = (e: PointerEvent): void => {
    pts.delete(e.pointerId);
  };
  canvas.addEventListener("pointerup", end);
  canvas.addEventListener("pointercancel", end);
  canvas.addEventListener("pointermove", (e) => {
    const p = pts.get(e.pointerId);
    const o = get();
    if (!p || !o) return;
    const dx = e.clientX - p.x;
    const dy = e.clientY - p.y;
    if (pts.size === 2) {
      const [a, b] = [...pts.values()];
      const other = a === p ? b! : a!;
      const before = Math.hypot(p.x - other.x, p.y - other.y);
      const after = Math.hypot(e.clientX - other.x, e.clientY - other.y);
      let n = before > 0 && after > 0 ? zoom(o, before / after) : o;
      n = fly(n, 0, -dx / (2 * canvas.clientHeight), dy / (2 * canvas.clientHeight));
      set(n);
    } else if (pan) {
      set(fly(o, 0, -dx / canvas.clientHeight, dy / canvas.clientHeight));
    } else {
      set(orbitBy(o, rad(dx), rad(dy)));
    }
    p.x = e.clientX;
    p.y = e.clientY;
  });
  canvas.addEventListener(
    "wheel",
    (e) => {
      const o = get();
      if (!o) return;
      e.preventDefault();
      const f = Math.exp(Math.sign(e.deltaY) * Math.min(Math.abs(e.deltaY), 200) * 0.002);
      set(e.shiftKey ? dolly(o, f) : zoom(o, f));
    },
    { passive: false },
  );
  window.addEventListener("keydown", (e) => {
    const t = e.target as HTMLElement | null;
    if (t && (t.tagName === "INPUT" || t.tagName === "SELECT")) return;
    const o = get();
    if (!o) return;
    const s = 0.05;
    const a = 0.05;
    const acts: Record<string, () => Orbit> = {
      w: () => fly(o, s, 0, 0),
      s: () => fly(o, -s, 0, 0),
      a: () => fly(o, 0, -s, 0),
      d: () => fly(o, 0, s, 0),
      q: () => fly(o, 0, 0, -s),
      e: () => fly(o, 0, 0, s),
      ArrowLeft: () => orbitBy(o, -a, 0),
      ArrowRight: () => orbitBy(o, a, 0),
      ArrowUp: () => orbitBy(o, 0, -a),
      ArrowDown: () => orbitBy(o, 0, a),
      "+": () => zoom(o, 1 / 1.1),
      "=": () => zoom(o, 1 / 1.1),
      "-": () => zoom(o, 1.1),
    };
    const act = acts[e.key.length === 1 ? e.key.toLowerCase() : e.key];
    if (act) {
      e.preventDefault();
      set(act());
    }
  });
}
