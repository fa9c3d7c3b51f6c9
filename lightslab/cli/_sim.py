"""``lightslab sim``: the MuJoCo simulation's ground truth (ideal slabs, novel views).

``sim_app`` is importable so other modules (the drivers' ``sim twin``) can add commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ._errors import user_errors

sim_app = typer.Typer(
    name="sim",
    help="Simulated rig (MuJoCo): ideal light slabs and ground-truth views.",
    no_args_is_help=True,
)

SceneArg = Annotated[Path, typer.Argument(help="Scene file (configs/scenes/*.yaml).")]
RigOpt = Annotated[
    Path | None, typer.Option("--rig", help="Rig file (default configs/rigs/sim.yaml).")
]


@sim_app.command("render-slab")
def render_slab(
    scene: SceneArg,
    out: Annotated[Path, typer.Option("--out", help="Light-field store to write.")],
    uv_samples: Annotated[
        tuple[int, int], typer.Option("--uv-samples", help="NU NV camera positions.")
    ] = (16, 16),
    st_samples: Annotated[
        tuple[int, int], typer.Option("--st-samples", help="NS NT pixels per image.")
    ] = (256, 256),
    recipe: Annotated[
        Path | None,
        typer.Option("--recipe", help="Scan recipe: slab placement, samples, orientations."),
    ] = None,
    rig: RigOpt = None,
    prefilter: Annotated[
        int, typer.Option(help="k: average k x k cameras over each uv cell (paper fig. 8).")
    ] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing store.")] = False,
) -> None:
    """Render an ideal light slab (sheared perspective cameras, paper fig. 5).

    uv lies on the gantry plane, st through the object centre (mm, object frame). A
    recipe's sample counts, placement and turntable orientations (one slab each) win over
    the options.
    """
    with user_errors():
        from lightslab.simulation import SimRig, load_recipe, recipe_slab_args, render_ideal_slab

        sim = SimRig(scene, rig)
        kwargs: dict[str, object] = {"uv_samples": uv_samples, "st_samples": st_samples}
        if recipe is not None:
            kwargs.update(recipe_slab_args(load_recipe(recipe)))
        try:
            lf = render_ideal_slab(sim, out=out, progress=True, prefilter=prefilter,
                                   overwrite=overwrite, **kwargs)  # type: ignore[arg-type]
        finally:
            sim.close()
        shapes = ", ".join("x".join(map(str, s.shape)) for s in lf.slabs)
        typer.echo(f"wrote {out} ({len(lf.slabs)} slab(s), NV x NU x NT x NS = {shapes})")


@sim_app.command("render-view")
def render_view(
    scene: SceneArg,
    camera: Annotated[Path, typer.Option("--camera", help="CAM.json (OpenCV frame, mm).")],
    out: Annotated[Path, typer.Option("--out", help="Image to write (PNG).")],
    rig: RigOpt = None,
    effects: Annotated[
        bool, typer.Option(help="Apply the scene's effects (default: ideal pinhole).")
    ] = False,
) -> None:
    """Render the ground-truth view of a pinhole camera (CAM.json, mm).

    The ideal pinhole unless --effects, which applies the scene's listed effects.
    """
    with user_errors():
        import imageio.v3 as iio

        from lightslab.lightfield import PinholeCamera
        from lightslab.simulation import SimRig, render_ground_truth_view

        cam = PinholeCamera.load(camera)
        sim = SimRig(scene, rig, max_frame_px=max(2048, cam.width, cam.height))
        try:
            img = sim.render(cam) if effects else render_ground_truth_view(sim, cam)
        finally:
            sim.close()
        out.parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(out, img)
        typer.echo(f"wrote {out} ({cam.width}x{cam.height})")


def register(app: typer.Typer) -> None:
    app.add_typer(sim_app, name="sim")
