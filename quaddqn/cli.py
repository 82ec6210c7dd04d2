"""The ``quaddqn`` command line: a thin click layer over plain functions that tests call.

Every error a user can cause is a :class:`~quaddqn.errors.QuaddqnError`; it is printed as one
line on stderr and the process exits with code 2, never with a traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from quaddqn.errors import QuaddqnError

EXIT_USAGE = 2
EXIT_NOT_BUILT = 3


class _Group(click.Group):
    """A click group that turns project errors into one line on stderr and exit code 2."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except QuaddqnError as exc:
            click.echo(f"quaddqn: error: {exc}", err=True)
            ctx.exit(EXIT_USAGE)


def _not_built(what: str) -> None:
    click.echo(f"quaddqn: {what} is not built yet", err=True)
    sys.exit(EXIT_NOT_BUILT)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="quaddqn")
def main() -> None:
    """Train a quadcopter to fly through cluttered arenas from its depth camera (Double DQN)."""


# ---------------------------------------------------------------- learning jobs


@main.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def train() -> None:
    """Train a Double DQN agent on an arena zone (not built yet)."""
    _not_built("train")


@main.command(
    name="eval", context_settings={"ignore_unknown_options": True, "allow_extra_args": True}
)
def evaluate() -> None:
    """Evaluate a checkpoint or a baseline policy (not built yet)."""
    _not_built("eval")


@main.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def replay() -> None:
    """Render an episode of a checkpoint or policy to GIF/MP4 (not built yet)."""
    _not_built("replay")


@main.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
def plot() -> None:
    """Plot a run folder's learning curves and the paper's figures (not built yet)."""
    _not_built("plot")


@main.group(cls=_Group)
def bench() -> None:
    """Benchmarks: render, physics, env, train (figures as throughputs, with threads used)."""


def _bench_report(result: dict, json_path: Path | None) -> None:
    from quaddqn.bench import write_json

    for key, value in result.items():
        shown = f"{value:,.1f}" if isinstance(value, float) else value
        click.echo(f"{key}: {shown}")
    if json_path is not None:
        write_json(result, json_path)


_json_option = click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the figures to this JSON file.",
)


@bench.command(
    name="render", context_settings={"ignore_unknown_options": True, "allow_extra_args": True}
)
def bench_render() -> None:
    """Depth frames per second of the ray caster (not built yet)."""
    _not_built("bench render")


@bench.command(name="physics")
@click.option("--drones", default=1024, show_default=True, help="Drones flown at once.")
@click.option(
    "--seconds", default=2.0, show_default=True, help="Simulated seconds each drone flies."
)
@click.option("--arena", "arena_name", default="blocks", show_default=True, help="Arena.")
@click.option("--zone", default=None, help="Zone of the arena (default: its default zone).")
@_json_option
def bench_physics(
    drones: int, seconds: float, arena_name: str, zone: str | None, json_path: Path | None
) -> None:
    """Drone-substeps per second of the physics, flight controller and collision checks."""
    from quaddqn.bench.physics import run

    _bench_report(run(drones=drones, seconds=seconds, arena=arena_name, zone=zone), json_path)


@bench.command(
    name="env", context_settings={"ignore_unknown_options": True, "allow_extra_args": True}
)
def bench_env() -> None:
    """Env steps per second, one env and batched (not built yet)."""
    _not_built("bench env")


@bench.command(
    name="train", context_settings={"ignore_unknown_options": True, "allow_extra_args": True}
)
def bench_train() -> None:
    """Env steps per second while training, beside Stable-Baselines3 (not built yet)."""
    _not_built("bench train")


# ---------------------------------------------------------------- arenas


@main.group(cls=_Group)
def arena() -> None:
    """List, inspect and export arenas."""


@arena.command(name="list")
def arena_list() -> None:
    """List the built-in arenas and their zones."""
    from quaddqn import arena as arenas

    for name in arenas.builtin_names():
        loaded = arenas.load(name)
        click.echo(f"{name}: {loaded.description}")
        for zone in loaded.zones.values():
            mark = " (default)" if zone.name == loaded.default_zone else ""
            goal = "goal" if zone.has_goal else "no goal"
            n_obstacles = len(zone.scene.boxes) + len(zone.scene.cylinders)
            click.echo(
                f"  {zone.name}{mark}: {zone.description} "
                f"[{n_obstacles} obstacles, {len(zone.scene.movers)} moving, {goal}, "
                f"{len(zone.checkpoints)} checkpoints]"
            )


@arena.command(name="show")
@click.argument("name")
@click.option("--zone", "zone", default=None, help="Zone to draw (default: all zones).")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="PNG file to write.",
)
def arena_show(name: str, zone: str | None, out: Path) -> None:
    """Draw a top-down map of arena NAME (a built-in name or a path) to a PNG."""
    from quaddqn import arena as arenas
    from quaddqn.maps import draw_map

    loaded = arenas.load(name)
    zones = [loaded.zone(zone).name] if zone else list(loaded.zones)
    draw_map(loaded, zones, out)
    click.echo(f"wrote {out}")


@arena.command(name="export")
@click.argument("name")
@click.option("--zone", "zone", default=None, help="Zone to export (default: all zones).")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Mesh file to write: .glb, .obj, .stl or .ply.",
)
def arena_export(name: str, zone: str | None, out: Path) -> None:
    """Export arena NAME as a triangle mesh (trimesh)."""
    from quaddqn import arena as arenas
    from quaddqn.mesh import export_mesh

    loaded = arenas.load(name)
    zones = [loaded.zone(zone).name] if zone else list(loaded.zones)
    mesh = export_mesh(loaded, zones, out)
    click.echo(f"wrote {out} ({len(mesh.faces)} triangles)")


@arena.command(name="depth")
@click.argument("name")
@click.option("--zone", "zone", default=None, help="Zone to render (default: the default zone).")
@click.option("--pose", required=True, help="Camera pose X,Y,Z,YAW_DEG (m, m, m, degrees).")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="FILE.png (a picture with a colour scale) or FILE.npy (the (H, W) float32 depth in m).",
)
@click.option("--planar", is_flag=True, help="Planar depth (along the optical axis).")
@click.option(
    "--rig",
    type=click.Choice(["front", "wide"]),
    default="front",
    show_default=True,
    help="One front camera, or left|front|right side by side.",
)
def arena_depth(name: str, zone: str | None, pose: str, out: Path, planar: bool, rig: str) -> None:
    """Render the depth frame the drone's camera sees in arena NAME from a level pose."""
    import math

    import numpy as np

    from quaddqn import arena as arenas
    from quaddqn.raycast import Camera, render_scene

    suffix = out.suffix.lower()
    if suffix not in (".png", ".npy"):
        raise QuaddqnError(f"{out}: --out: unknown depth format {out.suffix!r} (use .png or .npy)")
    try:
        x, y, z, yaw_deg = (float(part) for part in pose.split(","))
    except ValueError:
        raise QuaddqnError(f"--pose: expected X,Y,Z,YAW_DEG (4 numbers), got {pose!r}") from None
    if not all(math.isfinite(v) for v in (x, y, z, yaw_deg)):
        raise QuaddqnError(f"--pose: must be finite numbers, got {pose!r}")
    loaded = arenas.load(name)
    scene = loaded.zone(zone).scene
    camera = Camera(planar=planar, rig=rig)
    yaw = math.radians(yaw_deg)
    depth = render_scene(scene, [x, y, z], [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], camera)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        if suffix == ".npy":
            np.save(out, depth)
        else:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots(figsize=(2.0 + 4.0 * depth.shape[1] / depth.shape[0], 4.0))
            shown = ax.imshow(depth, cmap="viridis_r", vmin=0.0, vmax=camera.max_range_m)
            fig.colorbar(shown, ax=ax, label="planar depth (m)" if planar else "depth (m)")
            ax.set_title(f"{loaded.name} {loaded.zone(zone).name} at {pose}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
            fig.savefig(out, dpi=100, bbox_inches="tight")
            plt.close(fig)
    except OSError as exc:
        raise QuaddqnError(f"{out}: --out: cannot write: {exc.strerror}") from None
    height, width = depth.shape
    click.echo(f"wrote {out} ({height}x{width}, {depth.min():.2f} to {depth.max():.2f} m)")



if __name__ == "__main__":
    main()
