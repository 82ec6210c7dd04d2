"""Sweep files: a grid of ``quaddqn train`` runs in one TOML file, read by ``quaddqn sweep``.

::

    [sweep]
    name = "ablations"              # default: the file's name without .toml
    out = "runs/ablations"          # the sweep's folder (default runs/NAME), from the current
                                    # folder; --out replaces it
    config = ["configs/base.toml"]  # base config layers (paths from the sweep file's folder)
    arenas = ["wobbles"]            # default: the configs' arena
    zones = ["D"]                   # zone specs ("A,B", "all"); default: the configs' zone
    seeds = [0, 1, 2]
    episodes = 0                    # the budget, as --episodes / --steps (0: the configs' or
    steps = 0                       # the curriculum's own)
    curriculum = true               # a zone's curriculum where it has one (--no-curriculum)
    num_envs = 0                    # drones per trial (0: the configs')
    cpus_per_trial = 1              # Ray CPUs a trial asks for; also its torch/Numba threads
    device = "cpu"                  # or "cuda" (a GPU a trial); --device replaces it

    [env]                           # settings layered over the base configs (also [dqn], [run])
    frame_stack = 4

    [curriculum]                    # the protocol's phases (replaces a zone's built-in one);
    [[curriculum.phases]]           # a config file's keys: quaddqn/curriculum.py, plus
    name = "AB"                     # config = [...] of files layered into the phase
    zone = "A,B"
    episodes = 300
    config = ["configs/wobbles_AB.toml"]

    [variants.protocol]             # a variant each; none: one variant, "base"
    [variants.dqn]
    config = ["configs/ablate_dqn.toml"]  # layered over the base, as a last --config
    [variants.dueling]
    dqn = { dueling = true }              # or keys inline ([env], [dqn], [run], [curriculum])

    [eval]                          # at the end of each trial, on held-out episodes
    episodes = 200                  # 0: no evaluation
    zones = ["D"]                   # default: the trial's zone (its last phase's)
    seed = 0
    latest = true                   # latest.pt too, beside best.pt

Every trial is the product of an arena, a zone, a variant and a seed, in that order of
nesting; :func:`load` checks every key and every trial's config, so that a bad file stops
with one line naming the file and the key before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quaddqn import config as configs
from quaddqn.errors import QuaddqnError, where
from quaddqn.files import zone_tag
from quaddqn.seeds import EVAL_SEED_STRIDE, EVAL_SEEDS

TABLES = ("sweep", "env", "dqn", "run", "curriculum", "variants", "eval")
TRAIN_TABLES = ("env", "dqn", "run")


def _name_ok(name: str) -> bool:
    return bool(name) and all(c.isalnum() or c in "-_" for c in name)


@dataclass(frozen=True)
class SweepTable:
    """The ``[sweep]`` table: the grid and the budget."""

    name: str = ""
    out: str = ""
    config: tuple[str, ...] = ()
    arenas: tuple[str, ...] = ()
    zones: tuple[str, ...] = ()
    seeds: tuple[int, ...] = (0,)
    episodes: int = 0
    steps: int = 0
    curriculum: bool = True
    num_envs: int = 0
    cpus_per_trial: int = 1
    device: str = "cpu"

    def __post_init__(self) -> None:
        configs.check(
            "sweep",
            self,
            [
                (self.name == "" or _name_ok(self.name), "name", "letters, digits, - or _"),
                (len(self.seeds) > 0, "seeds", "a non-empty array of integers"),
                (len(set(self.seeds)) == len(self.seeds), "seeds", "different seeds"),
                (all(s >= 0 for s in self.seeds), "seeds", "integers >= 0"),
                (len(set(self.zones)) == len(self.zones), "zones", "different zones"),
                (all(z.strip() for z in self.zones), "zones", "non-empty zone specs"),
                (len(set(self.arenas)) == len(self.arenas), "arenas", "different arenas"),
                (self.episodes >= 0, "episodes", ">= 0 (0: the configs' own)"),
                (self.steps >= 0, "steps", ">= 0 (0: the configs' own)"),
                (self.num_envs >= 0, "num_envs", ">= 0 (0: the configs' own)"),
                (self.cpus_per_trial >= 1, "cpus_per_trial", ">= 1"),
                (self.device in ("cpu", "cuda"), "device", '"cpu" or "cuda"'),
            ],
        )


@dataclass(frozen=True)
class EvalTable:
    """The ``[eval]`` table: the held-out evaluation at the end of every trial."""

    episodes: int = 200
    zones: tuple[str, ...] = ()
    seed: int = 0
    latest: bool = False
    num_envs: int = 8

    def __post_init__(self) -> None:
        configs.check(
            "eval",
            self,
            [
                (0 <= self.episodes <= EVAL_SEED_STRIDE, "episodes", f"in [0, {EVAL_SEED_STRIDE}]"),
                (0 <= self.seed < EVAL_SEEDS, "seed", f"in [0, {EVAL_SEEDS})"),
                (self.num_envs >= 1, "num_envs", ">= 1"),
                (len(set(self.zones)) == len(self.zones), "zones", "different zones"),
            ],
        )


@dataclass(frozen=True)
class Variant:
    """A ``[variants.NAME]`` table: config files and keys layered over the base."""

    description: str = ""
    config: tuple[str, ...] = ()
    env: dict = field(default_factory=dict)
    dqn: dict = field(default_factory=dict)
    run: dict = field(default_factory=dict)
    curriculum: dict = field(default_factory=dict)


@dataclass
class Sweep:
    """A checked sweep file: its settings and every trial (:func:`trial_specs`)."""

    path: Path
    table: SweepTable
    eval: EvalTable
    out: Path  # the sweep's folder, absolute
    trials: list[dict]

    @property
    def name(self) -> str:
        return self.table.name or self.path.stem


def load(
    path: Path,
    device: str | None = None,
    out: Path | None = None,
    variants: tuple[str, ...] = (),
) -> Sweep:
    """Read and check the sweep file at ``path``; ``device`` (``--device``) replaces
    ``[sweep] device``, ``out`` (``--out``) the sweep's folder, ``variants`` (``--variant``)
    keeps only those variants' trials. Every trial's config is checked
    (:func:`quaddqn.jobs.plan`)."""
    path = Path(path)
    source = path.name
    data = configs.read_toml(path)
    unknown = [key for key in data if key not in TABLES]
    if unknown:
        raise where(source, unknown[0], f"unknown table (use {', '.join(TABLES)})")
    for key in TABLES:
        if key in data and not isinstance(data[key], dict):
            raise where(source, key, f"must be a table, got {type(data[key]).__name__}")
    table = configs.from_dict(SweepTable, data.get("sweep", {}), source, "sweep")
    if device is not None:
        table = SweepTable(**{**_fields(table), "device": device})
    evaluation = configs.from_dict(EvalTable, data.get("eval", {}), source, "eval")
    here = path.parent
    base = [_file_layer(here, name, source, f"sweep.config[{i}]")
            for i, name in enumerate(table.config)]  # fmt: skip
    inline = {k: data[k] for k in TRAIN_TABLES if k in data}
    if inline:
        base.append((f"{source}: [{'], ['.join(inline)}]", inline))
    curriculum = None
    if "curriculum" in data:
        curriculum = _curriculum(data["curriculum"], here, source, "curriculum")
    trials: list[dict] = []
    parsed = {}
    for name, raw in (data.get("variants", {}) or {"base": {}}).items():
        if not _name_ok(name):
            raise where(source, f"variants.{name}", "a variant's name: letters, digits, - or _")
        variant = configs.from_dict(Variant, raw, source, f"variants.{name}")
        parsed[name] = variant
    for name in variants:
        if name not in parsed:
            raise QuaddqnError(
                f"--variant: {source} has no variant {name!r} (its variants: {', '.join(parsed)})"
            )
    if variants:
        parsed = {name: variant for name, variant in parsed.items() if name in variants}
    # --out, else [sweep] out, else runs/NAME; absolute (Ray Tune's storage must be)
    out_dir = Path(
        out if out is not None else table.out or Path("runs") / (table.name or path.stem)
    )
    out_dir = out_dir.expanduser().absolute()
    arenas = table.arenas or (None,)
    zones = table.zones or (None,)
    for arena in arenas:
        for zone in zones:
            for name, variant in parsed.items():
                at = f"variants.{name}"
                layers = list(base)
                layers += [_file_layer(here, f, source, f"{at}.config[{i}]")
                           for i, f in enumerate(variant.config)]  # fmt: skip
                own = {k: getattr(variant, k) for k in TRAIN_TABLES if getattr(variant, k)}
                if own:
                    layers.append((f"{source}: {at}", own))
                chosen = curriculum
                for layer_source, layer in layers:  # a config file's [curriculum], as --config
                    if "curriculum" in layer:
                        chosen = _curriculum(layer["curriculum"], here, layer_source, "curriculum")
                if variant.curriculum:
                    chosen = _curriculum(variant.curriculum, here, source, f"{at}.curriculum")
                layers = [(s, {k: v for k, v in t.items() if k != "curriculum"}) for s, t in layers]
                for seed in table.seeds:
                    trial = _trial(
                        table, evaluation, out_dir, arena, zone, name, seed, layers, chosen
                    )
                    trials.append({**trial, "description": variant.description})
    names = [t["name"] for t in trials]
    if len(set(names)) != len(names):
        raise where(source, "sweep", "two trials would share a folder (arenas of one name?)")
    for trial in trials:
        plan_of(trial)  # every config checked now: errors name the layer and the key
    return Sweep(path=path, table=table, eval=evaluation, out=out_dir, trials=trials)


def _fields(obj) -> dict:
    import dataclasses

    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _file_layer(here: Path, name: str, source: str, key: str) -> tuple[str, dict]:
    """A config file named in the sweep file, as a ``(name, table)`` layer."""
    target = Path(name).expanduser()
    target = target if target.is_absolute() else here / target
    if not target.is_file():
        raise where(source, key, f"no such config file {name!r} (paths are from {here})")
    return (target.name, configs.read_toml(target))


def _curriculum(data: Any, here: Path, source: str, key: str) -> dict:
    """A ``[curriculum]`` table with each phase's ``config = [...]`` files folded into the
    phase's own ``env`` / ``dqn`` / ``run`` tables (the files first, the phase's keys over
    them); checked (:func:`quaddqn.curriculum.parse`), returned as plain data."""
    from quaddqn import curriculum as curricula

    if not isinstance(data, dict):
        raise where(source, key, "must be a table")
    data = dict(data)
    phases = data.get("phases", [])
    if isinstance(phases, list):
        folded = []
        for i, phase in enumerate(phases):
            if isinstance(phase, dict) and "config" in phase:
                phase = dict(phase)
                names = phase.pop("config")
                at = f"{key}.phases[{i}].config"
                if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                    raise where(source, at, f"must be an array of file names, got {names!r}")
                tables: dict = {}
                for j, name in enumerate(names):
                    layer_source, layer = _file_layer(here, name, source, f"{at}[{j}]")
                    extra = sorted(set(layer) - set(TRAIN_TABLES))
                    if extra:
                        raise where(layer_source, extra[0], "a phase's file holds env, dqn, run")
                    tables = configs.merge(tables, layer)
                own = {k: phase.get(k, {}) for k in TRAIN_TABLES if k in phase}
                for k, v in configs.merge(tables, own).items():
                    phase[k] = v
            folded.append(phase)
        data["phases"] = folded
    curricula.parse(data, source, key)
    return data


def _trial(table, evaluation, out_dir, arena, zone, variant, seed, layers, chosen) -> dict:
    """One trial as plain data (it travels to a Ray worker and into ``sweep.json``)."""
    parts = [variant]
    if len(table.arenas) > 1:
        parts.append(Path(arena).stem)
    if len(table.zones) > 1 or zone is not None:
        parts.append(zone_tag(zone))
    name = "-".join(parts + [f"seed{seed}"])
    return {
        "name": name,
        "variant": variant,
        "arena": arena,
        "zone": zone,
        "seed": seed,
        "layers": [[s, t] for s, t in layers],
        "curriculum": chosen,
        "use_curriculum": table.curriculum,
        "episodes": table.episodes or None,
        "steps": table.steps or None,
        "num_envs": table.num_envs or None,
        "threads": table.cpus_per_trial,
        "device": table.device,
        "run_dir": str(out_dir / "runs" / name),
        "eval": {
            "episodes": evaluation.episodes,
            "zones": list(evaluation.zones),
            "seed": evaluation.seed,
            "latest": evaluation.latest,
            "num_envs": evaluation.num_envs,
        },
    }


def plan_of(trial: dict):
    """The :class:`quaddqn.jobs.Plan` of a trial: what ``quaddqn train`` trains with its
    seed, config layers and choices."""
    from quaddqn import curriculum as curricula
    from quaddqn import jobs

    chosen = None
    if trial["curriculum"] is not None:
        chosen = curricula.parse(trial["curriculum"], trial["name"])
    return jobs.plan(
        [(s, t) for s, t in trial["layers"]],
        chosen=chosen,
        arena=trial["arena"],
        zone=trial["zone"],
        episodes=trial["episodes"],
        steps=trial["steps"],
        seed=trial["seed"],
        device=trial["device"],
        num_envs=trial["num_envs"],
        threads=trial["threads"],
        curriculum=trial["use_curriculum"],
        source=trial["name"],
    )
