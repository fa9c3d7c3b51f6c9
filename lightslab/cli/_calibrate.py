"""``lightslab board`` and ``lightslab calibrate intrinsics|gantry|plan``."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
import yaml
from rich.console import Console
from rich.table import Table

from lightslab.lightfield import YamlError

from ._errors import user_errors
from ._usage import check_output, staged_output

console = Console()

calibrate_app = typer.Typer(
    help="""Calibrate the camera lens (mrcal) and the gantry geometry.

    Example:
    lightslab calibrate plan --board board.yaml --lens
    """,
    no_args_is_help=True,
)


def board(
    out: Annotated[Path, typer.Option(help="board.png or board.pdf (board.yaml goes next to it)")],
    squares: Annotated[tuple[int, int], typer.Option(help="squares across and down: NX NY")] = (
        14,
        10,
    ),
    square_mm: Annotated[float, typer.Option(help="chessboard square size, mm")] = 20.0,
    marker_mm: Annotated[
        float | None, typer.Option(help="marker size, mm (default 0.7 x square)")
    ] = None,
    px_per_mm: Annotated[float, typer.Option(help="raster resolution, pixels per mm")] = 10.0,
    margin_mm: Annotated[float, typer.Option(help="white margin around the board, mm")] = 15.0,
) -> None:
    """Write a printable ChArUco board (AprilTag 36h11 markers) at true scale, and
    board.yaml next to it.

    Example:
    lightslab board --out board.png --squares 14 10 --square-mm 20
    """
    from lightslab.calibration import BoardSpec, write_board

    with user_errors():
        check_output(out, suffixes=(".png", ".pdf"))
        spec = BoardSpec(
            squares=squares,
            square_mm=square_mm,
            marker_mm=marker_mm if marker_mm is not None else round(0.7 * square_mm, 3),
            px_per_mm=px_per_mm,
            margin_mm=margin_mm,
        )
        # written into a hidden folder, then moved beside OUT: an interrupted run leaves
        # no board without its board.yaml
        with staged_output(out.parent / f".{out.stem}-board") as tmp:
            parts = write_board(spec, tmp / out.name)
            written = [tmp / out.with_suffix(".png").name, *parts]
            for f in dict.fromkeys(written):
                if f.exists():
                    os.replace(f, out.parent / f.name)
            shutil.rmtree(tmp, ignore_errors=True)
        image, yml = out, out.parent / "board.yaml"
        w, h = spec.size_mm
        console.print(
            f"wrote [bold]{image}[/] ({w:g} x {h:g} mm board, "
            f"{spec.squares[0]} x {spec.squares[1]} "
            f"squares of {spec.square_mm:g} mm, markers {spec.marker_mm:g} mm) and [bold]{yml}[/]"
        )
        console.print("print at 100% (no 'fit to page'); measure a square to check the scale")


@calibrate_app.command("intrinsics")
def intrinsics(
    images: Annotated[list[Path], typer.Argument(help="board images (one camera)")],
    board: Annotated[Path, typer.Option("--board", help="board.yaml written by `lightslab board`")],
    out: Annotated[Path, typer.Option(help="output .cameramodel")] = Path("cam.cameramodel"),
    model: Annotated[str, typer.Option(help="opencv8 | splined | LENSMODEL_...")] = "opencv8",
    distance_mm: Annotated[
        float, typer.Option(help="st-plane distance for the uncertainty, mm")
    ] = 500.0,
    plot: Annotated[
        Path | None, typer.Option(help="residuals plot (default OUT.png)")
    ] = None,
    corners: Annotated[
        Path | None, typer.Option(help="also write corners.vnl for mrcal tools")
    ] = None,
    cross_validate: Annotated[bool, typer.Option(help="odd/even split projection diff")] = True,
) -> None:
    """Calibrate the lens with mrcal from board images; writes a .cameramodel and a plot.

    Example:
    lightslab calibrate intrinsics shots/*.png --board board.yaml
    """
    from lightslab.calibration import (
        DetectionError,
        calibrate_intrinsics,
        detect_images,
        load_board,
        plot_intrinsics,
        write_corners_vnl,
    )

    with user_errors():
        plot_path = plot if plot is not None else out.with_suffix(".png")
        for path, flag in ((out, "--out"), (plot_path, "--plot"), (corners, "--corners")):
            if path is not None:
                check_output(path, flag)
        spec = load_board(board)
        dets, errors = detect_images(images, spec)
        for e in errors:
            console.print(f"[yellow]skipped:[/] {e}", soft_wrap=True)
        if corners is not None:
            with staged_output(corners) as tmp:
                write_corners_vnl(tmp, dets, failed=[e.split(":")[0] for e in errors])
        if not dets:
            raise DetectionError(f"no usable board in any of the {len(images)} images (see "
                                 "above)")
        res = calibrate_intrinsics(
            dets, spec, model, distance_mm=distance_mm, cross_validate=cross_validate
        )
        with staged_output(out) as tmp:
            res.save(tmp)
        with staged_output(plot_path) as tmp:
            plot_intrinsics(res, tmp)
        s = res.summary()
        t = Table(title=f"{s['lensmodel']} ({len(dets)} images, {len(errors)} skipped)")
        t.add_column("quantity")
        t.add_column("value", justify="right")
        for key in ("fx", "fy", "cx", "cy"):
            t.add_row(key, f"{s[key]:.3f} px")
        t.add_row("RMS reprojection error", f"{s['rms_px']:.3f} px")
        t.add_row("corners used / outliers", f"{s['points']} / {s['outliers']}")
        t.add_row(
            f"uncertainty at {distance_mm:g} mm (1σ)",
            f"median {s['uncertainty_px_median']:.3f}, max {s['uncertainty_px_max']:.3f} px",
        )
        if "cross_validation_px_median" in s:
            t.add_row(
                "odd/even cross-validation diff",
                f"median {s['cross_validation_px_median']:.3f}, "
                f"max {s['cross_validation_px_max']:.3f} px",
            )
        console.print(t)
        for w in res.warnings:
            console.print(f"[yellow]warning:[/] {w}", soft_wrap=True)
        console.print(f"wrote [bold]{out}[/] and [bold]{plot_path}[/]", soft_wrap=True)


def _load_captures(path: Path) -> list[dict[str, float | str]]:
    """The captures of an observation file, images made absolute (each must have one)."""
    from lightslab.calibration import load_pose_file

    f = load_pose_file(path)
    missing = [i for i, c in enumerate(f.captures) if c.image is None]
    if missing:
        raise YamlError(f"{path}: capture {missing[0]} has no image (a pose file from "
                        "`calibrate plan` lists poses to visit, not observations)")
    return [c.model_dump() for c in f.captures]


@calibrate_app.command("gantry")
def gantry(
    observations: Annotated[
        list[Path],
        typer.Argument(
            help="observation YAML files: 'captures:' of {image, x_mm, y_mm, pan_deg, "
            "tilt_deg, turntable_deg} (images relative to the file)"
        ),
    ],
    board: Annotated[Path, typer.Option("--board", help="board.yaml")],
    camera: Annotated[Path, typer.Option(help="lens .cameramodel from `calibrate intrinsics`")],
    out: Annotated[Path, typer.Option(help="output gantry.yaml")] = Path("gantry.yaml"),
) -> None:
    """Solve the gantry geometry (linear axes, pan/tilt lines, turntable axis) from board
    images taken at known joint positions.

    A calibration recipe (`kind: calibration`, e.g. configs/recipes/calibrate.yaml) run by
    the daemon captures the poses and writes these observation files (and fits the lens
    and the gantry itself); this command refits from them.

    Example:
    lightslab calibrate gantry obs.yaml --board board.yaml --camera cam.model
    """
    from lightslab.calibration import (
        DetectionError,
        GantryObservation,
        LensModel,
        detect_corners,
        load_board,
        read_image,
        solve_gantry,
    )

    with user_errors():
        # Every input file is read, and the output checked, before any work starts.
        check_output(out)
        spec = load_board(board)
        captures = [c for f in observations for c in _load_captures(f)]
        lens = LensModel.from_cameramodel(camera)
        obs = []
        for c in captures:
            try:
                det = detect_corners(read_image(str(c["image"])), spec, source=str(c["image"]))
            except DetectionError as exc:
                console.print(f"[yellow]skipped:[/] {exc}", soft_wrap=True)
                continue
            pose = np.array(
                [
                    float(c["x_mm"]),
                    float(c["y_mm"]),
                    np.deg2rad(float(c["pan_deg"])),
                    np.deg2rad(float(c["tilt_deg"])),
                    np.deg2rad(float(c.get("turntable_deg", 0.0))),
                ]
            )
            obs.append(GantryObservation(pose, det.grid, source=str(c["image"])))
        geom = solve_gantry(obs, spec, lens)
        with staged_output(out) as tmp:
            geom.save(tmp)
        t = Table(title=f"gantry geometry ({geom.n_captures} captures, rms {geom.rms_px:.3f} px)")
        t.add_column("quantity")
        t.add_column("value", justify="right")
        for k, v in geom.report().items():
            t.add_row(k, f"{v:.4f}")
        for k, v in geom.sigma.items():
            t.add_row(f"σ {k}", f"{v:.3g}")
        console.print(t)
        console.print(f"wrote [bold]{out}[/]")


@calibrate_app.command("plan")
def plan(
    board: Annotated[Path, typer.Option("--board", help="board.yaml")],
    camera: Annotated[Path | None, typer.Option(
        help="lens .cameramodel (a gantry set needs the fitted lens)")] = None,
    lens: Annotated[bool, typer.Option(
        "--lens", help="plan a lens (intrinsics) set instead: the board over the whole "
        "imager, from a pinhole guess (--camera, else the rig file's camera)")] = False,
    rig: Annotated[Path | None, typer.Option(
        help="rig file whose camera is the pinhole guess for --lens")] = None,
    out: Annotated[Path, typer.Option(help="pose list YAML")] = Path("gantry-poses.yaml"),
    n_poses: Annotated[int, typer.Option(help="number of poses")] = 40,
    x_travel_mm: Annotated[tuple[float, float], typer.Option(help="x travel, mm")] = (
        -400.0,
        400.0,
    ),
    y_travel_mm: Annotated[tuple[float, float], typer.Option(help="y travel, mm")] = (
        -200.0,
        200.0,
    ),
    board_distance_mm: Annotated[float, typer.Option(help="home camera to board, mm")] = 500.0,
) -> None:
    """Propose a well-conditioned calibration pose set for a rig's travel: a gantry set
    (needs the fitted lens, --camera) or, with --lens, a lens set (the board in every part
    of the imager, planned from a pinhole guess). Run it with a calibration recipe.

    Example:
    lightslab calibrate plan --board board.yaml --lens --out lens-poses.yaml
    """
    from lightslab.calibration import (
        GantryNominal,
        LensModel,
        load_board,
        plan_gantry_poses,
        plan_lens_poses,
    )

    with user_errors():
        check_output(out)
        spec = load_board(board)
        nominal = GantryNominal(turntable_point_mm=(0.0, 0.0, board_distance_mm))
        predicted: dict[str, float] = {}
        if lens:
            if camera is not None:
                guess = LensModel.from_cameramodel(camera)
            else:
                from lightslab.simulation import load_rig

                c = load_rig(rig or Path(__file__).resolve().parents[2] / "configs" / "rigs"
                             / "sim.yaml").camera
                guess = LensModel.pinhole(c.fx, c.fy, c.cx_px, c.cy_px, c.width, c.height)
            poses = plan_lens_poses(spec, guess, x_travel_mm=x_travel_mm,
                                    y_travel_mm=y_travel_mm, n_poses=n_poses, nominal=nominal)
        else:
            if camera is None:
                raise typer.BadParameter("a gantry set needs the fitted lens: give --camera "
                                         "CAM.cameramodel (or --lens to plan the lens set "
                                         "first)", param_hint="--camera")
            p = plan_gantry_poses(spec, LensModel.from_cameramodel(camera),
                                  x_travel_mm=x_travel_mm, y_travel_mm=y_travel_mm,
                                  n_poses=n_poses, nominal=nominal)
            poses, predicted = p.poses, p.predicted_sigma
        prefix = "lens" if lens else "gantry"
        caps = [
            {
                "image": f"{prefix}-{i:03d}.png",
                "x_mm": float(r[0]),
                "y_mm": float(r[1]),
                "pan_deg": float(np.degrees(r[2])),
                "tilt_deg": float(np.degrees(r[3])),
                "turntable_deg": float(np.degrees(r[4])),
            }
            for i, r in enumerate(poses)
        ]
        doc: dict[str, object] = {"kind": prefix, "captures": caps}
        if predicted:
            doc["predicted_sigma"] = predicted
        with staged_output(out) as tmp:
            tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
        msg = f"wrote {len(caps)} {prefix} poses to [bold]{out}[/]"
        if predicted:
            msg += (f"; predicted σ pan point {predicted['pan_point_mm']:.3f} mm, tilt point "
                    f"{predicted['tilt_point_mm']:.3f} mm at 0.1 px corner noise")
        console.print(msg)


def register(app: typer.Typer) -> None:
    app.command("board")(board)
    app.add_typer(calibrate_app, name="calibrate")
