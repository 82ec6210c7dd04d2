"""Curricula: one ``quaddqn train`` in phases, each from the network the last phase picked.

``quaddqn train --arena wobbles --zone D`` trains the paper's protocol: zones A and B, then D
from the pretrained network. The built-in curricula live in ``quaddqn/curricula.toml``; a
``--config`` file's ``[curriculum]`` table replaces them (same keys), ``enabled = false`` there
or ``--no-curriculum`` trains the zone alone.

A curriculum run folder holds ``curriculum.toml`` (the seed, every phase's full config, how many
phases finished), one ordinary run folder per phase (``1-AB/``, ``2-D/``: config, metrics,
checkpoints, ``resume.pt``), and, once the last phase finishes, its ``best.pt`` and
``latest.pt``. Phase ``k + 1`` starts from phase ``k``'s ``best.pt`` (``--init``). ``--resume``
continues the phase in progress where it stopped, or starts the next one.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

from quaddqn import config as configs
from quaddqn.errors import QuaddqnError, where

#: The state file of a curriculum run folder.
CURRICULUM_FILE = "curriculum.toml"


@dataclass(frozen=True)
class Phase:
    """One phase: its ``zone`` spec and budget, and settings layered over the curriculum's."""

    name: str
    zone: str
    episodes: int = 0
    steps: int = 0
    # > 1: with [run] stop_success, a phase whose run ends without a network that meets it is
    # flown again from the same start network with a seed of its own, up to this many tries
    tries: int = 1
    env: dict = field(default_factory=dict)
    dqn: dict = field(default_factory=dict)
    run: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ValueError(f"name: must be letters, digits, - or _, got {self.name!r}")
        if self.episodes < 0 or self.steps < 0 or self.episodes == self.steps == 0:
            raise ValueError("episodes or steps: give a budget > 0")
        if self.tries < 1:
            raise ValueError(f"tries: must be >= 1, got {self.tries}")


@dataclass(frozen=True)
class Curriculum:
    """Settings layered over the defaults in every phase (``env``, ``dqn``, ``run``) and the
    phases in order; ``enabled = false`` trains the zone alone."""

    description: str = ""
    enabled: bool = True
    env: dict = field(default_factory=dict)
    dqn: dict = field(default_factory=dict)
    run: dict = field(default_factory=dict)
    phases: tuple[Phase, ...] = ()

    def __post_init__(self) -> None:
        names = [p.name for p in self.phases]
        if len(set(names)) != len(names):
            raise ValueError(f"phases: names must differ, got {names}")


def parse(data: Any, source: str, path: str = "curriculum") -> Curriculum:
    """A curriculum table, every key checked (unknown keys and wrong types are errors)."""
    if not isinstance(data, dict):
        raise where(source, path, "must be a table")
    phases = data.get("phases", [])
    if not isinstance(phases, list):
        raise where(source, f"{path}.phases", "must be an array of tables")
    base = configs.from_dict(
        Curriculum, {k: v for k, v in data.items() if k != "phases"}, source, path
    )
    parsed = tuple(
        configs.from_dict(Phase, phase, source, f"{path}.phases[{i}]")
        for i, phase in enumerate(phases)
    )
    if base.enabled and not parsed:
        raise where(source, f"{path}.phases", "give at least one phase (or enabled = false)")
    try:
        return Curriculum(base.description, base.enabled, base.env, base.dqn, base.run, parsed)
    except ValueError as exc:
        raise where(source, path, str(exc)) from None


def builtin(arena_path: Path, zone: str) -> Curriculum | None:
    """The built-in curriculum of a built-in arena's zone (``None`` if it has none)."""
    from quaddqn.arena import builtin_dir

    if Path(arena_path).resolve().parent != builtin_dir().resolve():
        return None
    text = (resources.files("quaddqn") / "curricula.toml").read_text(encoding="utf-8")
    table = tomllib.loads(text).get(Path(arena_path).stem, {})
    key = "all" if zone.strip().lower() == "all" else zone.strip()
    if key not in table:
        return None
    return parse(table[key], "curricula.toml", f"{Path(arena_path).stem}.{key}")


class PlannedPhase(NamedTuple):
    """A phase as :func:`plan` makes it: its name, its full config data and its tries."""

    name: str
    config: dict
    tries: int = 1


def plan(
    curriculum: Curriculum,
    layers: list[tuple[str, dict]],
    overrides: dict,
    episodes: int | None = None,
    steps: int | None = None,
) -> list[PlannedPhase]:
    """Every phase's full config (:meth:`TrainConfig.layer`): the defaults, the curriculum's
    settings, the phase's, then the user's config ``layers`` (``(source, table)``) and the
    command line's ``overrides``, later layers winning; a phase after the first explores as a
    run from a pretrained network does. The zone and budget are the phase's; ``episodes`` /
    ``steps`` (the command line's budget) are split over the phases in proportion to theirs."""
    from quaddqn.runconfig import TrainConfig

    phases = curriculum.phases
    total = {"episodes": sum(p.episodes for p in phases), "steps": sum(p.steps for p in phases)}
    common = ("curriculum", {"env": curriculum.env, "dqn": curriculum.dqn, "run": curriculum.run})
    out = []
    for i, phase in enumerate(phases):
        tables = {"env": phase.env, "dqn": phase.dqn, "run": phase.run}
        own = (f"curriculum phase {phase.name}", tables)
        data = TrainConfig.layer([common, own, *layers], overrides, pretrained=i > 0)
        data["env"]["zone"] = phase.zone
        budget = {"episodes": phase.episodes, "steps": phase.steps}
        if episodes is not None or steps is not None:
            budget = {
                key: _share(given, getattr(phase, key), total[key])
                for key, given in (("episodes", episodes), ("steps", steps))
            }
            if budget["episodes"] == budget["steps"] == 0:  # e.g. --steps for episode phases
                budget = {
                    key: _share(given, phase.episodes + phase.steps, sum(total.values()))
                    for key, given in (("episodes", episodes), ("steps", steps))
                }
        data["run"].update(budget)
        out.append(PlannedPhase(phase.name, data, phase.tries))
    return out


def _share(given: int | None, part: int, total: int) -> int:
    if not given or not part or not total:
        return 0
    return max(1, round(given * part / total))


def folder_name(index: int, name: str, attempt: int = 0) -> str:
    """The phase folder: ``1-AB``, ``2-D``, ...; a phase's later tries: ``2-D-try2``, ..."""
    return f"{index + 1}-{name}" + (f"-try{attempt + 1}" if attempt else "")


#: A try's seed: the run's seed, then this far apart for each try after the first.
TRY_SEED_STRIDE = 10_000


def try_seed(seed: int, attempt: int) -> int:
    """The seed of try ``attempt`` (0-based) of a phase: the first flies the run's own seed."""
    return seed + TRY_SEED_STRIDE * attempt


def picked_folder(phase: dict) -> str:
    """The folder whose ``best.pt`` a finished phase hands on: its picked try's, else its own."""
    return phase.get("picked", phase["folder"])


def is_curriculum_dir(path: Path) -> bool:
    return (Path(path) / CURRICULUM_FILE).is_file()


def final_checkpoint(run_dir: Path, name: str = "best.pt") -> Path:
    """``name`` of a run folder: its own, else (a curriculum still running) the newest phase's."""
    run_dir = Path(run_dir)
    if (run_dir / name).is_file() or not is_curriculum_dir(run_dir):
        return run_dir / name
    state = read_state(run_dir)
    for index in range(len(state["phases"]) - 1, -1, -1):
        phase = state["phases"][index]
        folders = [picked_folder(phase)] if "picked" in phase else _try_folders(index, phase)[::-1]
        for folder in folders:
            if (run_dir / folder / name).is_file():
                return run_dir / folder / name
    return run_dir / name


def _try_folders(index: int, phase: dict) -> list[str]:
    """Every folder a phase may train in: its own, then its later tries'."""
    return [phase["folder"]] + [
        folder_name(index, phase["name"], k) for k in range(1, int(phase.get("tries", 1)))
    ]


def phase_dirs(run_dir: Path) -> list[Path]:
    """The phase folders (and later tries') of a curriculum run folder that exist, in order."""
    state = read_state(run_dir)
    dirs = [
        Path(run_dir) / folder
        for index, phase in enumerate(state["phases"])
        for folder in _try_folders(index, phase)
    ]
    return [d for d in dirs if d.is_dir()]


def read_state(run_dir: Path) -> dict:
    """``curriculum.toml`` of ``run_dir``, checked."""
    path = Path(run_dir) / CURRICULUM_FILE
    data = configs.read_toml(path)
    phases = data.get("phases")
    if not isinstance(phases, list) or not phases:
        raise QuaddqnError(f"{path}: phases: missing (not a quaddqn curriculum file)")
    for i, phase in enumerate(phases):
        if not isinstance(phase, dict) or not all(k in phase for k in ("name", "folder", "config")):
            raise QuaddqnError(f"{path}: phases[{i}]: needs name, folder and config")
    for key in ("seed", "finished"):
        if isinstance(data.get(key), bool) or not isinstance(data.get(key), int):
            raise QuaddqnError(f"{path}: {key}: must be an integer")
    return data


def write_state(run_dir: Path, state: dict) -> None:
    import tomli_w

    from quaddqn.files import write_text

    write_text(Path(run_dir) / CURRICULUM_FILE, tomli_w.dumps(state))


class CurriculumRun:
    """The phases of a curriculum run folder, trained in order (see the module docstring)."""

    def __init__(self, run_dir: Path, state: dict) -> None:
        self.run_dir = Path(run_dir)
        self.state = state

    @classmethod
    def create(cls, run_dir: Path, phases: list[PlannedPhase], seed: int) -> CurriculumRun:
        """A new curriculum run in ``run_dir``. Every phase's config is checked now, and the
        machine's compute choices (precision, layout) are made once, for all phases."""
        from quaddqn.runconfig import TrainConfig, resolve_compute

        checked = []
        for name, data, tries in phases:
            config = TrainConfig.from_dict(data, source=f"curriculum phase {name}")
            checked.append((name, config, tries))
        _, compute = resolve_compute(checked[0][1])
        records = []
        for index, (name, config, tries) in enumerate(checked):
            data = config.to_dict()
            data["dqn"].update(precision=compute.precision, channels_last=compute.channels_last)
            record = {"name": name, "folder": folder_name(index, name), "config": data}
            if tries > 1:
                record["tries"] = tries
            records.append(record)
        try:
            Path(run_dir).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise QuaddqnError(f"{run_dir}: cannot create the run folder: {exc.strerror}") from None
        state = {"seed": seed, "finished": 0, "phases": records, "compute": compute.reason}
        write_state(run_dir, state)
        return cls(run_dir, state)

    def _described(self, compute) -> str:
        """A phase's compute line, with the reason its precision was chosen at the start (a
        phase's config names it: every phase computes as the first)."""
        from dataclasses import replace

        chosen = self.state.get("compute")
        if compute.reason == "configured" and chosen:
            compute = replace(compute, reason=f"{chosen}, for every phase")
        return compute.describe()

    @classmethod
    def open(cls, run_dir: Path) -> CurriculumRun:
        return cls(run_dir, read_state(run_dir))

    @property
    def phases(self) -> list[dict]:
        return self.state["phases"]

    def describe(self) -> str:
        parts = []
        for phase in self.phases:
            run = phase["config"]["run"]
            budget = (
                f"{run['episodes']} episodes" if run.get("episodes") else f"{run['steps']} steps"
            )
            if int(phase.get("tries", 1)) > 1:
                budget += f" a try, up to {phase['tries']} tries"
            parts.append(f"{phase['name']} (zone {phase['config']['env']['zone']}, {budget})")
        return "curriculum: " + " -> ".join(parts)

    def _train_try(
        self, index: int, attempt: int, progress, echo, on_validation, threads: int = 0
    ) -> tuple[dict, dict | None]:
        """Train try ``attempt`` (0-based) of phase ``index`` to its end (or a signal): its
        summary, and for a finished try of a phase of several its ``tried`` record (the caller
        writes it to ``curriculum.toml``). ``threads`` > 0 fixes a new try's threads."""
        from quaddqn import train as training
        from quaddqn.checkpoint import load_checkpoint
        from quaddqn.runconfig import TrainConfig
        from quaddqn.selection import describe_pick

        phase, n = self.phases[index], len(self.phases)
        folder_rel = folder_name(index, phase["name"], attempt)
        folder = self.run_dir / folder_rel
        tries = int(phase.get("tries", 1))
        seed = try_seed(self.state["seed"], attempt)
        if (folder / "resume.pt").is_file():
            trainer = training.resume(folder)
            how = f"resuming at episode {trainer.episodes}"
        else:
            data = phase["config"]
            if threads > 0:
                data = {**data, "run": {**data["run"], "threads": threads}}
            config = TrainConfig.from_dict(
                data, source=f"{self.run_dir / CURRICULUM_FILE}: {phase['name']}"
            )
            init = None
            if index > 0:
                init = self.run_dir / picked_folder(self.phases[index - 1]) / "best.pt"
            trainer = training.Trainer(config, folder, seed=seed, init_checkpoint=init)
            trainer.start()
            how = "from " + (str(init) if init else "a random network")
        if tries > 1:
            how += f"; try {attempt + 1} of {tries}, seed {seed}"
        echo(f"phase {index + 1}/{n} {phase['name']} in {folder} ({how})")
        echo(self._described(trainer.compute))
        if on_validation is not None:
            trainer.on_validation = _with_phase(on_validation, phase["name"], index)
        summary = trainer.run(progress=progress)
        summary["phase"] = phase["name"]
        summary["stopped"] = trainer.selector.stopped
        if summary["interrupted"]:
            return summary, None
        best = load_checkpoint(folder / "best.pt") if (folder / "best.pt").is_file() else {}
        line = describe_pick(best) if best else None
        if line is not None:
            echo(f"phase {phase['name']}: {line}" + (f" (try {attempt + 1})" if tries > 1 else ""))
        if tries == 1:
            return summary, None
        score = best.get("score")
        record = {
            "folder": folder_rel,
            "seed": seed,
            "stopped": bool(summary["stopped"]),
            "score": float(score) if isinstance(score, int | float) else float("-inf"),
        }
        return summary, record

    def _record_tries(self, phase: dict, records: list[dict]) -> None:
        """Add finished tries to the phase's ``tried`` (in try order) and write the state."""
        tried = phase.setdefault("tried", [])
        tried.extend(records)
        tried.sort(key=lambda t: _attempt_of(t["folder"]))
        write_state(self.run_dir, self.state)

    def _run_tries(self, index: int, progress, echo, on_validation) -> dict:
        """The tries of phase ``index`` not yet finished, until one meets the target: one at a
        time, or, where the machine has cores for several (:func:`concurrent_tries`), in
        groups trained side by side in processes of their own."""
        phase = self.phases[index]
        tries = int(phase.get("tries", 1))
        if "concurrent" not in phase:
            from quaddqn.machine import usable_cores

            phase["concurrent"] = concurrent_tries(
                tries, int(phase["config"]["run"].get("threads", 0)), usable_cores()
            )
            write_state(self.run_dir, self.state)
        summary: dict = {}
        for group in try_groups(tries, int(phase["concurrent"])):
            tried = phase.get("tried", [])
            finished = {_attempt_of(t["folder"]) for t in tried}
            stopped = [_attempt_of(t["folder"]) for t in tried if t["stopped"]]
            first = min(stopped, default=tries)
            if stopped and all(a in finished for a in range(first)):
                break  # a try met the target and none before it can: the phase is done
            todo = [a for a in group if a not in finished and a < first]
            if not todo:
                continue
            if len(group) == 1:
                summary, record = self._train_try(index, todo[0], progress, echo, on_validation)
                if record is not None:
                    self._record_tries(phase, [record])
            else:
                summary = self._train_side_by_side(index, group, todo, echo, on_validation)
            if summary["interrupted"]:
                return summary
        return summary

    def _train_side_by_side(
        self, index: int, group: list[int], todo: list[int], echo, on_validation
    ) -> dict:
        """Train the tries ``todo`` of ``group`` at once, each in a process of its own with
        its share of the cores. A try that meets the target cancels the later tries still
        training (none of them could be picked before it); earlier ones train on, so that the
        pick is the one the tries would make one after another. A signal stops every try
        where it is (each saves its resume checkpoint)."""
        import multiprocessing
        from multiprocessing.connection import wait

        from quaddqn.machine import usable_cores
        from quaddqn.runfiles import StopRequest

        phase = self.phases[index]
        threads = max(1, usable_cores() // len(group))
        context = multiprocessing.get_context("spawn")
        workers, pipes = {}, {}
        for attempt in todo:
            mine, theirs = context.Pipe(duplex=False)
            workers[attempt] = context.Process(
                target=_train_try_process,
                args=(str(self.run_dir), index, attempt, threads, theirs),
            )
            workers[attempt].start()
            theirs.close()  # the child's end: its exit then ends our reads
            pipes[attempt] = mine
        stop = StopRequest()
        summaries: dict[int, dict] = {}
        records: list[dict] = []
        errors: list[str] = []
        cancelled: set[int] = set()

        def cancel(attempts) -> None:
            for attempt in attempts:
                if attempt not in summaries and attempt not in cancelled:
                    cancelled.add(attempt)
                    workers[attempt].terminate()  # SIGTERM: the try saves where it is

        # the summary of a try whose process ended without one (an error, a kill)
        ended = {"episodes": 0, "global_step": 0, "wall_s": 0.0, "recent_success_rate": None}
        ended.update(interrupted=True, stopped=False, phase=phase["name"])

        report = None if on_validation is None else _with_phase(on_validation, phase["name"], index)

        def handle(attempt: int, message: tuple) -> None:
            kind, *payload = message
            if kind == "echo":
                echo(payload[0])
            elif kind == "validation":
                echo(_validation_line(phase["name"], attempt, payload[0]))
                if report is not None:
                    report(payload[0])
            elif kind == "error":
                errors.append(payload[0])
                summaries[attempt] = ended
            elif kind == "done":
                summary, record = payload
                summaries[attempt] = summary
                if record is not None:
                    records.append(record)
                if summary["stopped"] and not summary["interrupted"]:
                    cancel([later for later in workers if later > attempt])

        try:
            while len(summaries) < len(workers):
                if stop.requested:
                    cancel(list(workers))
                for pipe in wait(list(pipes.values()), timeout=1.0):
                    attempt = next(a for a, p in pipes.items() if p is pipe)
                    try:
                        handle(attempt, pipe.recv())
                    except EOFError:  # the process has ended
                        pipes.pop(attempt).close()
                        workers[attempt].join()
                        if attempt not in summaries:
                            summaries[attempt] = ended
                            if attempt not in cancelled:
                                folder = self.run_dir / folder_name(index, phase["name"], attempt)
                                errors.append(
                                    f"{folder}: the try's process ended with exit code "
                                    f"{workers[attempt].exitcode}; --resume continues it"
                                )
        finally:
            stop.restore()
            for worker in workers.values():
                worker.join()
            for pipe in pipes.values():
                pipe.close()
        # a try cancelled for an earlier try's sake is never picked: it is left unrecorded
        superseded = set() if stop.requested else cancelled
        self._record_tries(
            phase, [r for r in records if _attempt_of(r["folder"]) not in superseded]
        )
        for attempt in sorted(superseded):
            echo(
                f"phase {phase['name']}: try {attempt + 1} cancelled: an earlier try met the target"
            )
        if errors:
            raise QuaddqnError(errors[0])
        kept = {a: s for a, s in summaries.items() if a not in superseded}
        stopped = [a for a, s in kept.items() if s["stopped"] and not s["interrupted"]]
        last = kept[min(stopped) if stopped else max(kept)]
        return {**last, "interrupted": any(s["interrupted"] for s in kept.values())}

    def run(self, progress: bool = True, echo=print, on_validation=None) -> dict:
        """Train the phases not yet finished; returns the last phase's summary (with
        ``interrupted`` true if a signal stopped it: ``--resume`` then continues there).
        ``on_validation`` is called with every validation's summary and its ``phase``."""
        from quaddqn.checkpoint import load_checkpoint, save_checkpoint
        from quaddqn.runfiles import RunLock

        lock = RunLock(self.run_dir)
        try:
            summary: dict = {}
            for index in range(self.state["finished"], len(self.phases)):
                phase = self.phases[index]
                tries = int(phase.get("tries", 1))
                if tries > 1:
                    summary = self._run_tries(index, progress, echo, on_validation)
                    if summary["interrupted"]:
                        return summary
                    phase["picked"] = _pick_try(phase["tried"])
                    echo(f"phase {phase['name']}: hands on the network of {phase['picked']}")
                else:
                    summary, _ = self._train_try(index, 0, progress, echo, on_validation)
                    if summary["interrupted"]:
                        return summary
                self.state["finished"] = index + 1
                write_state(self.run_dir, self.state)
            last = self.run_dir / picked_folder(self.phases[-1])
            for name in ("best.pt", "latest.pt"):
                if (last / name).is_file():
                    save_checkpoint(self.run_dir / name, load_checkpoint(last / name))
            summary.setdefault("interrupted", False)
            return summary
        finally:
            lock.release()


#: The fewest threads a try trains on beside others: tries go side by side only where each
#: still gets this many. On a 2-core AMD EPYC (avx2), zone D tries on two threads met the stop
#: target in 3 of 7 tries, tries side by side on one thread each in none of 6 (docs/results.md,
#: "Tries side by side"), and a try alone on two threads takes 0.7x the time of two side by side.
MIN_TRY_THREADS = 2


def concurrent_tries(tries: int, threads: int, cores: int) -> int:
    """How many tries of a phase train side by side: as many as the machine has
    :data:`MIN_TRY_THREADS` cores for where the run's threads are left to it (``threads`` 0);
    else one at a time (a fixed thread count, a sweep's trial on its one CPU, fewer than 4
    cores). Side by side a try's share is ``cores // group`` threads."""
    if tries <= 1 or threads > 0:
        return 1
    return max(1, min(tries, cores // MIN_TRY_THREADS))


def try_groups(tries: int, concurrent: int) -> list[list[int]]:
    """The tries (0-based) in the groups that train side by side: ``[[0, 1], [2]]`` for 3
    tries 2 at a time. Fixed when the phase starts, so that a resumed phase trains every try
    on the threads it would have had uninterrupted."""
    concurrent = max(1, concurrent)
    return [list(range(i, min(i + concurrent, tries))) for i in range(0, tries, concurrent)]


def _validation_line(phase: str, attempt: int, summary: dict) -> str:
    """One line for a validation of a try trained side by side."""
    line = (
        f"phase {phase} try {attempt + 1}: validation at episode {summary.get('episodes')}: "
        f"success {100 * summary.get('success_rate', 0.0):.1f}%, "
        f"collisions {100 * summary.get('collision_rate', 0.0):.1f}%"
    )
    return line + (", confirmed: the try stops here" if summary.get("stopped") else "")


def _attempt_of(folder: str) -> int:
    """The 0-based try of a phase folder name (``2-D`` -> 0, ``2-D-try3`` -> 2)."""
    _, sep, tail = folder.rpartition("-try")
    return int(tail) - 1 if sep and tail.isdigit() else 0


def _train_try_process(run_dir: str, index: int, attempt: int, threads: int, pipe) -> None:
    """A try in a process of its own (:meth:`CurriculumRun._train_side_by_side`): its lines,
    validations and summary go back on ``pipe``. A signal before training starts is kept (the
    try then stops as it begins); after it ends, one cannot cut a message short."""
    import signal

    from quaddqn.runfiles import StopRequest

    def early(signum, frame) -> None:
        StopRequest.early = True  # the training loop, once it starts, stops at once

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, early)
    try:
        runner = CurriculumRun.open(Path(run_dir))

        def echo(line: str) -> None:
            pipe.send(("echo", line))

        def report(summary: dict) -> None:
            plain = {k: v for k, v in summary.items() if isinstance(v, int | float | str | bool)}
            pipe.send(("validation", plain))

        summary, record = runner._train_try(index, attempt, False, echo, report, threads)
        pipe.send(("done", summary, record))
    except QuaddqnError as exc:
        pipe.send(("error", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - the parent reports it in one line
        pipe.send(("error", f"{run_dir}: try {attempt + 1}: {type(exc).__name__}: {exc}"))
    finally:
        pipe.close()


def _pick_try(tried: list[dict]) -> str:
    """The folder of the try a phase hands on: the one that met ``stop_success``, else the one
    whose ``best.pt`` scored highest (its confirmation, on the same episodes for every try)."""
    stopped = [t for t in tried if t["stopped"]]
    if stopped:
        return stopped[0]["folder"]
    return max(tried, key=lambda t: t["score"])["folder"]


def _with_phase(callback, name: str, index: int):
    """``callback`` given each summary with the phase's ``name`` and ``phase_index``."""

    def call(summary: dict) -> None:
        callback({**summary, "phase": name, "phase_index": index})

    return call
