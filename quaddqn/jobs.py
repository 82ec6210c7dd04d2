"""A training job as ``quaddqn train`` runs it, for the command line and for sweeps alike.

:func:`plan` turns config layers and the command line's choices into what a run trains (one
config, or a curriculum's phases); :func:`start` makes the run folder of a plan and
:func:`resume` reopens one; :meth:`Job.run` trains it. ``quaddqn train`` and every trial of
``quaddqn sweep`` (:mod:`quaddqn.sweep`) go through these same functions, so that a trial's run
folder is the one ``quaddqn train`` would write with the same seed and config.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from quaddqn.errors import QuaddqnError
from quaddqn.files import zone_tag


@dataclass
class Plan:
    """What a new run trains: ``phases`` (a curriculum: ``(name, config data)`` each) or
    ``config`` (one run), from ``seed``, optionally from the network of ``init_ckpt``."""

    seed: int
    config: object | None = None  # a TrainConfig when there are no phases
    phases: list | None = None  # curriculum.PlannedPhase each
    init_ckpt: Path | None = None
    zone: str | None = None  # the zone spec of the run (the arena's default when it names none)
    arena: str = ""

    def default_run_dir(self) -> Path:
        """``runs/ARENA-ZONE-seedS-TIME``, as ``quaddqn train`` names a run without
        ``--run-dir``."""
        stamp = time.strftime("%Y%m%d-%H%M%S")
        tag = zone_tag(self.zone)
        return Path("runs") / f"{Path(self.arena).stem}-{tag}-seed{self.seed}-{stamp}"


def config_layers(config_files) -> tuple[list[tuple[str, dict]], object | None]:
    """The ``(name, table)`` layers of ``--config`` files in order, and the curriculum the last
    file with a ``[curriculum]`` table gives (``None``: none does)."""
    from quaddqn import curriculum as curricula
    from quaddqn.runconfig import load_config_file

    layers, chosen = [], None
    for config_file in config_files:
        layer = load_config_file(config_file)
        if "curriculum" in layer:
            chosen = curricula.parse(layer.pop("curriculum"), Path(config_file).name)
        layers.append((Path(config_file).name, layer))
    return layers, chosen


def zone_of(data: dict) -> str:
    """The zone spec a train config names (the arena's default zone when it names none)."""
    from quaddqn import arena as arenas

    zone = data["env"].get("zone")
    return zone if zone is not None else arenas.load(data["env"]["arena"]).default_zone


def plan(
    layers: list[tuple[str, dict]] = (),
    *,
    chosen=None,
    arena: str | None = None,
    zone: str | None = None,
    episodes: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    device: str = "cpu",
    num_envs: int | None = None,
    threads: int | None = None,
    init_ckpt: Path | None = None,
    curriculum: bool = True,
    source: str = "config",
) -> Plan:
    """What ``quaddqn train`` trains for these choices: the defaults, the config ``layers``
    (``(source, table)``, later winning), then the command line's (``arena`` ... ``threads``);
    the zone's curriculum (or ``chosen``, a config file's) unless ``curriculum`` is false or the
    run starts from ``init_ckpt``. Every config is checked: errors name the layer."""
    from quaddqn import arena as arenas
    from quaddqn import curriculum as curricula
    from quaddqn.runconfig import TrainConfig

    overrides: dict = {"env": {}, "dqn": {"seed": seed}, "run": {"device": device}}
    if arena is not None:
        overrides["env"]["arena"] = arena
    if zone is not None:
        overrides["env"]["zone"] = zone
    if num_envs is not None:
        overrides["run"]["num_envs"] = num_envs
    if threads is not None:
        overrides["run"]["threads"] = threads
    pretrained = init_ckpt is not None
    layers = list(layers)
    data = TrainConfig.layer(layers, overrides, pretrained=pretrained)
    zone_spec = zone_of(data)
    phases = None
    if curriculum and not pretrained:
        if chosen is None:
            chosen = curricula.builtin(arenas.resolve(data["env"]["arena"]), zone_spec)
        if chosen is not None and chosen.enabled:
            phases = curricula.plan(chosen, layers, overrides, episodes, steps)
            for phase in phases:  # checked now, before any folder is made
                TrainConfig.from_dict(phase.config, source=f"curriculum phase {phase.name}")
    if phases is None and (episodes is not None or steps is not None):
        data["run"]["episodes"] = episodes or 0
        data["run"]["steps"] = steps or 0
    config = TrainConfig.from_dict(data, source=source)
    arena_name = config.env.arena
    if phases is not None:
        return Plan(seed=seed, phases=phases, zone=zone_spec, arena=arena_name)
    return Plan(seed=seed, config=config, init_ckpt=init_ckpt, zone=zone_spec, arena=arena_name)


def holds_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a run that ``--resume`` continues."""
    from quaddqn import curriculum as curricula

    return (Path(run_dir) / "resume.pt").exists() or curricula.is_curriculum_dir(run_dir)


@dataclass
class Job:
    """A run ready to train in ``run_dir``: a curriculum's ``runner`` or one ``trainer``."""

    run_dir: Path
    runner: object | None = None
    trainer: object | None = None

    @property
    def finished(self) -> bool:
        """A curriculum run whose phases have all finished (a single run ends when run)."""
        return self.runner is not None and self.runner.state["finished"] == len(self.runner.phases)

    def run(
        self,
        progress: bool = True,
        echo: Callable[[str], None] = print,
        on_validation: Callable[[dict], None] | None = None,
    ) -> dict:
        """Train until the budget is spent or a signal stops it; the trainer's summary.
        ``on_validation`` is called with every validation's summary (a curriculum's with its
        ``phase``)."""
        if self.runner is not None:
            return self.runner.run(progress=progress, echo=echo, on_validation=on_validation)
        self.trainer.on_validation = on_validation
        return self.trainer.run(progress=progress)


def start(plan: Plan, run_dir: Path, echo: Callable[[str], None] = print) -> Job:
    """A new run of ``plan`` in ``run_dir`` (refused where ``run_dir`` holds a run already)."""
    from quaddqn import curriculum as curricula
    from quaddqn import train as training

    run_dir = Path(run_dir)
    if holds_run(run_dir):
        raise QuaddqnError(
            f"{run_dir}: --run-dir: holds a run already; continue it with --resume {run_dir}"
        )
    if plan.phases is not None:
        runner = curricula.CurriculumRun.create(run_dir, plan.phases, plan.seed)
        echo(f"training in {run_dir}; {runner.describe()}")
        return Job(run_dir, runner=runner)
    trainer = training.Trainer(plan.config, run_dir, seed=plan.seed, init_checkpoint=plan.init_ckpt)
    trainer.start()
    echo(f"training in {run_dir}")
    echo(trainer.compute.describe())
    return Job(run_dir, trainer=trainer)


def resume(
    run_dir: Path,
    episodes: int | None = None,
    steps: int | None = None,
    echo: Callable[[str], None] = print,
) -> Job:
    """The run in ``run_dir`` reopened where it stopped (``episodes`` / ``steps``: a new budget
    for a single run; a curriculum keeps its phases')."""
    from quaddqn import curriculum as curricula
    from quaddqn import train as training

    run_dir = Path(run_dir)
    if curricula.is_curriculum_dir(run_dir):
        if episodes is not None or steps is not None:
            newest = curricula.phase_dirs(run_dir)[-1]
            raise QuaddqnError(
                f"{run_dir}: --episodes/--steps: a curriculum run keeps its phases' budgets "
                f"({curricula.CURRICULUM_FILE}); give a phase more in its own folder, e.g. "
                f"--resume {newest} --episodes N"
            )
        runner = curricula.CurriculumRun.open(run_dir)
        done = runner.state["finished"]
        echo(f"resuming {run_dir}: {done} of {len(runner.phases)} phases finished")
        return Job(run_dir, runner=runner)
    trainer = training.resume(run_dir, episodes=episodes, steps=steps)
    echo(f"resuming {run_dir} at episode {trainer.episodes}, step {trainer.global_step}")
    echo(trainer.compute.describe())
    return Job(run_dir, trainer=trainer)
