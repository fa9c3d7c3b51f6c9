// The control panel and the error message element.

import type { Settings } from "./view";
import type { Mode } from "./types";

const el = <T extends HTMLElement>(id: string): T => {
  const e = document.getElementById(id);
  if (!e) throw new Error(`the page lacks #${id}`);
  return e as T;
};

export function showError(msg: string): void {
  const e = document.getElementById("error") ?? document.body.appendChild(Object.assign(document.createElement("div"), { id: "error" }));
  e.textContent = msg;
  e.hidden = false;
}

export const setStatus = (s: string): void => {
  const e = document.getElementById("status");
  if (e) e.textContent = s;
};

export const setFps = (fps: number, ms: number): void => {
  const e = document.getElementById("fps");
  if (e) e.textContent = `${fps.toFixed(1)} fps · ${ms.toFixed(1)} ms to submit a frame`;
};

export class Panel {
  private readonly mode = el<HTMLSelectElement>("mode");
  private readonly disp = el<HTMLInputElement>("disparity");
  private readonly dispOut = el<HTMLOutputElement>("disparity-value");
  private readonly ap = el<HTMLInputElement>("aperture");
  private readonly apOut = el<HTMLOutputElement>("aperture-value");
  private readonly outline = el<HTMLInputElement>("outline");

  /** `depth`: the light field has a depth channel, so the picker offers mode depth (it is
   * not in the page's markup: a field without depth never shows it). */
  constructor(maxAperture: number, depth: boolean, onChange: (s: Partial<Settings>) => void, onReset: () => void) {
    this.ap.max = String(Math.max(1, maxAperture));
    if (depth && !this.mode.querySelector('option[value="depth"]')) {
      this.mode.appendChild(Object.assign(document.createElement("option"), { value: "depth", textContent: "depth (reprojected)" }));
    }
    this.mode.addEventListener("change", () => onChange({ mode: this.mode.value as Mode }));
    this.disp.addEventListener("input", () => onChange({ disparity: Number(this.disp.value) }));
    this.ap.addEventListener("input", () => onChange({ aperture: Number(this.ap.value) }));
    this.outline.addEventListener("change", () => onChange({ outline: this.outline.checked }));
    el<HTMLButtonElement>("reset").addEventListener("click", onReset);
  }

  /** Show the settings (also those that came from the URL). */
  show(s: Settings): void {
    this.mode.value = s.mode;
    const lim = Math.max(Number(this.disp.max), Math.ceil(Math.abs(s.disparity)));
    this.disp.min = String(-lim);
    this.disp.max = String(lim);
    this.disp.value = String(s.disparity);
    this.dispOut.textContent = s.disparity.toFixed(2);
    if (s.aperture > Number(this.ap.max)) this.ap.max = String(s.aperture);
    this.ap.value = String(s.aperture);
    this.apOut.textContent = String(s.aperture);
    // mode depth renders a pinhole view
    this.ap.disabled = s.mode === "depth";
    this.outline.checked = s.outline;
  }
}
