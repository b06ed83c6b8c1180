"""``mauv perceive …``: structured-light perception (thesis ch. 8): render a camera frame of the
projected light at a pose in a world and read the pose back from the image."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from mauv.cli_common import console, fail
from mauv.core.config import enable_compilation_cache
from mauv.io.config import ConfigError

perceive_app = typer.Typer(help="Structured-light perception: rendered camera frames and the pose read from them.",
                           no_args_is_help=True)


def _triple(text: Optional[str], name: str):
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        fail(f"--{name} {text!r}: give three comma-separated numbers, e.g. 1.0,0.01,1.0")
    return values


@perceive_app.command("render")
def render_cmd(
    world: Annotated[str, typer.Option(help="Shipped world (straight, channel, lab) or a world .toml file.")] = "straight",
    rig: Annotated[Optional[str], typer.Option(help="Perception rig (r1_pipe, r1_channel) or a rig .toml file; default: r1_channel in a channel world, else r1_pipe.")] = None,
    position: Annotated[Optional[str], typer.Option(help="Body origin N,E,D in m (default: on the first pipe's centerline, --along m in).")] = None,
    euler_deg: Annotated[Optional[str], typer.Option("--euler-deg", help="Body roll,pitch,yaw in degrees (default: level, along the pipe).")] = None,
    along: Annotated[Optional[float], typer.Option(help="Default pose: metres along the world's first pipe.")] = None,
    seed: Annotated[int, typer.Option(help="PRNG seed of the sensor noise.")] = 0,
    out: Annotated[Path, typer.Option(help="Folder under which the run folder is created.")] = Path("runs"),
) -> None:
    """Render the rig's camera frame of the projected light on the world's walls (ray-cast,
    radiometry, shot/read noise, blur), detect the light curves and estimate the pose from them
    (pipe: radial offset and axis; channel: each wall's normal and distance). Writes frame.png,
    overlay.png (detections coloured by projector) and summary.json (truth, estimate, errors)."""
    from mauv.io.perceive_run import render_run

    enable_compilation_cache()
    rig_name = rig or ("r1_channel" if "channel" in Path(world).stem else "r1_pipe")
    try:
        folder, s = render_run(world, rig_name, out, position=_triple(position, "position"),
                               euler_deg=_triple(euler_deg, "euler-deg"), along=along, seed=seed)
    except (ConfigError, ValueError) as exc:
        fail(str(exc))
    pose = s["pose"]
    if pose["solver"] == "cone–cylinder":
        console.print(f"pipe pose: reliable {pose['reliable']} ({pose['reason']}); offset error "
                      f"{pose['offset_error_mm']:.3f} mm, axis error {pose['axis_error_deg']:.3f}°")
    else:
        for w in pose["walls"]:
            console.print(f"wall of {w['projector']}: reliable {w['reliable']} ({w['reason']}), distance {1e3 * w['distance_m']:.2f} mm")
    console.print(f"render {1e3 * s['render_s']:.0f} ms (incl. compilation), features + pose {1e3 * s['features_pose_s']:.0f} ms")
    console.print(f"written to {folder}")
