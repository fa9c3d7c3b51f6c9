"""Simulation benchmark: frame time against resolution, the cost of each effect alone, and
the time to render a 16 x 16 x 256 x 256 ideal slab (MuJoCo offscreen on EGL).

Usage: ``python benchmarks/sim.py [--json PATH] [--frames 10] [--slab-uv 16] [--slab-st 256]``.

Each frame time is the fastest of ``--frames`` renders after a warm-up render (the machine
is shared), of the default scene seen by a pinhole camera of the given size. Effect rows
are the 256 x 256 frame time with that effect alone (default parameters), and their ratio
against the no-effect frame measured alternately with it in the same run.
``servo_dynamics`` and ``backlash`` act on the joints, so their rows also time one 20 ms
``step``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from _timing import time_runs  # noqa: E402

from lightslab.lightfield import PinholeCamera, look_at  # noqa: E402
from lightslab.simulation import (  # noqa: E402
    EFFECTS,
    EffectConfig,
    SimRig,
    load_scene,
    render_ideal_slab,
    view_from_camera,
)

SCENE = REPO / "configs" / "scenes" / "default.yaml"


def best_ms(fn: Callable[[], object], n: int) -> float:
    """Fastest of ``n`` calls after a warm-up (the least disturbed by other load)."""
    # the warm-up creates the renderer and fills caches
    return time_runs(fn, repeat=n, warmup=1).min_ms


#: spread of each interleaved timing, (max - min) / median of its runs, by label
SPREADS: dict[str, float] = {}


def interleaved_ms(fn: Callable[[], object], base: Callable[[], object], n: int,
                   label: str = "") -> tuple[float, float]:
    """``(fn, base)`` fastest times, measured alternately so both see the same load."""
    fn()
    base()
    a, b = [], []
    for _ in range(n):
        for f, out in ((fn, a), (base, b)):
            t = time.perf_counter()
            f()
            out.append((time.perf_counter() - t) * 1e3)
    if label:
        SPREADS[label] = (max(a) - min(a)) / statistics.median(a)
    return min(a), min(b)


def unlisted_effects_proof(rig: SimRig, cam: PinholeCamera, n: int) -> dict[str, object]:
    """What an effect the scene does not list costs: with none listed, ``render`` against
    the bare pinhole render of the same view (same pixels; the time ratio, interleaved),
    and with one listed, which effects are hooked into the frame (that one alone)."""
    view = view_from_camera(cam)
    ms, pin = interleaved_ms(lambda: rig.render(cam), lambda: rig.render_pinhole(view), n)
    hooked = {}
    for name in sorted(EFFECTS):
        scene = rig.scene.model_copy(update={"effects": [EffectConfig(name=name)]})
        sim = SimRig(scene, max_frame_px=1024)
        hooked[name] = sorted({type(e).effect_name for es in sim.effects.by_hook.values()
                               for e in es})
        sim.close()
    return {"render_ms": ms, "pinhole_ms": pin, "ratio": ms / pin,
            "identical_pixels": bool(np.array_equal(rig.render(cam), rig.render_pinhole(view))),
            "no_effect_hooked": not any(rig.effects.by_hook.values()),
            "hooked_when_listed_alone": hooked,
            "only_the_listed_effect_runs": all(v == [k] or v == [] for k, v in hooked.items())}


def camera(size: int) -> PinholeCamera:
    f = 1.6 * size  # the same field of view at every size
    c = (size - 1) / 2
    return PinholeCamera(f, f, c, c, size, size,
                         look_at([80.0, -500.0, 60.0], [0.0, 0.0, 0.0], up=[0.0, 0.0, 1.0]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--frames", type=int, default=10, help="renders per timing")
    ap.add_argument("--slab-uv", type=int, default=16, help="uv samples per axis")
    ap.add_argument("--slab-st", type=int, default=256, help="st samples per axis")
    ap.add_argument("--quick", action="store_true", help="5 renders per timing, 8x8x128 slab")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.slab_uv, args.slab_st = min(args.frames, 5), 8, 128

    base_scene = load_scene(SCENE)
    rig = SimRig(base_scene, max_frame_px=1024)
    frame_ms = {str(s): best_ms(lambda s=s: rig.render(camera(s)), args.frames)
                for s in (128, 256, 512)}
    cam256 = camera(256)
    effects_ms: dict[str, float] = {"none": best_ms(lambda: rig.render(cam256), args.frames)}
    ratios: dict[str, float] = {"none": 1.0}
    step_ms: dict[str, float] = {"none": best_ms(lambda: rig.step(0.02), args.frames)}
    for name in sorted(EFFECTS):
        scene = base_scene.model_copy(update={"effects": [EffectConfig(name=name)]})
        sim = SimRig(scene, max_frame_px=1024)
        ms, base = interleaved_ms(lambda sim=sim: sim.render(cam256),
                                  lambda: rig.render(cam256), args.frames, label=name)
        effects_ms[name], ratios[name] = ms, ms / base
        if name in ("servo_dynamics", "backlash"):
            sim.set_joint_targets({"x": 100.0})  # mm
            step_ms[name] = best_ms(lambda sim=sim: sim.step(0.02), args.frames)
        sim.close()

    proof = unlisted_effects_proof(rig, cam256, args.frames)
    n_uv, n_st = args.slab_uv, args.slab_st
    render_ideal_slab(rig, (2, 2), (n_st, n_st))  # warm-up (renderer of this size)
    t = time.perf_counter()
    render_ideal_slab(rig, (n_uv, n_uv), (n_st, n_st))
    ideal_slab_s = time.perf_counter() - t
    rig.close()

    result = {
        "frame_ms": frame_ms,
        "effects_ms": effects_ms,
        "effects_ratio_vs_none": ratios,
        "effects_spread": SPREADS,
        "frames": args.frames,
        "unlisted_effects": proof,
        "frame_ratio_vs_256": {k: v / frame_ms["256"] for k, v in frame_ms.items()},
        "step_ms": step_ms,
        "ideal_slab_s": ideal_slab_s,
        "ideal_slab_shape": [n_uv, n_uv, n_st, n_st],
        "ideal_slab_ms_per_image": ideal_slab_s / (n_uv * n_uv) * 1e3,
        "ideal_slab_ratio_vs_frame": ideal_slab_s / (n_uv * n_uv) * 1e3 / frame_ms["256"],
        "backend": os.environ.get("MUJOCO_GL", ""),
    }
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))

    from rich.console import Console
    from rich.table import Table

    table = Table(title="lightslab simulation (MuJoCo offscreen, default scene)")
    table.add_column("what")
    table.add_column("ms", justify="right")
    table.add_column("x baseline", justify="right")
    for k, v in frame_ms.items():
        table.add_row(f"frame {k}x{k}", f"{v:.1f}", f"{v / frame_ms['256']:.2f} (vs 256)")
    for k, v in effects_ms.items():
        table.add_row(f"256 frame, effect: {k}", f"{v:.1f}", f"{ratios[k]:.2f} (vs none)")
    for k, v in step_ms.items():
        table.add_row(f"step 20 ms, {k}", f"{v:.2f}", f"{v / step_ms['none']:.1f} (vs none)")
    table.add_row("256 frame, no effect listed, vs bare pinhole render",
                  f"{proof['render_ms']:.1f}",
                  f"{proof['ratio']:.2f} (vs pinhole; same pixels: {proof['identical_pixels']})")
    per = ideal_slab_s / (n_uv * n_uv) * 1e3
    table.add_row(f"ideal slab {n_uv}x{n_uv}x{n_st}x{n_st}", f"{ideal_slab_s * 1e3:.0f}",
                  f"{per / frame_ms['256']:.2f} per image (vs 256 frame)")
    Console().print(table)


if __name__ == "__main__":
    main()
