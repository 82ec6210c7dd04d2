"""The ``quaddqn`` command line: a thin click layer over plain functions that tests call.

Every error a user can cause is a :class:`~quaddqn.errors.QuaddqnError`; it is printed as one
line on stderr and the process exits with code 2, never with a traceback.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from quaddqn.errors import QuaddqnError
from quaddqn.seeds import EVAL_SEED_STRIDE, EVAL_SEEDS

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _usage_error(exc: click.UsageError) -> None:
    """A bad flag or value as one line on stderr (click prints three)."""
    hint = f" (see {exc.ctx.command_path} --help)" if exc.ctx is not None else ""
    click.echo(f"quaddqn: error: {exc.format_message()}{hint}", err=True)


class _Group(click.Group):
    """A click group that turns project errors into one line on stderr and exit code 2."""

    def make_context(self, info_name, args, parent=None, **extra) -> click.Context:
        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except click.exceptions.NoArgsIsHelpError:
            raise
        except click.UsageError as exc:  # the group's own flags, e.g. quaddqn --bogus
            _usage_error(exc)
            sys.exit(EXIT_USAGE)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except QuaddqnError as exc:
            click.echo(f"quaddqn: error: {exc}", err=True)
            ctx.exit(EXIT_USAGE)
        except click.exceptions.NoArgsIsHelpError:
            raise
        except click.UsageError as exc:  # a subcommand's flags and values
            _usage_error(exc)
            ctx.exit(EXIT_USAGE)
        except OSError as exc:  # the net under paths no command checked up front
            if exc.filename is None:
                raise
            click.echo(f"quaddqn: error: {exc.filename}: {exc.strerror}", err=True)
            ctx.exit(EXIT_USAGE)
        except KeyboardInterrupt:
            click.echo("quaddqn: interrupted", err=True)
            ctx.exit(EXIT_INTERRUPTED)


def _writable(path: Path, flag: str, folder: bool = False) -> Path:
    """``path`` once the folder it goes in (``path`` itself for ``folder``) exists and is
    writable, so that an output that cannot be written fails before the work, naming ``flag``."""
    target = path if folder else path.parent
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuaddqnError(
            f"{path}: {flag}: cannot create the folder {target}: {exc.strerror}"
        ) from None
    if not os.access(target, os.W_OK):
        raise QuaddqnError(f"{path}: {flag}: the folder {target} is not writable")
    return path


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="quaddqn")
def main() -> None:
    """Train a quadcopter to fly through cluttered arenas from its depth camera (Double DQN)."""


# ---------------------------------------------------------------- learning jobs

_arena_option = click.option("--arena", default=None, help="Built-in arena name or a path.")
_zone_option = click.option(
    "--zone", default=None, help="Zone, a list (A,B) or 'all' (random per episode)."
)


def _device(name: str) -> str:
    if name == "auto":
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise QuaddqnError("--device: cuda is not available on this machine")
    return name


@main.command()
@_arena_option
@_zone_option
@click.option(
    "--episodes",
    type=click.IntRange(min=1),
    default=None,
    help="Finished episodes to train for (default 1000).",
)
@click.option(
    "--steps",
    type=click.IntRange(min=1),
    default=None,
    help="Env steps to train for, summed over drones.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--run-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Run folder (default runs/ARENA-ZONE-seedS-TIME).",
)
@click.option(
    "--config",
    "config_files",
    type=click.Path(dir_okay=False, path_type=Path),
    multiple=True,
    help="TOML file with [env], [dqn] and [run] tables; repeat it to layer files (later keys win).",
)
@click.option(
    "--resume",
    "resume_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Continue the run in this folder where it stopped.",
)
@click.option(
    "--init",
    "init_ckpt",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Start from this checkpoint's network (pretraining); epsilon then starts at 0.3 "
    "unless the config sets dqn.eps_start. Trains the zone alone.",
)
@click.option(
    "--curriculum/--no-curriculum",
    default=True,
    show_default=True,
    help="Train the zone's curriculum (e.g. wobbles D: zones A and B, then D), or the zone alone.",
)
@click.option(
    "--device", type=click.Choice(["auto", "cpu", "cuda"]), default="cpu", show_default=True
)
@click.option(
    "--num-envs",
    type=click.IntRange(min=1),
    default=None,
    help="Drones collecting in parallel (default 4).",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def train(
    arena,
    zone,
    episodes,
    steps,
    seed,
    run_dir,
    config_files,
    resume_dir,
    init_ckpt,
    curriculum,
    device,
    num_envs,
    quiet,
) -> None:
    """Train a Double DQN agent on an arena zone (its curriculum, where it has one)."""
    from quaddqn import jobs

    if resume_dir is not None:
        given = (arena, zone, init_ckpt, run_dir, num_envs)
        if config_files or any(v is not None for v in given):
            raise QuaddqnError(
                "--resume: continues with the run's own config; give only "
                "--episodes/--steps to extend its budget"
            )
        job = jobs.resume(resume_dir, episodes=episodes, steps=steps, echo=click.echo)
        if job.finished:
            click.echo(f"nothing left to train; best.pt in {resume_dir}")
            return
    else:
        layers, chosen = jobs.config_layers(config_files)
        plan = jobs.plan(
            layers,
            chosen=chosen,
            arena=arena,
            zone=zone,
            episodes=episodes,
            steps=steps,
            seed=seed,
            device=_device(device),
            num_envs=num_envs,
            init_ckpt=init_ckpt,
            curriculum=curriculum,
            source=" + ".join(f.name for f in config_files) or "config",
        )
        job = jobs.start(plan, run_dir if run_dir is not None else plan.default_run_dir(),
                         echo=click.echo)  # fmt: skip
    summary = job.run(progress=not quiet, echo=click.echo)
    where_to = job.run_dir
    rate = summary["recent_success_rate"]
    shown = "-" if rate is None else f"{100 * rate:.1f}%"
    phase = f" (phase {summary['phase']})" if "phase" in summary else ""
    click.echo(
        f"{'interrupted' if summary['interrupted'] else 'finished'}{phase}: "
        f"{summary['episodes']} episodes, {summary['global_step']} steps, "
        f"{summary['wall_s']:.0f} s; recent success {shown}; "
        f"checkpoints in {where_to}"
    )
    if summary["interrupted"]:
        click.echo(f"continue with: quaddqn train --resume {where_to}")
        sys.exit(EXIT_INTERRUPTED)
    best = where_to / "best.pt"
    if best.is_file():
        from quaddqn.checkpoint import load_checkpoint
        from quaddqn.selection import describe_pick

        line = describe_pick(load_checkpoint(best))
        if line is not None:
            click.echo(line)


@main.command()
@click.argument("sweep_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--address", default=None, help="A Ray cluster to run on (default: a local Ray).")
@click.option(
    "--max-concurrent",
    type=click.IntRange(min=1),
    default=None,
    help="Trials at once (default: as many as the CPUs hold, one CPU a trial); a --resume "
    "may change it, but on a cluster (--address) the sweep keeps the one it started with.",
)
@click.option("--resume", is_flag=True, help="Continue the interrupted sweep in its folder.")
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="The sweep's folder (default: the sweep file's [sweep] out, else runs/NAME).",
)
@click.option(
    "--device",
    type=click.Choice(["cpu", "cuda"]),
    default=None,
    help="cuda: a GPU a trial (default: the sweep file's, else cpu).",
)
@click.option(
    "--variant",
    "variants",
    multiple=True,
    help="Only this variant's trials (repeatable; default: every variant of the file).",
)
@click.option("--summary", is_flag=True, help="Only write the summary of the trials done.")
def sweep(sweep_file, address, max_concurrent, resume, out, device, variants, summary) -> None:
    """Train the grid of SWEEP_FILE (seeds, variants, zones) as Ray Tune trials, then
    summarise it (quaddqn/sweepfile.py: the file's keys)."""
    from quaddqn import sweep as sweeps
    from quaddqn.sweepfile import load

    loaded = load(sweep_file, device=device, out=out, variants=variants)
    if not summary:
        result = sweeps.run_sweep(loaded, address, max_concurrent, resume, echo=click.echo)
    written = sweeps.summarise(loaded)
    click.echo(written["markdown"].rstrip("\n"))
    click.echo("wrote " + ", ".join(str(p) for p in written["written"]))
    if summary:
        return
    again = f"quaddqn sweep {sweep_file} --resume" + (f" --out {out}" if out is not None else "")
    again += "".join(f" --variant {name}" for name in variants)
    if result["failed"]:
        name, why = result["failed"][0]
        raise QuaddqnError(
            f"{len(result['failed'])} of {result['trials']} trials failed ({name}: {why}); "
            f"their run folders keep their checkpoints; continue with: {again}"
        )
    if result["complete"] < result["trials"]:
        click.echo(
            f"interrupted: {result['complete']} of {result['trials']} trials finished; "
            f"continue with: {again}"
        )
        sys.exit(EXIT_INTERRUPTED)


def _policy_from(
    ckpt: Path | None, policy: str | None, arena: str | None, zone: str | None, seed: int
):
    """(env config, policy callable, action labels) for a checkpoint or a baseline name."""
    import numpy as np

    from quaddqn.env import ACTION_SETS, NavConfig

    if (ckpt is None) == (policy is None):
        raise QuaddqnError("give a checkpoint or --policy, not both and not neither")
    if ckpt is not None:
        from quaddqn.agent import load_policy

        config, act = load_policy(ckpt, arena=arena, zone=zone)
    else:
        from quaddqn.policies import make_policy

        overrides = {k: v for k, v in (("arena", arena), ("zone", zone)) if v is not None}
        config = NavConfig.from_dict({**NavConfig().to_dict(), **overrides})
        act = make_policy(policy, config, np.random.default_rng(seed))
    actions = ACTION_SETS[config.action_set]
    return config, act, actions.labels()


def epsilon_greedy(act, n_actions: int, epsilon: float, seed: int):
    """``act`` with each drone's action replaced, with probability ``epsilon``, by a uniform
    random one; the draws come from a generator seeded by ``seed`` (two draws per drone a call,
    whatever ``act`` chose), so an evaluation with the same flags repeats exactly."""
    import numpy as np

    from quaddqn import schedules

    rng = np.random.default_rng([seed, 0x5EED])

    def noisy(obs):
        chosen = act(obs)  # every call, as a stateful policy expects
        return schedules.epsilon_greedy(lambda: chosen, len(chosen), n_actions, epsilon, rng)

    if hasattr(act, "bind"):  # a policy that sees the map is handed the simulator through it
        noisy.bind = act.bind
    return noisy


_policy_option = click.option(
    "--policy",
    type=click.Choice(["random", "straight", "reactive", "planner"]),
    default=None,
    help="Evaluate a baseline instead of a checkpoint.",
)


def _checkpoint(path: Path | None) -> Path | None:
    """A checkpoint given as a file, or a run folder (its ``best.pt``; a curriculum run still in
    progress: its newest phase's)."""
    if path is None or not path.is_dir():
        return path
    from quaddqn.curriculum import final_checkpoint

    best = final_checkpoint(path)
    if not best.is_file():
        raise QuaddqnError(f"{path}: best.pt: none in this folder yet (is it a run folder?)")
    return best


@main.command(name="eval")
@click.argument("ckpt", required=False, type=click.Path(path_type=Path))
@_policy_option
@_arena_option
@_zone_option
@click.option(
    "--episodes", type=click.IntRange(1, EVAL_SEED_STRIDE), default=100, show_default=True
)
@click.option(
    "--seed",
    type=click.IntRange(0, EVAL_SEEDS - 1),
    default=0,
    show_default=True,
    help="Evaluation seed (layouts kept apart from training and validation seeds).",
)
@click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the summary and every episode here.",
)
@click.option(
    "--record",
    "record_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Save every episode here for `quaddqn replay`.",
)
@click.option("--num-envs", type=click.IntRange(min=1), default=8, show_default=True)
@click.option(
    "--epsilon",
    type=click.FloatRange(0.0, 1.0),
    default=0.0,
    show_default=True,
    help="Take a random action with this probability (DQN's evaluation used 0.05); 0: greedy.",
)
@click.option(
    "--baselines",
    is_flag=True,
    help="Also fly the reactive and random baselines on the same episodes; print a table of all.",
)
@click.option(
    "--per-zone",
    is_flag=True,
    help="Fly --episodes in each zone of the list (each on the episodes `--zone Z` alone flies), "
    "not a zone drawn at random per episode.",
)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=None,
    help="torch and Numba threads (default: every core this process may use); 1 for "
    "evaluations side by side.",
)
def evaluate(
    ckpt,
    policy,
    arena,
    zone,
    episodes,
    seed,
    json_path,
    record_dir,
    num_envs,
    epsilon,
    baselines,
    per_zone,
    threads,
) -> None:
    """Evaluate checkpoint CKPT (a .pt file or a run folder: its best.pt), or --policy, on
    held-out episodes."""
    import json

    from quaddqn.arena import resolve_zones
    from quaddqn.bench import write_json
    from quaddqn.evaluate import format_comparison, format_table, summarise
    from quaddqn.files import zone_tag

    if baselines and ckpt is None:
        raise QuaddqnError("--baselines: compares a checkpoint with the baselines; give CKPT")
    if json_path is not None:
        _writable(json_path, "--json")
    if record_dir is not None:
        _writable(record_dir, "--record", folder=True)
    ckpt = _checkpoint(ckpt)
    if threads is not None:
        from quaddqn.train import set_threads

        set_threads(threads, threads)
    flights = [(arena, zone, record_dir)]
    if per_zone:  # the zones the spec (or the checkpoint's own) names, each flown alone
        config, _, _ = _policy_from(ckpt, policy, arena, zone, seed)
        labels = dict.fromkeys(label for label, _ in resolve_zones(config.arena, config.zone))
        flights = [(config.arena, z, record_dir and record_dir / zone_tag(z)) for z in labels]
    names = ("network", "reactive", "random") if baselines else ("network",)
    rows: dict[str, list[dict]] = {name: [] for name in names}
    for flight_arena, flight_zone, record in flights:
        flown_config, flown = _fly(
            ckpt, policy, flight_arena, flight_zone, episodes, seed, num_envs, epsilon, record,
            baselines,
        )  # fmt: skip
        for name in names:
            rows[name] += flown[name]
    if not per_zone:
        config = flown_config
    summary = {**summarise(rows["network"]), "epsilon": epsilon}
    who = str(ckpt) if ckpt is not None else f"policy {policy}"
    noise = f", epsilon {epsilon:g}" if epsilon > 0 else ""
    each = f", {episodes} episodes each" if per_zone else ""
    click.echo(f"{who} on {config.arena} zone {config.zone or 'default'}, seed {seed}{noise}{each}")
    click.echo(format_table(summary))
    document = {**summary, "rows": rows["network"]}
    if baselines:
        table = {name: summarise(rows[name]) for name in names}
        table["network"] = summary
        document["baselines"] = {name: table[name] for name in names[1:]}
        click.echo(
            f"\nthe same {episodes} episodes{' a zone' if per_zone else ''}, beside the baselines:"
        )
        click.echo(format_comparison(table))
    if json_path is not None:
        write_json(json.loads(json.dumps(document, default=str)), json_path)
        click.echo(f"wrote {json_path}")


def _fly(ckpt, policy, arena, zone, episodes, seed, num_envs, epsilon, record_dir, baselines):
    """The env config and the episode rows of one ``quaddqn eval`` flight of ``zone``:
    ``network`` (the checkpoint or ``--policy``), and with ``baselines`` the ``reactive`` and
    ``random`` policies on the same episodes; every policy made afresh, so that a zone flies as
    it does alone."""
    import numpy as np

    from quaddqn.evaluate import run_episodes
    from quaddqn.policies import make_policy

    config, act, labels = _policy_from(ckpt, policy, arena, zone, seed)
    if epsilon > 0:
        act = epsilon_greedy(act, len(labels), epsilon, seed)
    flown = {
        "network": run_episodes(
            config, act, episodes, seed=seed, num_envs=num_envs, record_dir=record_dir
        )
    }
    for name in ("reactive", "random") if baselines else ():
        baseline = make_policy(name, config, np.random.default_rng(seed))
        flown[name] = run_episodes(config, baseline, episodes, seed=seed, num_envs=num_envs)
    return config, flown


@main.command()
@click.argument("source", required=False, type=click.Path(path_type=Path))
@_policy_option
@_arena_option
@_zone_option
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="FILE.gif or FILE.mp4, or FILE.html: a 3D replay page that opens offline in a browser",
)
def replay(source, policy, arena, zone, seed, out) -> None:
    """Draw an episode of SOURCE (a checkpoint, a run folder, or a recorded .npz) or --policy
    to GIF/MP4, or to a 3D replay page (.html)."""
    import tempfile

    from quaddqn.evaluate import run_episodes
    from quaddqn.recording import Recording
    from quaddqn.viz.playback import check_video_path, write_video
    from quaddqn.viz.web import is_html

    _writable(out if is_html(out) else check_video_path(out), "--out")
    labels = None
    if source is not None and source.suffix == ".npz":
        if policy is not None:
            raise QuaddqnError("--policy: give a recording or a policy, not both")
        recording = Recording.load(source)
    else:
        config, act, labels = _policy_from(_checkpoint(source), policy, arena, zone, seed)
        with tempfile.TemporaryDirectory() as tmp:
            run_episodes(config, act, 1, seed=seed, num_envs=1, record_dir=Path(tmp))
            recording = Recording.load(Path(tmp) / "episode_0000.npz")
    if is_html(out):
        from quaddqn.viz.web import write_replay_page

        size = write_replay_page(recording, out, labels)
        click.echo(
            f"wrote {out} ({len(recording)} steps, {recording.end_reason or 'no end'}, "
            f"{size / 1e6:.1f} MB)"
        )
        return
    frames = write_video(recording, out, labels)
    click.echo(f"wrote {out} ({frames} frames, {recording.end_reason or 'no end'})")


@main.command()
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder for the PNGs (default RUN_DIR/plots).",
)
@click.option(
    "--window",
    type=click.IntRange(min=1),
    default=50,
    show_default=True,
    help="Episodes in the rolling mean.",
)
def plot(run_dir, out_dir, window) -> None:
    """Plot a run's learning curves and the paper's roll/pitch/yaw figures."""
    from quaddqn.viz.plots import plot_run

    if out_dir is not None:
        _writable(out_dir, "--out", folder=True)
    for path in plot_run(run_dir, out_dir, window):
        click.echo(f"wrote {path}")


@main.group(cls=_Group)
def bench() -> None:
    """Benchmarks: render, physics, env, train (figures as throughputs, with threads used)."""


def _bench_report(result: dict, json_path: Path | None) -> None:
    from quaddqn.bench import report

    report(result, json_path, echo=click.echo)


_json_option = click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the figures to this JSON file.",
)


@bench.command(name="render")
@click.option("--arena", "arena_name", default="wobbles", show_default=True, help="Arena.")
@click.option("--zone", default="D", show_default=True, help="Zone of the arena.")
@click.option(
    "--poses", default=16, show_default=True, type=click.IntRange(min=1), help="Poses per call."
)
@_json_option
def bench_render(arena_name: str, zone: str, poses: int, json_path: Path | None) -> None:
    """Depth frames per second of the ray caster (84x84), batched and one pose per call."""
    from quaddqn.bench.render import run

    _bench_report(run(arena=arena_name, zone=zone, poses=poses), json_path)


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


@bench.command(name="env")
@click.option("--arena", "arena_name", default="wobbles", show_default=True, help="Arena.")
@click.option("--zone", default="D", show_default=True, help="Zone of the arena.")
@click.option(
    "--drones",
    type=click.IntRange(min=1),
    default=16,
    show_default=True,
    help="Drones of the batched env.",
)
@click.option(
    "--seconds",
    type=click.FloatRange(min=0.0, min_open=True),
    default=3.0,
    show_default=True,
    help="Wall-clock seconds each figure is timed over (best of 3 windows).",
)
@_json_option
def bench_env(
    arena_name: str, zone: str, drones: int, seconds: float, json_path: Path | None
) -> None:
    """Env steps per second: one QuadNavEnv and the batched NavVectorEnv (random actions)."""
    from quaddqn.bench.env import run

    _bench_report(run(arena=arena_name, zone=zone, drones=drones, seconds=seconds), json_path)


@bench.command(name="train")
@click.option("--arena", "arena_name", default="wobbles", show_default=True, help="Arena.")
@click.option("--zone", default="A", show_default=True, help="Zone of the arena.")
@click.option(
    "--steps",
    type=click.IntRange(min=1),
    default=4000,
    show_default=True,
    help="Env steps (summed over drones) timed once learning runs.",
)
@_json_option
def bench_train(arena_name: str, zone: str, steps: int, json_path: Path | None) -> None:
    """Env steps per second while the default Double DQN learns (SB3 side by side:
    benchmarks/bench_train_sb3.py)."""
    from quaddqn.bench.train import run

    _bench_report(run(arena=arena_name, zone=zone, steps=steps), json_path)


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
            layout = f"{n_obstacles} obstacles, {len(zone.scene.movers)} moving"
            if zone.generate is not None:
                layout = f"generated: {zone.generate.family}, a new layout every episode"
            click.echo(
                f"  {zone.name}{mark}: {zone.description} "
                f"[{layout}, {goal}, {len(zone.checkpoints)} checkpoints]"
            )


@arena.command(name="show")
@click.argument("name")
@click.option("--zone", "zone", default=None, help="Zone to draw (default: all zones).")
@click.option(
    "--seed",
    type=int,
    default=None,
    help="Draw the layout of the episode reset with this seed (default: the nominal layout; "
    "seed 0 for a generated zone).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="PNG file to write, or FILE.html: a 3D page that opens offline in a browser.",
)
def arena_show(name: str, zone: str | None, seed: int | None, out: Path) -> None:
    """Draw a top-down map of arena NAME (a built-in name or a path) to a PNG, or show it in
    3D on a page (.html)."""
    from quaddqn import arena as arenas
    from quaddqn.viz.maps import draw_map
    from quaddqn.viz.web import is_html, write_arena_page

    _writable(out, "--out")
    loaded = arenas.drawn(arenas.load(name), seed)
    zones = [loaded.zone(zone).name] if zone else list(loaded.zones)
    if is_html(out):
        write_arena_page(loaded, zones, out)
    else:
        draw_map(loaded, zones, out)
    click.echo(f"wrote {out}")


@arena.command(name="stats")
@click.argument("name")
@click.option("--zone", "zone", default="all", show_default=True, help="Zones: D, A,B or all.")
@click.option(
    "--layouts",
    type=click.IntRange(min=1),
    default=50,
    show_default=True,
    help="Layouts a zone: the episodes reset with seeds SEED, SEED+1, ...",
)
@click.option("--seed", type=int, default=0, show_default=True, help="The first layout's seed.")
def arena_stats(name: str, zone: str, layouts: int, seed: int) -> None:
    """How crowded the zones of arena NAME are: obstacles, obstacles per 100 m² of ground, the
    share of ground they block at flight altitude and the fastest mover (mean, and least-most
    over the layouts)."""
    from quaddqn import arena as arenas
    from quaddqn.density import TABLE_HEADER, table_row, zone_density

    loaded = arenas.load(name)
    names = loaded.zone_names(zone)
    click.echo(
        f"{loaded.name}: {layouts} layout{'s' if layouts > 1 else ''} a zone from seed {seed}"
    )
    click.echo(TABLE_HEADER)
    for zone_name in names:
        click.echo(table_row(zone_density(loaded.zone(zone_name), layouts, seed)))


@arena.command(name="generate")
@click.argument("name")
@click.option("--zone", "zone", default=None, help="Zone to draw (default: the default zone).")
@click.option("--seed", type=int, default=0, show_default=True, help="The episode's reset seed.")
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Arena file (.toml) to write: the drawn layout, fixed.",
)
def arena_generate(name: str, zone: str | None, seed: int, out: Path) -> None:
    """Freeze the layout that zone ZONE of arena NAME draws for seed SEED as a plain arena file."""
    import tomli_w

    from quaddqn import arena as arenas
    from quaddqn.files import write_text

    if out.suffix.lower() != ".toml":
        raise QuaddqnError(f"{out}: --out: an arena file ends in .toml")
    _writable(out, "--out")
    loaded = arenas.load(name)
    frozen = arenas.freeze(loaded.zone(zone), seed)
    note = f"zone {frozen.name} of {loaded.name}, drawn for seed {seed}"
    document = arenas.zone_document(f"{loaded.name}-{frozen.name}-{seed}", frozen, note)
    write_text(out, tomli_w.dumps(document))
    n = len(frozen.scene.boxes) + len(frozen.scene.cylinders)
    click.echo(
        f"wrote {out} (zone {frozen.name}: {n} obstacles, {len(frozen.scene.movers)} moving)"
    )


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
    from quaddqn.viz.mesh import export_mesh

    _writable(out, "--out")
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
    from quaddqn.sim.raycast import Camera, render_scene

    suffix = out.suffix.lower()
    if suffix not in (".png", ".npy"):
        raise QuaddqnError(f"{out}: --out: unknown depth format {out.suffix!r} (use .png or .npy)")
    _writable(out, "--out")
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
