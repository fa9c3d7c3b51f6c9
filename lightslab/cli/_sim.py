"""``lightslab sim``: the MuJoCo simulation's ground truth (ideal slabs, novel views) and
``sim twin`` (one wire-protocol twin alone; its code lives in ``_rig`` beside ``rig check``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ._errors import user_errors
from ._rig import sim_twin
from ._usage import CliUsageError, check_input, check_output, staged_output

sim_app = typer.Typer(
    name="sim",
    help="""Simulated rig (MuJoCo): ideal light slabs, ground-truth views and the devices'
    wire-protocol twins.

    Example:
    lightslab sim render-slab configs/scenes/default.yaml --out ideal.lf
    """,
    no_args_is_help=True,
)

SceneArg = Annotated[Path, typer.Argument(
    metavar="SCENE", help="Scene file (configs/scenes/*.yaml).")]
RigOpt = Annotated[
    Path | None, typer.Option("--rig", help="Rig file (default configs/rigs/sim.yaml).")
]


@sim_app.command("render-slab")
def render_slab(
    ctx: typer.Context,
    scene: SceneArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="Light field store to write.")],
    uv_samples: Annotated[tuple[int, int], typer.Option(
        "--uv-samples", metavar="NU NV", help="Camera positions along u and v.")] = (16, 16),
    st_samples: Annotated[tuple[int, int], typer.Option(
        "--st-samples", metavar="NS NT", help="Pixels per image along s and t.")] = (256, 256),
    recipe: Annotated[
        Path | None,
        typer.Option("--recipe", help="Scan recipe: slab placement, samples, orientations."),
    ] = None,
    rig: RigOpt = None,
    prefilter: Annotated[
        int, typer.Option(help="k: average k x k cameras over each uv cell (paper fig. 8).")
    ] = 0,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing store.")
                         ] = False,
) -> None:
    """Render an ideal light slab (sheared perspective cameras, paper fig. 5).

    uv lies on the gantry plane, st through the object centre (mm, object frame). A
    recipe gives sample counts, placement and turntable orientations (one slab each);
    --uv-samples and --st-samples, when given, win over the recipe's.

    Example:
    lightslab sim render-slab configs/scenes/default.yaml --out ideal.lf
    """
    with user_errors():
        from lightslab.simulation import SimRig, load_recipe, recipe_slab_args, render_ideal_slab

        check_input(scene, "scene file")
        for flag, path, what in (("--recipe", recipe, "recipe file"), ("--rig", rig, "rig file")):
            if path is not None:
                check_input(path, what, flag)
        check_output(out, overwrite=overwrite, folder=True)
        if min(uv_samples) < 1 or min(st_samples) < 1:
            raise CliUsageError(f"--uv-samples and --st-samples must be >= 1, got "
                                f"{uv_samples} and {st_samples}")
        if prefilter < 0:
            raise CliUsageError(f"--prefilter must be >= 0, got {prefilter}")

        kwargs: dict[str, object] = {"uv_samples": uv_samples, "st_samples": st_samples}
        if recipe is not None:
            # The recipe fills in what the command line does not give: an option typed
            # there wins over the recipe.
            # (By name: typer vendors its own click, whose enum is not click's.)
            given = {k for k in kwargs if getattr(ctx.get_parameter_source(k), "name", "")
                     not in ("DEFAULT", "DEFAULT_MAP")}
            kwargs.update({k: v for k, v in recipe_slab_args(load_recipe(recipe)).items()
                           if k not in given})
        sim = SimRig(scene, rig)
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
    out: Annotated[Path, typer.Option("--out", "-o", help="Image to write (PNG).")],
    rig: RigOpt = None,
    effects: Annotated[bool, typer.Option(
        "--effects", help="Apply the scene's effects (default: the ideal pinhole).")] = False,
) -> None:
    """Render the ground-truth view of a pinhole camera (CAM.json, mm).

    The ideal pinhole unless --effects, which applies the scene's listed effects.

    Example:
    lightslab sim render-view configs/scenes/default.yaml --camera c.json -o v.png
    """
    with user_errors():
        check_input(scene, "scene file")
        check_input(camera, "camera file", "--camera")
        if rig is not None:
            check_input(rig, "rig file", "--rig")
        check_output(out, suffixes=(".png", ".jpg", ".jpeg", ".tif", ".tiff"))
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
        with staged_output(out) as tmp:
            iio.imwrite(tmp, img)
        typer.echo(f"wrote {out} ({cam.width}x{cam.height})")


sim_app.command("twin")(sim_twin)


def register(app: typer.Typer) -> None:
    app.add_typer(sim_app, name="sim")
