"""How a run picks ``best.pt``: validation flights, the score they are ranked by, and the
confirmation of the best few on fresh episodes.

A validation flies the greedy policy over the same ``validate_episodes`` episodes every time
(:func:`~quaddqn.seeds.validation_seed`), split evenly over the run's distinct zones: a zone
named twice in ``--zone`` is trained on twice as often but validated as often as any other, since
the targets are per zone. :func:`validation_score` ranks the weakest zone first.

The best of many noisy validations is optimistic about the network it picks (the winner's
curse: on the Wobbles final phase, by 4.7 points on the weakest zone against 200 held-out
episodes a zone). With ``confirm_top = K``, the K best-validated networks are kept as
``candidates/episode-NNNNNN.pt``; at the end of the run each flies ``validate_episodes`` more
episodes from :func:`~quaddqn.seeds.confirmation_seed`, and ``best.pt`` becomes the candidate
whose score over both sets of episodes together is highest (``confirmation.csv`` lists them).
"""

from __future__ import annotations

import io
import logging
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from quaddqn.checkpoint import load_checkpoint, save_checkpoint
from quaddqn.env import NavConfig
from quaddqn.evaluate import Policy, run_episodes, summarise
from quaddqn.files import csv_writer

logger = logging.getLogger(__name__)

CONFIRMATION_COLUMNS = (
    "episode",
    "global_step",
    "validation_score",
    "confirmation_score",
    "score",
    "success_rate",
    "collision_rate",
    "chosen",
)


def fly_validation(
    config: NavConfig,
    zones: list[str],
    policy: Policy,
    episodes: int,
    reset_seed: Callable[[int], int],
) -> list[dict]:
    """Fly ``episodes`` greedy episodes split evenly over the distinct ``zones`` (the earlier
    zones take the remainder); episode ``j`` of each zone is reset with ``reset_seed(j)``."""
    distinct = list(dict.fromkeys(zones))
    if len(distinct) == 1:
        return run_episodes(
            config, policy, episodes, num_envs=min(8, episodes), reset_seed=reset_seed
        )
    rows: list[dict] = []
    for k, zone in enumerate(distinct):
        share = episodes // len(distinct) + int(k < episodes % len(distinct))
        if share > 0:
            rows += run_episodes(
                replace(config, zone=zone),
                policy,
                share,
                num_envs=min(8, share),
                reset_seed=reset_seed,
            )
    return rows


#: ``stop_checks.csv``: every validation that reached ``stop_success`` and its confirmation.
STOP_CHECK_COLUMNS = (
    "episode",
    "global_step",
    "validation_success",
    "confirmation_success",
    "confirmation_collisions",
    "confirmation_episodes",
    "stopped",
)


def _weakest(summary: dict) -> float:
    """The success rate of a summary's weakest zone (of its only zone if it has one)."""
    zones = summary.get("by_zone", {})
    return min((z["success_rate"] for z in zones.values()), default=summary["success_rate"])


def validation_score(summary: dict, has_goal: bool = True) -> float:
    """The number a validation's :func:`~quaddqn.evaluate.summarise` is ranked by (higher wins).

    With goals, in order of precedence: the success rate of the weakest zone (of the only zone
    if there is one: one network should fly every zone it trains on), the overall success rate,
    fewer collisions, the mean return; each term's weight keeps it below the smallest step of
    the terms before it (rates move in steps of 1 / episodes). Avoid only, with no goal to
    reach: the mean return (the longest survival).
    """
    if not has_goal:
        return float(summary["mean_return"])
    zones = summary.get("by_zone", {})
    weakest = _weakest(summary)
    overall = summary["success_rate"] if zones else 0.0
    return float(
        weakest
        + 1e-2 * overall
        - 1e-5 * summary["collision_rate"]
        + 1e-9 * float(np.clip(summary["mean_return"], -100.0, 100.0))
    )


def _split_zones(zones: list[str]) -> list[str]:
    """The distinct zones of a multi-zone run, in order (none for one zone)."""
    distinct = list(dict.fromkeys(zones))
    return distinct if len(distinct) > 1 else []


def zone_columns(zones: list[str]) -> list[str]:
    """``success_<zone>`` for each distinct zone of a multi-zone run (none for one zone)."""
    return [f"success_{z}" for z in _split_zones(zones)]


def zone_success(summary: dict, zones: list[str]) -> dict[str, float]:
    """The :func:`zone_columns` of a summary: each zone's success rate (NaN if it has none)."""
    by_zone = summary.get("by_zone", {})
    return {
        f"success_{z}": by_zone[z]["success_rate"] if z in by_zone else float("nan")
        for z in _split_zones(zones)
    }


class Candidates:
    """The ``keep`` best-validated policies, as checkpoint files in ``folder`` (ties go to the
    later network, as for ``best.pt``); a policy that falls out of the top ``keep`` is deleted."""

    def __init__(self, folder: Path, keep: int) -> None:
        self.folder = Path(folder)
        self.keep = keep
        self.entries: list[dict] = []  # {"episode", "score"}, best first

    def path(self, episode: int) -> Path:
        return self.folder / f"episode-{episode:06d}.pt"

    def offer(self, episode: int, score: float, payload: dict, rows: list[dict]) -> None:
        """Keep the policy ``payload`` validated at ``episode`` if it ranks in the top ``keep``;
        ``rows`` (its validation episodes) are saved with it, for the pooled score."""
        if self.keep < 1:
            return
        new = {"episode": episode, "score": score}
        ranked = sorted(
            [e for e in self.entries if e["episode"] != episode] + [new],
            key=lambda e: (e["score"], e["episode"]),
            reverse=True,
        )
        kept, dropped = ranked[: self.keep], ranked[self.keep :]
        if new in kept:
            self.folder.mkdir(parents=True, exist_ok=True)
            save_checkpoint(self.path(episode), {**payload, "validation_rows": rows})
        for entry in dropped:
            self.path(entry["episode"]).unlink(missing_ok=True)
        self.entries = kept

    def attach_confirmation(self, episode: int, rows: list[dict]) -> None:
        """Save ``rows`` (the policy of ``episode`` flown on the confirmation episodes already,
        by a stop check) with its candidate file, so that :meth:`confirm` does not fly them
        again. Nothing to do if that policy is not kept."""
        path = self.path(episode)
        if self.keep < 1 or not path.is_file():
            return
        save_checkpoint(path, {**load_checkpoint(path), "confirmation_rows": rows})

    def state_dict(self) -> list[dict]:
        return [dict(e) for e in self.entries]

    def load_state_dict(self, entries: list[dict]) -> None:
        self.entries = [{"episode": int(e["episode"]), "score": float(e["score"])} for e in entries]

    def confirm(
        self,
        fly: Callable[[Path], list[dict]],
        has_goal: bool,
        zones: list[str],
    ) -> tuple[dict | None, str]:
        """Fly each candidate with ``fly(path)`` (its confirmation episodes) and score it over
        its validation and confirmation episodes together. Returns the winner's ``best.pt``
        payload (``None`` if no candidate file is left) and the text of ``confirmation.csv``."""
        results = []
        for entry in self.entries:
            path = self.path(entry["episode"])
            if not path.is_file():
                logger.warning("%s: candidate missing; left out of the confirmation", path)
                continue
            payload = load_checkpoint(path, required=("model", "validation_rows"))
            validation_rows = list(payload.pop("validation_rows"))
            flown = payload.pop("confirmation_rows", None)  # by a stop check
            fresh = fly(path) if flown is None else list(flown)
            pooled = summarise(validation_rows + fresh)
            confirmation = summarise(fresh)
            results.append(
                {
                    "entry": entry,
                    "payload": payload,
                    "pooled": pooled,
                    "confirmation": confirmation,
                    "score": validation_score(pooled, has_goal),
                }
            )
        if not results:
            return None, ""
        winner = max(results, key=lambda r: (r["score"], r["entry"]["episode"]))
        out = io.StringIO()
        table = csv_writer(out, [*CONFIRMATION_COLUMNS, *zone_columns(zones)])
        table.writeheader()
        for r in sorted(results, key=lambda r: r["entry"]["episode"]):
            table.writerow(
                {
                    "episode": r["entry"]["episode"],
                    "global_step": r["payload"].get("global_step"),
                    "validation_score": r["entry"]["score"],
                    "confirmation_score": validation_score(r["confirmation"], has_goal),
                    "score": r["score"],
                    "success_rate": r["pooled"]["success_rate"],
                    "collision_rate": r["pooled"]["collision_rate"],
                    "chosen": int(r is winner),
                    **zone_success(r["pooled"], zones),
                }
            )
        best = {
            **winner["payload"],
            "score": winner["score"],
            "confirmation": plain_numbers(winner["confirmation"]),
            "pooled": plain_numbers(winner["pooled"]),
        }
        return best, out.getvalue()


def plain_numbers(summary: dict) -> dict:
    """A summary's top-level numbers, and ``zone_success`` (zone: success rate) with several
    zones (a checkpoint holds only plain types)."""
    out = {k: v for k, v in summary.items() if isinstance(v, int | float | type(None))}
    if "by_zone" in summary:
        out["zone_success"] = {z: s["success_rate"] for z, s in summary["by_zone"].items()}
    return out


def describe_pick(payload: dict) -> str | None:
    """One line on the network a ``best.pt`` payload holds: its episode and the numbers that
    picked it (``None`` for a pick without a validation: the rolling training success)."""
    numbers = payload.get("pooled") or payload.get("validation")
    if not numbers or numbers.get("success_rate") is None:
        return None
    how = "confirmation" if "pooled" in payload else "validation"
    zones = numbers.get("zone_success") or {}
    by_zone = ", ".join(f"{z} {100 * v:.0f}%" for z, v in zones.items())
    return (
        f"best.pt: the network of episode {payload.get('episodes')}; {how} success "
        f"{100 * numbers['success_rate']:.1f}% over {numbers['episodes']} episodes"
        + (f" ({by_zone})" if by_zone else "")
    )


class Selector:
    """What picks a run's ``best.pt``: its validations (``validation.csv``), the candidates it
    keeps and their confirmation (``confirmation.csv``), or, without validation, the rolling
    training score. The trainer calls it; it touches no state training uses (it flies its own
    env), so a run with validation trains exactly as one without."""

    def __init__(
        self, run_dir: Path, env: NavConfig, run, zones: list[str], has_goal: Callable[[], bool]
    ) -> None:
        from quaddqn.runfiles import VALIDATION_COLUMNS

        self.run_dir, self.env, self.run = Path(run_dir), env, run
        self.zones, self._has_goal = list(zones), has_goal
        self.columns = (*VALIDATION_COLUMNS, *zone_columns(self.zones))
        self.best_score = -np.inf
        self.validated_at = -1  # the episode count of the last validation
        self.confirmed_at = -1  # ... and of the last confirmation
        self.stopped_at = -1  # ... and of the validation the run stopped on (stop_success)
        self.candidates = Candidates(self.run_dir / "candidates", run.confirm_top)

    @property
    def has_goal(self) -> bool:
        """Whether the run's drones fly to goals (else the score is the mean return)."""
        return self._has_goal()

    def validate(self, greedy: Policy, payload: dict, episodes: int, global_step: int) -> dict:
        """Fly ``greedy`` over the validation episodes; ``payload`` (the policy checkpoint)
        becomes ``best.pt`` if it scores best so far; a row goes to ``validation.csv``; with
        ``stop_success``, a network that reaches it is confirmed at once (:meth:`_check_stop`).
        Returns the summary, with ``best`` (whether it was) and ``stopped`` added."""
        from quaddqn.files import append_csv_row
        from quaddqn.runfiles import csv_header
        from quaddqn.seeds import validation_seed

        n = self.run.validate_episodes
        rows = fly_validation(self.env, self.zones, greedy, n, validation_seed)
        summary = summarise(rows)
        score = validation_score(summary, self.has_goal)
        best = score >= self.best_score  # ties go to the later, longer-trained network
        payload = {**payload, "score": score, "validation": plain_numbers(summary)}
        if best:
            self.best_score = score
            save_checkpoint(self.run_dir / "best.pt", payload)
        self.candidates.offer(episodes, score, payload, rows)
        self.validated_at = episodes
        keys = ("success_rate", "collision_rate", "timeout_rate", "mean_return", "mean_length")
        row = {
            "episode": episodes,
            "global_step": global_step,
            **{k: summary[k] for k in keys},
            "score": score,
            "best": int(best),
            **zone_success(summary, self.zones),
        }
        path = self.run_dir / "validation.csv"
        append_csv_row(path, csv_header(path) or self.columns, row)  # an older run: its header
        target = self.run.stop_success
        stopped = (
            target > 0
            and self.has_goal
            and _weakest(summary) >= (self.run.stop_check or target)
            and self._check_stop(greedy, payload, rows, summary, episodes, global_step)
        )
        return {**summary, "best": best, "stopped": stopped}

    @property
    def stopped(self) -> bool:
        """Whether a network met ``stop_success`` twice over: the run is finished."""
        return self.stopped_at >= 0

    def _check_stop(
        self,
        greedy: Policy,
        payload: dict,
        rows: list[dict],
        summary: dict,
        episodes: int,
        global_step: int,
    ) -> bool:
        """``stop_success``: a validation (``rows``, ``summary``) that reaches ``stop_check``
        (else ``stop_success``) sends ``greedy``
        (``payload``: its checkpoint) over the confirmation episodes at once; if those reach it
        too, ``payload`` becomes ``best.pt`` and the run is :attr:`stopped`. Every check is a
        row of ``stop_checks.csv``. Returns whether the run stops."""
        from quaddqn.files import append_csv_row, csv_text, write_text
        from quaddqn.seeds import confirmation_seed

        n = self.run.confirm_episodes or self.run.validate_episodes
        fresh_rows = fly_validation(self.env, self.zones, greedy, n, confirmation_seed)
        fresh = summarise(fresh_rows)
        stop = _weakest(fresh) >= self.run.stop_success
        if stop:
            self.stopped_at = episodes
            pooled = summarise(rows + fresh_rows)
            save_checkpoint(
                self.run_dir / "best.pt",
                {
                    **payload,
                    "score": validation_score(pooled, True),
                    "confirmation": plain_numbers(fresh),
                    "pooled": plain_numbers(pooled),
                },
            )
        else:
            self.candidates.attach_confirmation(episodes, fresh_rows)
        row = {
            "episode": episodes,
            "global_step": global_step,
            "validation_success": _weakest(summary),
            "confirmation_success": _weakest(fresh),
            "confirmation_collisions": fresh["collision_rate"],
            "confirmation_episodes": fresh["episodes"],
            "stopped": int(stop),
        }
        path = self.run_dir / "stop_checks.csv"
        if not path.is_file():
            write_text(path, csv_text(STOP_CHECK_COLUMNS, []))
        append_csv_row(path, STOP_CHECK_COLUMNS, row)
        return stop

    def confirm(self, episodes: int) -> dict | None:
        """Re-fly the kept candidates on the confirmation episodes; ``best.pt`` becomes the one
        that scores best over its validation and confirmation episodes together, and
        ``confirmation.csv`` lists them all. Returns the chosen payload (``None``: none kept)."""
        from quaddqn.agent import load_policy
        from quaddqn.files import write_text
        from quaddqn.seeds import confirmation_seed

        n = self.run.confirm_episodes or self.run.validate_episodes

        def fly(path: Path) -> list[dict]:
            config, act = load_policy(path)
            return fly_validation(config, self.zones, act, n, confirmation_seed)

        best, table = self.candidates.confirm(fly, self.has_goal, self.zones)
        if best is not None:
            write_text(self.run_dir / "confirmation.csv", table)
            save_checkpoint(self.run_dir / "best.pt", best)
        self.confirmed_at = episodes
        return best

    def offer_rolling(self, score: float | None, payload) -> None:
        """Without validation: ``best.pt`` is the network of the best rolling training score
        (``payload()`` builds its checkpoint only when it is)."""
        if score is not None and score > self.best_score:
            self.best_score = score
            save_checkpoint(self.run_dir / "best.pt", {**payload(), "score": score})

    def pending(self, episodes: int) -> tuple[bool, bool]:
        """Whether the run's end still owes a validation and a confirmation."""
        if self.stopped:
            return False, False
        validate = self.run.validate_every > 0 and self.validated_at != episodes
        return validate, self.candidates.keep > 0 and self.confirmed_at != episodes

    def counters(self) -> dict:
        return {
            "best_score": self.best_score,
            "validated_at": self.validated_at,
            "confirmed_at": self.confirmed_at,
            "stopped_at": self.stopped_at,
        }

    def load_counters(self, counters: dict, candidates: list) -> None:
        self.best_score = float(counters["best_score"])
        self.validated_at = int(counters.get("validated_at", -1))
        self.confirmed_at = int(counters.get("confirmed_at", -1))
        self.stopped_at = int(counters.get("stopped_at", -1))
        self.candidates.load_state_dict(candidates)
