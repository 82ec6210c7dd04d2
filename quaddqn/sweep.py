"""``quaddqn sweep``: the trials of a sweep file (:mod:`quaddqn.sweepfile`) as Ray Tune trials.

Each trial trains with the same functions as ``quaddqn train`` (:mod:`quaddqn.jobs`) into an
ordinary run folder, ``OUT/runs/NAME`` (``config.toml``, ``metrics.csv``, ``validation.csv``,
``best.pt``, ...; a curriculum's phases in it), reports every validation to Tune, and at the end
evaluates ``best.pt`` (and ``latest.pt`` with ``[eval] latest``) on held-out episodes
(``eval_ZONE.json``, ``eval_ZONE_latest.json``, as ``quaddqn eval --json`` writes them), then
writes ``trial.json``. A function trainable, one CPU (and one torch and Numba thread) a trial by
default, a GPU a trial with ``--device cuda``; on a local Ray started for the sweep, or on a
cluster with ``--address`` (``OUT`` must then be a folder every node sees).

Ctrl-C (SIGINT) or SIGTERM to the sweep stops every running trial as Ctrl-C stops
``quaddqn train``: it saves its ``resume.pt`` where it is (the driver writes ``OUT/stopping``,
which the trials watch, and ends once none is running; a trial evaluating finishes first); a
second Ctrl-C ends the sweep at once. An interrupted or killed sweep continues with
``--resume``: Tune restores its experiment (``OUT/tune``), and each unfinished trial continues
its run folder as ``quaddqn train --resume`` does, from its last ``resume.pt`` (after a kill,
at most ``checkpoint_interval`` env steps are redone, and redone bit for bit); a trial with its
``trial.json`` is not run again.

At the end, and with ``--summary``, :func:`summarise` writes ``OUT/summary.md`` and
``OUT/summary.csv`` (a row per variant and evaluated zone: mean and min-max over seeds of
success, collisions, env steps and trainer time, and the CPU and precision the trials trained
on, since finished trials may be carried from other machines), ``OUT/trials.csv`` (a row per
trial and zone) and ``OUT/curves.png`` (success over training episodes, mean and min-max over
seeds).
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import signal
import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path

from quaddqn import files
from quaddqn.errors import QuaddqnError
from quaddqn.sweepfile import Sweep, plan_of

logger = logging.getLogger(__name__)

INSTALL_HINT = "quaddqn sweep needs Ray Tune: pip install 'quaddqn[ray]'"
TRIAL_FILE = "trial.json"
SWEEP_FILE = "sweep.json"
TUNE_NAME = "tune"
#: In ``OUT`` while the sweep stops: its trials' loops stop where they are and save.
STOP_FILE = "stopping"
#: How often (seconds) a trial looks for :data:`STOP_FILE`.
STOP_POLL_S = 0.5


class TrialInterrupted(QuaddqnError):
    """A trial its sweep stopped (it saved where it was): not a failure."""


# ---------------------------------------------------------------- one trial


def run_trial(
    trial: dict, report: Callable[[dict], None] | None = None, stop_file: Path | None = None
) -> dict:
    """Train ``trial`` (a sweep file's trial as plain data) in its run folder, continuing the
    run found there, evaluate it, and return (and write to ``trial.json``) its result;
    ``report`` is given every validation's numbers as they come. Once ``stop_file`` exists
    the training stops and saves as on Ctrl-C, and :class:`TrialInterrupted` says so."""
    from quaddqn import jobs

    run_dir = Path(trial["run_dir"])
    done = read_trial(run_dir)
    if done is not None and done.get("name") == trial["name"]:
        return done["result"]
    interrupted = f"{run_dir}: interrupted; the sweep's --resume continues it"
    if stop_file is not None and stop_file.exists():
        raise TrialInterrupted(interrupted)  # the sweep stops: a trial started now trains nothing
    log_path = run_dir / "sweep.log"

    def echo(line: str) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        with open(log_path, "a", encoding="utf-8") as out:
            out.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n")

    def on_validation(summary: dict) -> None:
        if report is not None:
            report(_scalars({"kind": "validation", **summary}))

    started = time.perf_counter()
    if jobs.holds_run(run_dir):
        job = jobs.resume(run_dir, echo=echo)
    else:
        job = jobs.start(plan_of(trial), run_dir, echo=echo)
    summary = {"interrupted": False}
    if not job.finished:
        with stopped_by(stop_file):
            summary = job.run(progress=False, echo=echo, on_validation=on_validation)
    if summary["interrupted"]:
        phase = f" (phase {summary['phase']})" if "phase" in summary else ""
        echo(f"interrupted at episode {summary['episodes']}, step {summary['global_step']}{phase}")
        raise TrialInterrupted(interrupted)
    result = {
        "name": trial["name"],
        "variant": trial["variant"],
        "seed": trial["seed"],
        **totals(run_dir),
        "trial_s": time.perf_counter() - started,
        "evals": evaluate_trial(trial, run_dir),
    }
    files.write_text(
        run_dir / TRIAL_FILE, json.dumps({"name": trial["name"], "result": result}, indent=2)
    )
    echo(f"finished: {json.dumps(result['evals'])}")
    if report is not None:
        flat = {"kind": "final", "episodes": result["episodes"], "env_steps": result["env_steps"]}
        for zone, evals in result["evals"].items():
            for which, e in evals.items():
                flat[f"{which}_{zone}_success"] = e["success_rate"]
                flat[f"{which}_{zone}_collision"] = e["collision_rate"]
        report(flat)
    return result


@contextlib.contextmanager
def stopped_by(stop_file: Path | None):
    """While in it, a thread looks for ``stop_file`` every :data:`STOP_POLL_S` seconds and,
    once it exists, stops this process's training loops (:attr:`StopRequest.everywhere`): a
    trial's loop runs outside the main thread, where no signal reaches it."""
    from quaddqn.runfiles import StopRequest

    StopRequest.everywhere.clear()
    if stop_file is None:
        yield
        return
    done = threading.Event()

    def watch() -> None:
        while not done.wait(STOP_POLL_S):
            if stop_file.exists():
                StopRequest.everywhere.set()
                return

    watcher = threading.Thread(target=watch, name="quaddqn-stop", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        done.set()
        watcher.join()


def read_trial(run_dir: Path) -> dict | None:
    """A finished trial's ``trial.json`` (``None`` while it has none)."""
    path = Path(run_dir) / TRIAL_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and "result" in data else None


def _scalars(values: dict) -> dict:
    return {k: v for k, v in values.items() if isinstance(v, int | float | str) and v is not None}


def eval_zones(trial: dict, run_dir: Path) -> list[str]:
    """The zones a trial is evaluated on: ``[eval] zones``, else the zone its (last phase's)
    config trained."""
    if trial["eval"]["zones"]:
        return list(trial["eval"]["zones"])
    from quaddqn.jobs import zone_of
    from quaddqn.runconfig import load_config_file

    config = load_config_file(_last_phase_dir(run_dir) / "config.toml")
    return [zone_of(config)]


def _last_phase_dir(run_dir: Path) -> Path:
    from quaddqn import curriculum as curricula

    if curricula.is_curriculum_dir(run_dir):
        state = curricula.read_state(run_dir)
        return Path(run_dir) / state["phases"][-1]["folder"]
    return Path(run_dir)


def evaluate_trial(trial: dict, run_dir: Path) -> dict:
    """``{zone: {"best": summary, "latest": summary}}``: ``best.pt`` (and ``latest.pt``) of the
    trial on its held-out evaluation episodes, each also written as ``eval_ZONE[_latest].json``
    the way ``quaddqn eval --json`` writes it."""
    from quaddqn.agent import load_policy
    from quaddqn.bench import write_json
    from quaddqn.curriculum import final_checkpoint
    from quaddqn.evaluate import run_episodes, summarise

    spec = trial["eval"]
    if spec["episodes"] == 0:
        return {}
    which = ["best"] + (["latest"] if spec["latest"] else [])
    out: dict = {}
    for zone in eval_zones(trial, run_dir):
        out[zone] = {}
        for name in which:
            ckpt = final_checkpoint(run_dir, f"{name}.pt")
            config, act = load_policy(ckpt, zone=zone)
            rows = run_episodes(
                config, act, spec["episodes"], seed=spec["seed"], num_envs=spec["num_envs"]
            )
            summary = {**summarise(rows), "epsilon": 0.0}
            suffix = "" if name == "best" else "_latest"
            document = json.loads(json.dumps({**summary, "rows": rows}, default=str))
            write_json(document, run_dir / f"eval_{files.zone_tag(zone)}{suffix}.json")
            out[zone][name] = {
                k: summary[k] for k in ("episodes", "success_rate", "collision_rate")
            }
    return out


def totals(run_dir: Path) -> dict:
    """Episodes, env steps (``latest.pt``'s step counter) and trainer seconds (the training
    loop's clock, the last ``wall_s`` of ``metrics.csv``) summed over a run folder's phases."""
    from quaddqn.checkpoint import load_checkpoint

    out = {"episodes": 0, "env_steps": 0, "trainer_s": 0.0}
    for folder in phase_folders(run_dir):
        rows = _csv_rows(folder / "metrics.csv")
        out["episodes"] += len(rows)
        if rows:
            out["trainer_s"] += float(rows[-1]["wall_s"])
        if (folder / "latest.pt").is_file():
            out["env_steps"] += int(load_checkpoint(folder / "latest.pt")["global_step"])
        elif rows:
            out["env_steps"] += max(int(r["global_step"]) for r in rows)
    return out


def phase_folders(run_dir: Path) -> list[Path]:
    """The run folders of a trial in training order: a curriculum's phases, or itself."""
    from quaddqn import curriculum as curricula

    run_dir = Path(run_dir)
    if curricula.is_curriculum_dir(run_dir):
        return curricula.phase_dirs(run_dir)
    return [run_dir] if run_dir.is_dir() else []


def _csv_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def tune_trainable(config: dict) -> None:
    """The Ray Tune function trainable: one trial of the grid (``config["trial"]``), which
    stops when its sweep's :data:`STOP_FILE` appears (its run folder is ``OUT/runs/NAME``)."""
    from ray import tune

    trial = config["trial"]
    run_trial(trial, report=tune.report, stop_file=Path(trial["run_dir"]).parents[1] / STOP_FILE)


# ---------------------------------------------------------------- the sweep


def _ray():
    try:
        import ray
        from ray import tune
    except ImportError:
        raise QuaddqnError(INSTALL_HINT) from None
    return ray, tune


def _start_ray(ray, where: str, **options) -> None:
    """``ray.init(**options)``; a Ray that does not start (or a cluster out of reach) is one
    line, not Ray's traceback."""
    try:
        ray.init(**options)
    except Exception as exc:  # Ray raises bare Exceptions (e.g. its node's startup timeout)
        with contextlib.suppress(Exception):
            ray.shutdown()  # what it started of itself
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise QuaddqnError(f"ray: {where} did not start: {first}") from None


def _trial_name(trial) -> str:
    return trial.config["trial"]["name"]


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _check_out(sweep: Sweep, resume: bool) -> None:
    """The sweep's folder: a new sweep's must not hold one already, a resumed one's must hold
    this very sweep."""
    out = sweep.out
    state = out / SWEEP_FILE
    if resume:
        if not state.is_file():
            raise QuaddqnError(f"{out}: --resume: no sweep here to continue ({SWEEP_FILE})")
        try:
            recorded = json.loads(state.read_text(encoding="utf-8"))["trials"]
        except (OSError, ValueError, KeyError, TypeError):
            raise QuaddqnError(f"{state}: not a quaddqn sweep record") from None
        if recorded != json.loads(json.dumps(sweep.trials)):
            raise QuaddqnError(
                f"{sweep.path.name}: differs from the sweep it started in {out} "
                f"(continue it with the same file, or give another --out)"
            )
        return
    if state.is_file():
        raise QuaddqnError(
            f"{out}: --out: holds a sweep already; continue it with --resume "
            f"(or give another --out)"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuaddqnError(f"{out}: --out: cannot create the folder: {exc.strerror}") from None
    if not os.access(out, os.W_OK):
        raise QuaddqnError(f"{out}: --out: the folder is not writable")
    record = {"sweep_file": str(sweep.path.absolute()), "trials": sweep.trials}
    files.write_text(state, json.dumps(record, indent=2) + "\n")


def run_sweep(
    sweep: Sweep,
    address: str | None = None,
    max_concurrent: int | None = None,
    resume: bool = False,
    echo: Callable[[str], None] = print,
) -> dict:
    """Run (or with ``resume`` continue) every trial of ``sweep`` as Ray Tune trials; returns
    ``{"complete": n, "trials": n, "failed": [(name, error)], "fit_s": s}``."""
    ray, tune = _ray()
    if sweep.table.device == "cuda" and address is None:
        import torch

        if not torch.cuda.is_available():
            raise QuaddqnError("--device: cuda is not available on this machine")
    _check_out(sweep, resume)
    out = sweep.out
    cpus = sweep.table.cpus_per_trial
    gpus = 1 if sweep.table.device == "cuda" else 0
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # no status tables: our own lines
    if address is not None:
        where = f"the Ray cluster at {address}"
        _start_ray(ray, where, address=address, log_to_driver=False, logging_level=logging.WARNING)
    else:
        slots = max_concurrent or max(1, _usable_cores() // cpus)
        where = f"a local Ray ({slots * cpus} CPUs)"
        _start_ray(
            ray,
            where,
            num_cpus=slots * cpus,
            num_gpus=None if gpus else 0,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
            object_store_memory=100 * 1024**2,
        )
    stop_file = out / STOP_FILE
    try:
        stop_file.unlink(missing_ok=True)  # left by a sweep killed while it stopped
        pending = [t for t in sweep.trials if read_trial(Path(t["run_dir"])) is None]
        echo(
            f"sweep {sweep.name}: {len(sweep.trials)} trials ({len(pending)} to run) on {where}; "
            f"{cpus} CPU{'s' if cpus > 1 else ''}{' + 1 GPU' if gpus else ''} a trial; in {out}"
        )
        trainable = tune.with_resources(tune_trainable, {"cpu": cpus, "gpu": gpus})
        path = str(out / TUNE_NAME)
        started = time.perf_counter()
        if resume and tune.Tuner.can_restore(path):
            # Tune warns, one line each, of every trial that has not started yet: not news.
            quiet = logging.getLogger("ray.tune.analysis.experiment_analysis")
            level = quiet.level
            quiet.setLevel(logging.ERROR)
            try:
                tuner = tune.Tuner.restore(
                    path, trainable, resume_unfinished=True, resume_errored=True
                )
            finally:
                quiet.setLevel(level)
        else:
            tuner = tune.Tuner(
                trainable,
                param_space={"trial": tune.grid_search(sweep.trials)},
                tune_config=tune.TuneConfig(
                    # On a local Ray its CPUs bound the trials at once, so a --resume can
                    # change how many; Tune's own limit, which its restore keeps, only on a
                    # cluster.
                    max_concurrent_trials=max_concurrent if address is not None else None,
                    trial_name_creator=_trial_name,
                    trial_dirname_creator=_trial_name,
                ),
                run_config=tune.RunConfig(
                    name=TUNE_NAME,
                    storage_path=str(out),
                    verbose=0,
                    callbacks=[
                        _echo_callback(tune, echo, stop_file),
                        _stop_callback(tune, stop_file, echo),
                    ],
                    failure_config=tune.FailureConfig(max_failures=0),
                ),
            )
        with _quiet_stops(stop_file):
            results = tuner.fit()
        fit_s = time.perf_counter() - started
        failed = [
            (Path(r.path).name if r.path else "?", files.reason(r.error))
            for r in results
            if r.error is not None and not isinstance(r.error, TrialInterrupted)
        ]
    finally:
        stop_file.unlink(missing_ok=True)
        ray.shutdown()
    complete = sum(read_trial(Path(t["run_dir"])) is not None for t in sweep.trials)
    return {"complete": complete, "trials": len(sweep.trials), "failed": failed, "fit_s": fit_s}


#: The loggers whose errors Tune writes when a trial ends before it finishes.
TUNE_ERROR_LOGGERS = ("ray.tune.execution.tune_controller", "ray.tune.tune")


@contextlib.contextmanager
def _quiet_stops(stop_file: Path):
    """Tune's errors (a traceback each) for trials the sweep stopped, left out: they saved
    where they were, which the sweep's own lines say; a trial that failed is still logged."""

    def keep(record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        if isinstance(error, TrialInterrupted):
            return False
        return not (stop_file.exists() and record.getMessage().startswith("Trials did not"))

    loggers = [logging.getLogger(name) for name in TUNE_ERROR_LOGGERS]
    for logger in loggers:
        logger.addFilter(keep)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(keep)


def _echo_callback(tune, echo, stop_file: Path):
    """A Tune callback that prints a line per validation and per finished, failed or (while
    ``stop_file`` exists) stopped trial."""

    class Echo(tune.Callback):
        def on_trial_result(self, iteration, trials, trial, result, **info):
            name = _trial_name(trial)
            if result.get("kind") == "validation":
                phase = f" {result['phase']}" if "phase" in result else ""
                echo(
                    f"{name}{phase}: episode {result.get('episodes')}, validation "
                    f"{100 * result.get('success_rate', 0):.0f}% success / "
                    f"{100 * result.get('collision_rate', 0):.0f}% collisions"
                )
            elif result.get("kind") == "final":
                evals = [
                    f"{k.split('_')[1]} {100 * v:.1f}%"
                    for k, v in result.items()
                    if k.startswith("best_") and k.endswith("_success")
                ]
                echo(
                    f"{name}: finished, {result.get('env_steps')} env steps"
                    + (f"; best.pt {', '.join(evals)} success" if evals else "")
                )

        def on_trial_error(self, iteration, trials, trial, **info):
            if stop_file.exists():
                echo(f"{_trial_name(trial)}: stopped (saved where it was)")
            else:
                echo(f"{_trial_name(trial)}: failed (its run folder keeps its last checkpoint)")

    return Echo()


def _stop_callback(tune, stop_file: Path, echo):
    """A Tune callback that makes SIGINT/SIGTERM to the sweep stop its trials cleanly: it takes
    the signals over from Tune for the run (:class:`StopRequest`; a second SIGINT interrupts
    at once), writes ``stop_file``, which the trials watch (:func:`run_trial`: each saves where
    it is and ends), and once none is running hands the SIGINT on to Tune, which ends the run
    as it ends one on Ctrl-C (the experiment saved for ``--resume``)."""

    class Stop(tune.Callback):
        stop = None

        def setup(self, **info):
            from quaddqn.runfiles import StopRequest

            self.stop = StopRequest()  # after Tune's own SIGINT handler, which it replaces

        def on_step_begin(self, iteration, trials, **info):
            if self.stop is None or not self.stop.requested:
                return
            running = [t for t in trials if t.status == "RUNNING"]
            if not stop_file.exists():
                files.write_text(stop_file, "the sweep stops: its trials save and end\n")
                echo(
                    f"stopping: {len(running)} running trials save where they are "
                    f"(Ctrl-C again: at once, from their last checkpoints)"
                )
            if not running:
                self.stop.restore()
                self.stop = None
                signal.raise_signal(signal.SIGINT)  # to Tune's handler: the run ends

        def on_experiment_end(self, trials, **info):
            if self.stop is not None:
                self.stop.restore()

    return Stop()


# ---------------------------------------------------------------- the summary


def _spread(values: list[float]) -> dict:
    if not values:
        return {"mean": None, "min": None, "max": None}
    return {"mean": statistics.fmean(values), "min": min(values), "max": max(values)}


def collect(sweep: Sweep) -> list[dict]:
    """A row per finished trial and evaluated zone: its evaluation and its totals."""
    rows = []
    for trial in sweep.trials:
        done = read_trial(Path(trial["run_dir"]))
        if done is None:
            continue
        result = done["result"]
        evals = result["evals"] or {"-": {}}
        for zone, by in evals.items():
            best, latest = by.get("best", {}), by.get("latest", {})
            rows.append(
                {
                    "trial": trial["name"],
                    "variant": trial["variant"],
                    "arena": trial["arena"] or "",
                    "zone": zone,
                    "seed": trial["seed"],
                    "success": best.get("success_rate"),
                    "collision": best.get("collision_rate"),
                    "latest_success": latest.get("success_rate"),
                    "latest_collision": latest.get("collision_rate"),
                    "eval_episodes": best.get("episodes"),
                    "episodes": result["episodes"],
                    "env_steps": result["env_steps"],
                    "trainer_s": result["trainer_s"],
                    "machine": machine_of(Path(trial["run_dir"])),
                }
            )
    return rows


def machine_of(run_dir: Path) -> str:
    """The CPU (or GPU) and precision a trial trained on, from its phases' ``config.toml``
    (``[machine]``): e.g. ``AMD EPYC (avx2) fp32``; several, in training order, where its phases
    trained on different machines; ``""`` where none is recorded."""
    from quaddqn.config import read_toml

    labels = []
    for folder in phase_folders(run_dir):
        try:
            machine = read_toml(folder / "config.toml").get("machine", {})
        except QuaddqnError:
            continue
        if machine.get("cpu") and machine.get("precision"):
            labels.append(f"{machine['cpu']} {machine['precision']}")
    return " + ".join(dict.fromkeys(labels))


def _machines(rows: list[dict]) -> str:
    """The machines of a group's trials: one label, or each with its seeds."""
    seeds: dict = {}
    for row in rows:
        seeds.setdefault(row["machine"] or "not recorded", []).append(str(row["seed"]))
    if len(seeds) == 1:
        return next(iter(seeds))
    return "; ".join(f"{label}: seed{'s' * (len(s) > 1)} {' '.join(s)}"
                     for label, s in seeds.items())  # fmt: skip


GROUP_KEYS = ("success", "collision", "latest_success", "latest_collision", "env_steps",
              "trainer_s")  # fmt: skip


def group(sweep: Sweep, rows: list[dict]) -> list[dict]:
    """A row per variant (and arena) and zone, in the sweep file's order: the seeds done out of
    those planned, and the mean, min and max over them of :data:`GROUP_KEYS`."""
    planned: dict = {}
    for trial in sweep.trials:
        planned.setdefault((trial["variant"], trial["arena"] or ""), set()).add(trial["seed"])
    order = list(dict.fromkeys((t["variant"], t["arena"] or "") for t in sweep.trials))
    out = []
    for variant, arena in order:
        mine = [r for r in rows if r["variant"] == variant and r["arena"] == arena]
        for zone in dict.fromkeys(r["zone"] for r in mine):
            here = [r for r in mine if r["zone"] == zone]
            entry = {
                "variant": variant,
                "description": next(
                    t.get("description", "") for t in sweep.trials if t["variant"] == variant
                ),
                "arena": arena,
                "zone": zone,
                "seeds": " ".join(str(r["seed"]) for r in here),
                "planned": len(planned[(variant, arena)]),
                "machines": _machines(here),
            }
            for key in GROUP_KEYS:
                values = [r[key] for r in here if r[key] is not None]
                entry[key] = _spread(values)
            out.append(entry)
    return out


def _pct(s: dict) -> str:
    if s["mean"] is None:
        return "-"
    if s["min"] == s["max"]:
        return f"{100 * s['mean']:.1f}%"
    return f"{100 * s['mean']:.1f}% ({100 * s['min']:.1f}-{100 * s['max']:.1f})"


def _duration(s: dict) -> str:
    unit, scale = ("min", 60.0) if s["max"] >= 60 else ("s", 1.0)
    mean, low, high = (s[k] / scale for k in ("mean", "min", "max"))
    return f"{mean:.1f} {unit}" + ("" if low == high else f" ({low:.1f}-{high:.1f})")


def markdown(sweep: Sweep, groups: list[dict]) -> str:
    """The summary as a Markdown table."""
    latest = any(g["latest_success"]["mean"] is not None for g in groups)
    arenas = len({g["arena"] for g in groups}) > 1
    head = ["variant"] + (["arena"] if arenas else []) + ["zone", "seeds", "success", "collisions"]
    head += ["success, latest.pt", "collisions, latest.pt"] if latest else []
    head += ["env steps", "trainer time", "machine"]
    lines = [
        f"`quaddqn sweep {sweep.path.name}`: held-out evaluation of `best.pt` per variant and "
        "zone, mean (min-max) over seeds",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for g in groups:
        steps, secs = g["env_steps"], g["trainer_s"]
        done = len(g["seeds"].split())
        seeds = g["seeds"] + ("" if done == g["planned"] else f" ({done} of {g['planned']})")
        name = f"{g['description']} (`{g['variant']}`)" if g["description"] else g["variant"]
        cells = [name] + ([g["arena"]] if arenas else []) + [g["zone"], seeds]
        cells += [_pct(g["success"]), _pct(g["collision"])]
        if latest:
            cells += [_pct(g["latest_success"]), _pct(g["latest_collision"])]
        cells.append(
            "-" if steps["mean"] is None
            else f"{steps['mean']:,.0f} ({steps['min']:,.0f}-{steps['max']:,.0f})"
        )  # fmt: skip
        cells.append("-" if secs["mean"] is None else _duration(secs))
        cells.append(g["machines"])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def group_csv(groups: list[dict]) -> str:
    columns = ["variant", "arena", "zone", "seeds", "machines"]
    columns += [f"{key}_{stat}" for key in GROUP_KEYS for stat in ("mean", "min", "max")]
    flat = [
        {**{k: g[k] for k in columns[:5]},
         **{f"{key}_{stat}": g[key][stat] for key in GROUP_KEYS for stat in ("mean", "min", "max")}}
        for g in groups
    ]  # fmt: skip
    return files.csv_text(columns, flat)


def curves(sweep: Sweep, out: Path, window: int = 50) -> Path | None:
    """Success over training episodes (a curriculum's phases end to end) per variant: the mean
    over seeds of each seed's rolling mean, its min-max as a band; ``None`` without metrics."""
    import numpy as np

    from quaddqn.viz.maps import save_figure
    from quaddqn.viz.plots import plt, read_metrics, rolling_mean

    series: dict = {}
    for trial in sweep.trials:
        parts = []
        for folder in phase_folders(Path(trial["run_dir"])):
            if (folder / "metrics.csv").is_file():
                metrics = read_metrics(folder / "metrics.csv")
                if len(metrics.get("success", [])):
                    parts.append(np.asarray(metrics["success"], dtype=np.float64))
        if parts:
            arena = trial["arena"] and Path(trial["arena"]).stem
            zone = trial["zone"] and files.zone_tag(trial["zone"])
            key = "-".join(p for p in (trial["variant"], arena, zone) if p)
            series.setdefault(key, []).append(np.concatenate(parts))
    if not series:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (key, runs) in enumerate(series.items()):
        n = min(len(r) for r in runs)
        smooth = np.stack([rolling_mean(r[:n], min(window, n)) for r in runs])
        x = np.arange(1, n + 1)
        color = f"C{k % 10}"
        ax.plot(x, smooth.mean(axis=0), color=color, label=f"{key} ({len(runs)} seeds)")
        if len(runs) > 1:
            ax.fill_between(x, smooth.min(axis=0), smooth.max(axis=0), color=color, alpha=0.15)
    ax.set_xlabel("training episode (all phases)")
    ax.set_ylabel(f"success (mean of {window} episodes)")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"{sweep.name}: mean and min-max over seeds", fontsize=10)
    fig.tight_layout()
    path = out / "curves.png"
    save_figure(fig, path)
    return path


def summarise(sweep: Sweep) -> dict:
    """Write ``summary.md``, ``summary.csv``, ``trials.csv`` and ``curves.png`` in the sweep's
    folder from the trials finished so far; returns the Markdown and the paths written."""
    out = sweep.out
    if not out.is_dir():
        raise QuaddqnError(f"{out}: no sweep folder (run the sweep first, or give its --out)")
    rows = collect(sweep)
    groups = group(sweep, rows)
    text = markdown(sweep, groups)
    written = []
    for name, content in (
        ("summary.md", text),
        ("summary.csv", group_csv(groups)),
        ("trials.csv", files.csv_text(list(rows[0]) if rows else ["trial"], rows)),
    ):
        files.write_text(out / name, content)
        written.append(out / name)
    figure = curves(sweep, out)
    if figure is not None:
        written.append(figure)
    return {"markdown": text, "written": written, "trials": len(rows)}
