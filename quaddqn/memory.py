"""Replay memory for N parallel envs that stores each depth frame once, as uint8.

Each env owns a ring of ``capacity // n_envs`` slots. A slot holds one observation (its newest
depth frame ``(H, W)`` uint8 and its goal vector) and, once the agent has acted on it, the action,
the reward and whether that step terminated or truncated the episode. An episode takes one slot per
observation, the true final observation included::

    slot:   o_0      o_1      ...  o_{T-1}              o_T
    flags:  START    -        ...  TERMINATED/TRUNCATED  FINAL (no action)

so the next state of a transition is always the following slot, and the last transition of an
episode, terminated or truncated, bootstraps from its real final observation.

Stacks of k frames are rebuilt on sampling: the frames before an episode's first frame are that
first frame repeated (what the env's reset stack holds), a stack never reaches across an episode
start, into another env's ring, or past the write head into frames already overwritten. With
``n_step > 1`` the reward is the discounted sum of up to n rewards, cut where the episode ends.

Each slot also keeps its episode's group (the trainer's zone entry), which
:meth:`ReplayMemory.sample` can weigh: ``shares`` draws each group's transitions with the chance
given, whatever the number of steps its episodes took.

With ``priority_alpha > 0`` the draws are prioritized (Schaul et al., 2016): each transition is
drawn in proportion to ``p^alpha``, ``p`` its last absolute TD error plus
:data:`PRIORITY_EPS` (:meth:`ReplayMemory.update_priorities`), a new one at the largest ``p``
yet; each sample carries its slot's ``index`` and the importance weight
``(N P(i))^-beta / max_batch``, ``N`` the transitions held.

Memory use is :func:`bytes_needed`: about 7.08 GB for 1,000,000 slots of 84x84 with a 3-vector
goal (numpy allocates lazily: pages are only taken as they are written).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

#: Bits of a slot's flags (DEMO: the planner, not the agent, chose the slot's action).
START, FINAL, HAS_ACTION, TERMINATED, TRUNCATED, DEMO = 1, 2, 4, 8, 16, 32
_DONE = TERMINATED | TRUNCATED
#: Draws of candidates before :meth:`ReplayMemory.sample` gives up finding complete transitions.
_MAX_SAMPLE_ROUNDS = 64
#: Added to a transition's absolute TD error for its priority, so that every one can be drawn.
PRIORITY_EPS = 1e-3


def bytes_needed(capacity: int, image_hw: tuple[int, int] = (84, 84), goal_dim: int = 3) -> int:
    """Bytes a memory of ``capacity`` slots takes: a uint8 frame, a uint8 action, a float32
    reward, a uint8 of flags, a uint8 group and a float32 goal vector per slot."""
    height, width = image_hw
    return int(capacity) * (height * width + 1 + 4 + 1 + 1 + 4 * int(goal_dim))


class ReplayMemory:
    """Transitions of ``n_envs`` envs, sampled uniformly, with k-frame stacks rebuilt on sampling.

    Write with :meth:`start` (first observation of an episode) and :meth:`add` (one step of the
    vector env); read with :meth:`sample`. ``capacity`` counts slots over all envs (one slot per
    observation, so about one transition each); ``gamma`` is used for the n-step returns and the
    ``discount`` of the bootstrap.
    """

    def __init__(
        self,
        capacity: int,
        n_envs: int = 1,
        frame_stack: int = 1,
        image_hw: tuple[int, int] = (84, 84),
        goal_dim: int = 3,
        n_step: int = 1,
        gamma: float = 0.99,
        priority_alpha: float = 0.0,
        priority_beta: float = 0.5,
    ) -> None:
        self.n_envs = int(n_envs)
        self.slots = int(capacity) // self.n_envs
        self.frame_stack = int(frame_stack)
        self.image_hw = (int(image_hw[0]), int(image_hw[1]))
        self.goal_dim = int(goal_dim)
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        if self.n_envs < 1 or self.frame_stack < 1 or self.n_step < 1:
            raise ValueError("n_envs, frame_stack and n_step must be at least 1")
        if self.slots < self.frame_stack + self.n_step + 1:
            raise ValueError(
                f"capacity {capacity} leaves {self.slots} slots per env; need at least "
                f"frame_stack + n_step + 1 = {self.frame_stack + self.n_step + 1}"
            )
        total = self.slots * self.n_envs
        logger.info(
            "replay memory: %d slots (%d envs x %d) of %dx%d frames: %.2f GB",
            total,
            self.n_envs,
            self.slots,
            *self.image_hw,
            bytes_needed(total, self.image_hw, self.goal_dim) / 1e9,
        )
        shape = (self.n_envs, self.slots)
        self.frames = np.zeros((*shape, *self.image_hw), dtype=np.uint8)
        self.goals = np.zeros((*shape, self.goal_dim), dtype=np.float32)
        self.actions = np.zeros(shape, dtype=np.uint8)
        self.rewards = np.zeros(shape, dtype=np.float32)
        self.flags = np.zeros(shape, dtype=np.uint8)
        self.groups = np.zeros(shape, dtype=np.uint8)
        self.episode_group = np.zeros(self.n_envs, dtype=np.uint8)  # of each env's episode
        self.held = np.zeros(256, dtype=np.int64)  # transitions (slots with an action) a group
        self.written = np.zeros(self.n_envs, dtype=np.int64)  # slots ever written, per env
        self.pending = np.zeros(self.n_envs, dtype=bool)  # newest slot awaits its action
        self.priority_alpha = float(priority_alpha)
        self.priority_beta = float(priority_beta)
        # p^alpha of each slot that holds a transition (0: none), with prioritized draws
        self.priorities = np.zeros(shape, dtype=np.float64) if self.prioritized else None
        self.max_priority = 1.0  # the largest p yet: a new transition's

    @property
    def prioritized(self) -> bool:
        """Whether draws follow the transitions' priorities (``priority_alpha > 0``)."""
        return self.priority_alpha > 0

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays."""
        arrays = (self.frames, self.goals, self.actions, self.rewards, self.flags, self.groups)
        return sum(a.nbytes for a in arrays)

    def __len__(self) -> int:
        """Slots holding data, over all envs."""
        return int(np.minimum(self.written, self.slots).sum())

    # ------------------------------------------------------------------ writing

    def _envs(self, envs: np.ndarray | None) -> np.ndarray:
        if envs is None:
            return np.arange(self.n_envs)
        envs = np.asarray(envs, dtype=np.int64).reshape(-1)
        if len(np.unique(envs)) != len(envs) or (envs < 0).any() or (envs >= self.n_envs).any():
            raise ValueError(f"envs must be distinct indices below {self.n_envs}, got {envs}")
        return envs

    def _newest_frames(self, depth: np.ndarray, count: int) -> np.ndarray:
        """``(count, H, W)`` uint8: the newest frame of each stack ``(count, k, H, W)``."""
        depth = np.asarray(depth)
        if depth.dtype != np.uint8 or depth.ndim != 4 or depth.shape[0] != count:
            raise ValueError(f"depth must be ({count}, k, H, W) uint8, got {depth.shape}")
        if depth.shape[2:] != self.image_hw:
            raise ValueError(f"depth frames are {depth.shape[2:]}, memory holds {self.image_hw}")
        return depth[:, -1]

    def _goal(self, goal: np.ndarray | None, count: int) -> np.ndarray:
        if self.goal_dim == 0:
            return np.zeros((count, 0), dtype=np.float32)
        return np.asarray(goal, dtype=np.float32).reshape(count, self.goal_dim)

    def _write(self, envs: np.ndarray, frames: np.ndarray, goals: np.ndarray, flags) -> None:
        slot = self.written[envs] % self.slots
        lost = (self.flags[envs, slot] & HAS_ACTION) > 0  # transitions the ring overwrites
        np.subtract.at(self.held, self.groups[envs, slot][lost], 1)
        self.frames[envs, slot] = frames
        self.goals[envs, slot] = goals
        self.actions[envs, slot] = 0
        self.rewards[envs, slot] = 0.0
        self.flags[envs, slot] = flags
        self.groups[envs, slot] = self.episode_group[envs]
        if self.priorities is not None:
            self.priorities[envs, slot] = 0.0
        self.written[envs] += 1

    def start(
        self, depth: np.ndarray, goal: np.ndarray | None, envs=None, group: np.ndarray | None = None
    ) -> None:
        """Record the first observation of a new episode in each of ``envs`` (default: all).

        ``depth`` ``(M, k, H, W)`` uint8 (newest frame last; only that one is stored), ``goal``
        ``(M, goal_dim)``, ``group`` ``(M,)`` the episodes' groups in [0, 255] (default 0).
        Starting an env whose episode has not ended abandons that episode: its transitions stay,
        none reaches across into the new one.
        """
        envs = self._envs(envs)
        frames = self._newest_frames(depth, len(envs))
        if group is not None:
            group = np.asarray(group).reshape(len(envs))
            if (group < 0).any() or (group > 255).any():
                raise ValueError("groups must be in [0, 255]")
        self.episode_group[envs] = 0 if group is None else group
        self._write(envs, frames, self._goal(goal, len(envs)), START)
        self.pending[envs] = True

    def add(
        self,
        action: np.ndarray,
        reward: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        next_depth: np.ndarray,
        next_goal: np.ndarray | None,
        envs=None,
        demo: np.ndarray | None = None,
    ) -> None:
        """Record one step of each of ``envs`` (default: all), each ``(M,)`` or ``(M, ...)``.

        ``next_depth``/``next_goal`` is the observation the step led to; where the step ended the
        episode (``terminated`` or ``truncated``) it must be the true final observation, not the
        next episode's first one, which the caller then records with :meth:`start`. ``demo``
        ``(M,)`` bool marks the steps whose action a demonstrator chose (sampled as ``demo``).
        """
        envs = self._envs(envs)
        if not self.pending[envs].all():
            raise ValueError(f"envs {envs[~self.pending[envs]]} have no episode: call start first")
        action = np.asarray(action).reshape(len(envs))
        if (action < 0).any() or (action > 255).any():
            raise ValueError("actions must be in [0, 255]")
        terminated = np.asarray(terminated, dtype=bool).reshape(len(envs))
        truncated = np.asarray(truncated, dtype=bool).reshape(len(envs))
        slot = (self.written[envs] - 1) % self.slots
        self.actions[envs, slot] = action
        self.rewards[envs, slot] = np.asarray(reward, dtype=np.float32).reshape(len(envs))
        demo = np.zeros(len(envs), bool) if demo is None else np.asarray(demo, bool)
        step_flags = (
            HAS_ACTION
            | np.where(terminated, TERMINATED, 0)
            | np.where(truncated, TRUNCATED, 0)
            | np.where(demo.reshape(len(envs)), DEMO, 0)
        )
        self.flags[envs, slot] |= step_flags.astype(np.uint8)
        np.add.at(self.held, self.groups[envs, slot], 1)
        if self.priorities is not None:
            self.priorities[envs, slot] = self.max_priority**self.priority_alpha
        done = terminated | truncated
        frames = self._newest_frames(next_depth, len(envs))
        self._write(envs, frames, self._goal(next_goal, len(envs)), np.where(done, FINAL, 0))
        self.pending[envs] = ~done

    # ------------------------------------------------------------------ reading

    def _flags_at(self, env: np.ndarray, t: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """Flags of logical slot ``t`` of ``env`` where ``ok``, else 0."""
        return np.where(ok, self.flags[env, t % self.slots], 0)

    def _stack_indices(self, env: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Logical slots ``(B, k)`` (oldest first) of the stack ending at ``t``, and validity.

        Looking back from ``t``, the stack stops at the episode's START slot and repeats it; it is
        invalid if it would need a slot the ring has already overwritten.
        """
        oldest = np.maximum(self.written[env] - self.slots, 0)
        first = t - (self.frame_stack - 1)
        found = np.zeros(len(t), dtype=bool)
        valid = np.ones(len(t), dtype=bool)
        for back in range(self.frame_stack):
            ti = t - back
            in_ring = ti >= oldest
            valid &= found | in_ring
            is_start = ~found & ((self._flags_at(env, ti, in_ring) & START) > 0)
            first = np.where(is_start, ti, first)
            found |= is_start
        offsets = np.arange(self.frame_stack - 1, -1, -1)
        return np.maximum(t[:, None] - offsets[None, :], first[:, None]), valid

    def _n_step(self, env: np.ndarray, t: np.ndarray):
        """n-step return, steps taken m, terminated and validity for transitions at ``t``."""
        newest = self.written[env] - 1
        ret = np.zeros(len(t), dtype=np.float64)
        steps = np.zeros(len(t), dtype=np.int64)
        terminated = np.zeros(len(t), dtype=bool)
        active = np.ones(len(t), dtype=bool)  # episode not ended within the steps so far
        valid = np.ones(len(t), dtype=bool)
        for j in range(self.n_step):
            tj = t + j
            flags = self._flags_at(env, tj, tj <= newest)
            has_action = (flags & HAS_ACTION) > 0
            valid &= ~active | has_action  # a step still needed has not happened yet
            active &= has_action
            ret += np.where(active, self.gamma**j * self.rewards[env, tj % self.slots], 0.0)
            steps = np.where(active, j + 1, steps)
            terminated |= active & ((flags & TERMINATED) > 0)
            active &= (flags & _DONE) == 0
        return ret, steps, terminated, valid

    def sample(
        self, batch_size: int, rng: np.random.Generator, shares: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """A batch of complete transitions, drawn with ``rng``: uniformly, or with ``shares``
        (one per group) each group's transitions with that chance, however many it holds
        (:meth:`_grouped_draw`).

        Returns ``depth``, ``next_depth`` ``(B, k, H, W)`` uint8; ``goal``, ``next_goal``
        ``(B, goal_dim)`` float32; ``action`` ``(B,)`` int64; ``reward`` ``(B,)`` float32 (the
        n-step return); ``terminated`` ``(B,)`` float32 (1 only for a true termination within
        the n steps); ``discount`` ``(B,)`` float32, ``gamma^m`` for the m steps taken;
        ``demo`` ``(B,)`` float32, 1 where a demonstrator chose the action; prioritized, also
        ``index`` ``(B,)`` int64 (the slots, for :meth:`update_priorities`) and ``weight``
        ``(B,)`` float32. Raises ``ValueError`` if the memory holds no complete transition.
        """
        if self.prioritized:
            if shares is not None:
                raise ValueError("prioritized draws take no shares")
            draw = self._prioritized_draw()
        else:
            draw = self._uniform_draw() if shares is None else self._grouped_draw(shares)
        env_parts, t_parts, have = [], [], 0
        for _ in range(_MAX_SAMPLE_ROUNDS):
            candidates = draw(2 * (batch_size - have) + 8, rng)
            if candidates is None:
                break
            env, t = candidates
            _, _, _, ok = self._n_step(env, t)
            ok &= self._stack_indices(env, t)[1]
            env_parts.append(env[ok])
            t_parts.append(t[ok])
            have += int(ok.sum())
            if have >= batch_size:
                break
        if have < batch_size:
            raise ValueError(f"the replay memory holds too few complete transitions ({have})")
        env = np.concatenate(env_parts)[:batch_size]
        t = np.concatenate(t_parts)[:batch_size]
        batch = self._gather(env, t)
        if self.prioritized:
            index = env * self.slots + t % self.slots
            # (N P(i))^-beta over the batch's largest: N and the priorities' sum cancel
            weight = self.priorities.reshape(-1)[index] ** -self.priority_beta
            batch["index"] = index
            batch["weight"] = (weight / weight.max()).astype(np.float32)
        return batch

    def update_priorities(self, index: np.ndarray, td_errors: np.ndarray) -> None:
        """Set the priorities of the slots ``index`` (a batch's) from their TD errors."""
        p = np.abs(np.asarray(td_errors, dtype=np.float64)).reshape(-1) + PRIORITY_EPS
        self.max_priority = max(self.max_priority, float(p.max()))
        self.priorities.reshape(-1)[np.asarray(index)] = p**self.priority_alpha

    def _prioritized_draw(self):
        """``draw(n, rng)``: ``n`` candidate (env, logical slot) pairs, each transition with the
        chance of its priority (None if the memory holds none)."""
        cumulative = np.cumsum(self.priorities.reshape(-1))
        newest = self.written - 1

        def draw(n: int, rng: np.random.Generator):
            if cumulative[-1] <= 0:
                return None
            u = rng.random(n) * cumulative[-1]
            flat = np.minimum(np.searchsorted(cumulative, u, side="right"), len(cumulative) - 1)
            env, slot = np.divmod(flat, self.slots)
            return env, newest[env] - (newest[env] - slot) % self.slots

        return draw

    def _uniform_draw(self):
        """``draw(n, rng)``: ``n`` candidate (env, logical slot) pairs, each slot held alike
        (None if the memory is empty)."""
        oldest = np.maximum(self.written - self.slots, 0)
        sizes = self.written - oldest
        bounds = np.cumsum(sizes)

        def draw(n: int, rng: np.random.Generator):
            if bounds[-1] == 0:
                return None
            u = rng.integers(0, bounds[-1], size=n)
            env = np.searchsorted(bounds, u, side="right")
            return env, oldest[env] + u - (bounds[env] - sizes[env])

        return draw

    def _grouped_draw(self, shares):
        """``draw(n, rng)``: candidates whose groups fall as ``shares`` says among the
        transitions held: a uniform draw of about ``n / acceptance`` slots, each kept with the
        chance ``share / transitions held`` of its group, scaled so that the most wanted group
        keeps all; a group the memory does not hold gets none and the others share what it
        would have had in proportion (None: no share is held)."""
        shares = np.asarray(shares, dtype=np.float64).reshape(-1)
        if len(shares) > 256 or (shares < 0).any():
            raise ValueError(f"shares must be at most 256 values >= 0, got {shares}")
        wanted = np.zeros(256)
        wanted[: len(shares)] = shares
        ratio = np.divide(wanted, self.held, out=np.zeros(256), where=self.held > 0)
        if ratio.max() <= 0:
            return lambda n, rng: None
        keep = ratio / ratio.max()
        acceptance = float((self.held * keep).sum() / max(len(self), 1))
        uniform = self._uniform_draw()

        def draw(n: int, rng: np.random.Generator):
            env, t = uniform(int(np.ceil(n / acceptance)), rng)
            kept = rng.random(len(t)) < keep[self.groups[env, t % self.slots]]
            return env[kept], t[kept]

        return draw

    def _gather(self, env: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        ret, steps, terminated, _ = self._n_step(env, t)
        t_next = t + steps
        stack, _ = self._stack_indices(env, t)
        next_stack, _ = self._stack_indices(env, t_next)
        s, s_next = t % self.slots, t_next % self.slots
        return {
            "depth": self.frames[env[:, None], stack % self.slots],
            "goal": self.goals[env, s],
            "action": self.actions[env, s].astype(np.int64),
            "reward": ret.astype(np.float32),
            "next_depth": self.frames[env[:, None], next_stack % self.slots],
            "next_goal": self.goals[env, s_next],
            "terminated": terminated.astype(np.float32),
            "discount": (self.gamma**steps).astype(np.float32),
            "demo": ((self.flags[env, s] & DEMO) > 0).astype(np.float32),
        }

    # ------------------------------------------------------------------ resume

    def _config(self) -> dict[str, Any]:
        return {
            "slots": self.slots,
            "n_envs": self.n_envs,
            "frame_stack": self.frame_stack,
            "image_hw": list(self.image_hw),
            "goal_dim": self.goal_dim,
            "n_step": self.n_step,
            "gamma": self.gamma,
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume exactly: the used part of the arrays, counters, config."""
        used = int(min(self.slots, self.written.max(initial=0)))
        return {
            "config": self._config(),
            "used": used,
            "frames": self.frames[:, :used],
            "goals": self.goals[:, :used],
            "actions": self.actions[:, :used],
            "rewards": self.rewards[:, :used],
            "flags": self.flags[:, :used],
            "groups": self.groups[:, :used],
            "episode_group": self.episode_group.copy(),
            "written": self.written.copy(),
            "pending": self.pending.copy(),
            **(
                {"priorities": self.priorities[:, :used], "max_priority": self.max_priority}
                if self.priorities is not None
                else {}
            ),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (arrays may be NumPy arrays or CPU tensors).

        Raises ``ValueError`` if the memory was built with other settings. A state saved before
        slots kept groups puts every slot in group 0.
        """
        config = dict(state["config"])
        config["image_hw"] = list(config["image_hw"])
        if config != self._config():
            raise ValueError(
                f"replay memory settings differ: saved {config}, here {self._config()}"
            )
        used = int(state["used"])
        for name in ("frames", "goals", "actions", "rewards", "flags"):
            getattr(self, name)[:, :used] = np.asarray(state[name])
            getattr(self, name)[:, used:] = 0
        self.groups[:] = 0
        if "groups" in state:
            self.groups[:, :used] = np.asarray(state["groups"])
            self.episode_group[:] = np.asarray(state["episode_group"])
        else:
            self.episode_group[:] = 0
        self.written[:] = np.asarray(state["written"])
        self.pending[:] = np.asarray(state["pending"])
        acted = (self.flags & HAS_ACTION) > 0
        self.held[:] = np.bincount(self.groups[acted], minlength=256)
        if self.priorities is not None:
            if "priorities" in state:
                self.priorities[:, :used] = np.asarray(state["priorities"])
                self.priorities[:, used:] = 0.0
                self.max_priority = float(state["max_priority"])
            else:  # saved without priorities: every transition at the highest
                self.priorities[:] = np.where(acted, self.max_priority**self.priority_alpha, 0)
