"""Replay memory: stacks at episode starts, truncation's final observation, n-step sums, ring wrap,
several envs interleaved, size formula and exact resume.

Frames are 2x2 and spell out which observation they are: pixel (0, 0) the env, (0, 1) the
episode, (1, 0) the step. A sampled row is identified by the newest frame of its stack and checked
against what the fake envs fed in.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from quaddqn.checkpoint import load_checkpoint, save_checkpoint
from quaddqn.memory import HAS_ACTION, ReplayMemory, bytes_needed

HW = (2, 2)


def _frame(env: int, episode: int, t: int) -> np.ndarray:
    frame = np.zeros(HW, dtype=np.uint8)
    frame[0, 0], frame[0, 1], frame[1, 0], frame[1, 1] = env, episode, t, 255
    return frame


def _key(stack: np.ndarray) -> tuple[int, int, int]:
    newest = stack[-1]
    return int(newest[0, 0]), int(newest[0, 1]), int(newest[1, 0])


def _ids(stack: np.ndarray) -> list[int]:
    """Step of each frame in a stack (oldest first)."""
    return [int(f[1, 0]) for f in stack]


def _memory(**kwargs) -> ReplayMemory:
    return ReplayMemory(**{"capacity": 1000, "image_hw": HW, "goal_dim": 3, **kwargs})


def _one_episode(memory: ReplayMemory, rewards, end: str, episode: int = 0, env: int = 0):
    """Feed one episode to a 1-env memory: obs 0..T, rewards[i] for step i, ended by ``end``."""
    k = memory.frame_stack
    stack = np.repeat(_frame(env, episode, 0)[None], k, axis=0)
    memory.start(stack[None], np.zeros((1, 3)))
    for i, reward in enumerate(rewards):
        last = i == len(rewards) - 1
        stack = np.concatenate([stack[1:], _frame(env, episode, i + 1)[None]])
        memory.add(
            [i % 3],
            [reward],
            [last and end == "terminated"],
            [last and end == "truncated"],
            stack[None],
            np.full((1, 3), i + 1.0),
        )


def _by_key(memory: ReplayMemory, n: int = 2000, seed: int = 0, shares=None) -> dict:
    """Sample many rows; one row per distinct transition, keyed by (env, episode, step)."""
    batch = memory.sample(n, np.random.default_rng(seed), shares)
    rows = {}
    for i in range(n):
        rows[_key(batch["depth"][i])] = {name: value[i] for name, value in batch.items()}
    return rows


def test_size_formula_and_log_line(caplog):
    # 84 * 84 frame + action + reward (float32) + flags + group + goal (3 float32) = 7075 bytes.
    assert bytes_needed(1_000_000) == 1_000_000 * (84 * 84 + 1 + 4 + 1 + 1 + 12)
    assert bytes_needed(1_000_000) <= 7.5e9
    with caplog.at_level(logging.INFO, logger="quaddqn.memory"):
        memory = ReplayMemory(10_000, n_envs=4)
    assert memory.nbytes == bytes_needed(10_000)
    assert "10000 slots (4 envs x 2500)" in caplog.text and "0.07 GB" in caplog.text


def test_stacks_at_episode_start_repeat_the_first_frame():
    memory = _memory(frame_stack=4)
    _one_episode(memory, [0.0, 0.0, 0.0, 0.0, 0.0], "truncated", episode=0)
    _one_episode(memory, [0.0, 0.0], "terminated", episode=1)
    rows = _by_key(memory)
    assert sorted(rows) == [(0, 0, t) for t in range(5)] + [(0, 1, t) for t in range(2)]
    assert _ids(rows[(0, 0, 0)]["depth"]) == [0, 0, 0, 0]
    assert _ids(rows[(0, 0, 0)]["next_depth"]) == [0, 0, 0, 1]
    assert _ids(rows[(0, 0, 2)]["depth"]) == [0, 0, 1, 2]
    assert _ids(rows[(0, 0, 4)]["depth"]) == [1, 2, 3, 4]
    # The second episode's stacks never reach back into the first one.
    assert [int(f[0, 1]) for f in rows[(0, 1, 0)]["depth"]] == [1, 1, 1, 1]
    assert _ids(rows[(0, 1, 0)]["depth"]) == [0, 0, 0, 0]
    assert _ids(rows[(0, 1, 1)]["next_depth"]) == [0, 0, 1, 2]


def test_last_transition_bootstraps_from_the_true_final_observation():
    memory = _memory(frame_stack=2, gamma=0.9)
    _one_episode(memory, [1.0, 2.0], "truncated", episode=0)
    _one_episode(memory, [3.0], "terminated", episode=1)
    rows = _by_key(memory)
    truncated = rows[(0, 0, 1)]
    assert _ids(truncated["next_depth"]) == [1, 2] and int(truncated["next_depth"][-1][0, 1]) == 0
    assert truncated["next_goal"].tolist() == [2.0, 2.0, 2.0]
    assert truncated["terminated"] == 0.0  # a time limit bootstraps
    assert truncated["discount"] == pytest.approx(0.9)
    assert truncated["reward"] == 2.0 and truncated["action"] == 1
    terminated = rows[(0, 1, 0)]
    assert _ids(terminated["next_depth"]) == [0, 1] and int(terminated["next_depth"][-1][0, 1]) == 1
    assert terminated["terminated"] == 1.0 and terminated["reward"] == 3.0


@pytest.mark.parametrize("end, terminal", [("terminated", 1.0), ("truncated", 0.0)])
def test_n_step_returns_by_hand(end, terminal):
    memory = _memory(n_step=3, gamma=0.5)
    _one_episode(memory, [1.0, 2.0, 4.0, 8.0], end)
    rows = _by_key(memory)
    # (return, steps taken, next obs, terminated) worked out by hand, gamma 0.5:
    expected = {
        0: (1 + 0.5 * 2 + 0.25 * 4, 3, 3, 0.0),  # 3.0: the window ends before the episode
        1: (2 + 0.5 * 4 + 0.25 * 8, 3, 4, terminal),  # 6.0: ends exactly at the final obs
        2: (4 + 0.5 * 8, 2, 4, terminal),  # 8.0: cut at the episode's end
        3: (8.0, 1, 4, terminal),
    }
    assert sorted(t for _, _, t in rows) == [0, 1, 2, 3]
    for t, (ret, steps, nxt, term) in expected.items():
        row = rows[(0, 0, t)]
        assert row["reward"] == pytest.approx(ret)
        assert row["discount"] == pytest.approx(0.5**steps)
        assert _ids(row["next_depth"]) == [nxt]
        assert row["terminated"] == term


def test_n_step_transitions_wait_for_their_window():
    memory = _memory(n_step=3)
    memory.start(_frame(0, 0, 0)[None, None], np.zeros((1, 3)))
    for t in range(1, 3):
        memory.add([0], [1.0], [False], [False], _frame(0, 0, t)[None, None], np.zeros((1, 3)))
    with pytest.raises(ValueError, match="too few complete transitions"):
        memory.sample(1, np.random.default_rng(0))
    memory.add([0], [1.0], [False], [False], _frame(0, 0, 3)[None, None], np.zeros((1, 3)))
    assert set(_by_key(memory, 50)) == {(0, 0, 0)}


class _FakeEnvs:
    """N envs whose episodes end at random (terminated or truncated) and whose frames name
    themselves; they feed a memory and keep the reference of everything fed."""

    def __init__(self, memory: ReplayMemory, seed: int, next_step: bool) -> None:
        self.memory, self.next_step = memory, next_step
        self.n, self.k = memory.n_envs, memory.frame_stack
        self.rng = np.random.default_rng(seed)
        self.obs: dict = {}  # (env, episode, t) -> stack (k, H, W) the env returned
        self.steps: dict = {}  # (env, episode, t) -> (action, reward)
        self.ends: dict = {}  # (env, episode) -> (length, terminated)
        self.order: list[list] = [[] for _ in range(self.n)]  # keys in the order written
        self.episode = [0] * self.n
        self.t = [0] * self.n
        self.length = [int(self.rng.integers(1, 7)) for _ in range(self.n)]
        self.stacks = [None] * self.n
        self.to_start = list(range(self.n))

    def _observe(self, e: int, stack: np.ndarray) -> None:
        key = (e, self.episode[e], self.t[e])
        self.stacks[e], self.obs[key] = stack, stack
        self.order[e].append(key)

    def _goal(self, e: int) -> list[float]:
        return [float(e), float(self.episode[e]), float(self.t[e])]

    def _start(self, envs: list[int]) -> None:
        if not envs:
            return
        for e in envs:
            self.t[e] = 0
            self._observe(e, np.repeat(_frame(e, self.episode[e], 0)[None], self.k, axis=0))
        stacks = np.stack([self.stacks[e] for e in envs])
        self.memory.start(stacks, np.array([self._goal(e) for e in envs]), envs=envs)

    def step(self) -> None:
        """One vector step; envs whose episode ended start again now (same-step autoreset) or
        on the next step, sitting that step out (Gymnasium's next-step autoreset)."""
        if self.to_start:
            self._start(self.to_start)
        stepping = [e for e in range(self.n) if not (self.next_step and e in self.to_start)]
        self.to_start = []
        if not stepping:
            return
        actions, rewards, terms, truncs = [], [], [], []
        for e in stepping:
            action, reward = int(self.rng.integers(0, 5)), float(self.rng.normal())
            self.steps[(e, self.episode[e], self.t[e])] = (action, reward)
            self.t[e] += 1
            stack = np.concatenate(
                [self.stacks[e][1:], _frame(e, self.episode[e], self.t[e])[None]]
            )
            self._observe(e, stack)
            done = self.t[e] == self.length[e]
            terminated = done and bool(self.rng.random() < 0.5)
            actions.append(action)
            rewards.append(reward)
            terms.append(terminated)
            truncs.append(done and not terminated)
            if done:
                self.ends[(e, self.episode[e])] = (self.t[e], terminated)
        goals = np.array([self._goal(e) for e in stepping])
        stacks = np.stack([self.stacks[e] for e in stepping])
        self.memory.add(actions, rewards, terms, truncs, stacks, goals, envs=stepping)
        for e, term, trunc in zip(stepping, terms, truncs, strict=True):
            if term or trunc:
                self.episode[e] += 1
                self.length[e] = int(self.rng.integers(1, 7))
                self.to_start.append(e)
        if not self.next_step:
            self._start(self.to_start)
            self.to_start = []

    def expected(self, key):
        """The row the memory must return for ``key``, or None if it must not be sampled."""
        e, episode, t = key
        n, gamma = self.memory.n_step, self.memory.gamma
        length, terminated = self.ends.get((e, episode), (None, False))
        ret, steps, ended = 0.0, 0, False
        for j in range(n):
            if (e, episode, t + j) not in self.steps:
                return None  # the n-step window is not complete yet
            ret += gamma**j * self.steps[(e, episode, t + j)][1]
            steps = j + 1
            if t + steps == length:
                ended = True
                break
        order = self.order[e]
        oldest = max(len(order) - self.memory.slots, 0)
        if order.index(key) - min(self.k - 1, t) < oldest:
            return None  # its stack needs frames the ring has overwritten
        nxt = (e, episode, t + steps)
        return {
            "depth": self.obs[key],
            "next_depth": self.obs[nxt],
            "goal": np.array(key, dtype=np.float32),
            "next_goal": np.array(nxt, dtype=np.float32),
            "action": self.steps[key][0],
            "reward": ret,
            "terminated": float(ended and terminated),
            "discount": gamma**steps,
        }


@pytest.mark.parametrize("shares", [None, [1.0]], ids=["uniform", "grouped"])
@pytest.mark.parametrize(
    "n_envs, k, n_step, capacity, next_step",
    [
        (1, 1, 1, 1000, False),
        (3, 4, 1, 3 * 20, False),  # rings wrap
        (3, 3, 3, 3 * 25, True),  # rings wrap, n-step, next-step autoreset
        (2, 2, 2, 2 * 400, True),
    ],
)
def test_interleaved_envs_match_what_they_fed(n_envs, k, n_step, capacity, next_step, shares):
    memory = _memory(capacity=capacity, n_envs=n_envs, frame_stack=k, n_step=n_step, gamma=0.9)
    envs = _FakeEnvs(memory, seed=n_envs * 10 + k, next_step=next_step)
    for _ in range(60):
        envs.step()
    # the transitions counted as they come and go with the ring
    assert memory.held.sum() == memory.held[0] == ((memory.flags & HAS_ACTION) > 0).sum()
    rows = _by_key(memory, n=6000, shares=shares)
    expected = {key: envs.expected(key) for key in envs.steps}
    expected = {key: row for key, row in expected.items() if row is not None}
    assert set(rows) == set(expected)
    for key, row in rows.items():
        want = expected[key]
        assert np.array_equal(row["depth"], want["depth"]), key
        assert np.array_equal(row["next_depth"], want["next_depth"]), key
        assert np.array_equal(row["goal"], want["goal"])
        assert np.array_equal(row["next_goal"], want["next_goal"])
        assert row["action"] == want["action"]
        assert row["reward"] == pytest.approx(want["reward"], rel=1e-5, abs=1e-6)
        assert row["terminated"] == want["terminated"]
        assert row["discount"] == pytest.approx(want["discount"], rel=1e-6)
    if capacity < 100:
        assert len(rows) < len(envs.steps)  # the wrap really dropped transitions


def test_demonstrators_steps_are_sampled_as_demo():
    memory = _memory(frame_stack=2, n_step=3)
    stack = np.repeat(_frame(0, 0, 0)[None], 2, axis=0)
    memory.start(stack[None], np.zeros((1, 3)))
    for i in range(12):  # steps 4-7 flown by a demonstrator
        stack = np.concatenate([stack[1:], _frame(0, 0, i + 1)[None]])
        demo = np.array([4 <= i < 8])
        memory.add([0], [1.0], [i == 11], [False], stack[None], np.zeros((1, 3)), demo=demo)
    rows = _by_key(memory)
    # a row's newest frame is the step its action was taken at
    assert {key[2]: float(row["demo"]) for key, row in rows.items()} == {
        t: float(4 <= t < 8) for t in range(12)
    }


def test_sample_shapes_and_dtypes():
    memory = _memory(n_envs=2, frame_stack=3)
    envs = _FakeEnvs(memory, seed=0, next_step=False)
    for _ in range(10):
        envs.step()
    batch = memory.sample(5, np.random.default_rng(0))
    assert batch["depth"].shape == batch["next_depth"].shape == (5, 3, 2, 2)
    assert batch["depth"].dtype == np.uint8
    assert batch["goal"].shape == (5, 3) and batch["goal"].dtype == np.float32
    assert batch["action"].dtype == np.int64
    for name in ("reward", "terminated", "discount"):
        assert batch[name].shape == (5,) and batch[name].dtype == np.float32


@pytest.mark.parametrize("alpha", [0.0, 0.6])  # uniform; prioritized
def test_resume_gives_the_same_samples_and_writes(tmp_path, alpha):
    kwargs = {"capacity": 2 * 30, "n_envs": 2, "frame_stack": 2, "n_step": 2}
    kwargs["priority_alpha"] = alpha
    straight = _memory(**kwargs)
    uninterrupted = _FakeEnvs(straight, seed=5, next_step=False)
    for _ in range(45):
        uninterrupted.step()
    before = _memory(**kwargs)
    interrupted = _FakeEnvs(before, seed=5, next_step=False)
    for _ in range(20):
        interrupted.step()
    save_checkpoint(tmp_path / "m.pt", {"memory": before.state_dict()})
    resumed = _memory(**kwargs)
    resumed.load_state_dict(load_checkpoint(tmp_path / "m.pt")["memory"])
    interrupted.memory = resumed
    for _ in range(25):  # the rings wrap after the resume
        interrupted.step()
    names = ("frames", "goals", "actions", "rewards", "flags", "groups", "held", "written")
    names += ("pending", "priorities", "max_priority")
    for name in names:
        assert np.array_equal(getattr(straight, name), getattr(resumed, name)), name
    a = straight.sample(64, np.random.default_rng(1))
    b = resumed.sample(64, np.random.default_rng(1))
    for name, value in a.items():
        assert np.array_equal(value, b[name]), name


def _grouped_memory(**kwargs) -> ReplayMemory:
    """A 1-env memory of ten episodes: 0-4 of group 0, 19 steps each; 5-9 of group 2, 3 steps
    each (slots: 100 of group 0, 20 of group 2)."""
    memory = _memory(**kwargs)
    for episode in range(10):
        long = episode < 5
        stack = _frame(0, episode, 0)[None, None]
        memory.start(stack, np.zeros((1, 3)), group=[0 if long else 2])
        steps = 19 if long else 3
        for i in range(steps):
            last = i == steps - 1
            next_stack = _frame(0, episode, i + 1)[None, None]
            memory.add([0], [0.0], [last], [False], next_stack, np.zeros((1, 3)))
    return memory


def _group_shares(memory: ReplayMemory, shares, n: int = 4000) -> float:
    """The share of group 2 (episodes 5-9) among ``n`` sampled transitions."""
    batch = memory.sample(n, np.random.default_rng(3), shares)
    return float(np.mean(batch["depth"][:, -1, 0, 1] >= 5))


def test_shares_weigh_groups_not_steps():
    memory = _grouped_memory()
    assert np.bincount(memory.groups[0, : len(memory)]).tolist() == [100, 0, 20]
    # Transitions: 95 of group 0 and 15 of group 2 (an episode's final slot has no action).
    assert memory.held[:3].tolist() == [95, 0, 15]
    # Uniform: in proportion to the transitions held (95 against 15).
    assert abs(_group_shares(memory, None) - 15 / 110) < 0.03
    # Shares: half each, whatever the steps; a group with no share is never drawn, and the
    # share of a group the memory does not hold (1) goes to the others in proportion.
    assert abs(_group_shares(memory, [0.5, 0.0, 0.5]) - 0.5) < 0.03
    assert _group_shares(memory, [0.0, 0.5, 0.5]) == 1.0
    assert abs(_group_shares(memory, [0.25, 0.5, 0.25]) - 0.5) < 0.03
    with pytest.raises(ValueError, match="too few"):
        memory.sample(8, np.random.default_rng(0), [0.0, 1.0])
    with pytest.raises(ValueError, match="groups must be"):
        memory.start(_frame(0, 0, 0)[None, None], np.zeros((1, 3)), group=[256])


def test_prioritized_draws_follow_the_td_errors_with_importance_weights():
    alpha, beta = 0.5, 0.4
    memory = _grouped_memory(priority_alpha=alpha, priority_beta=beta)
    rng = np.random.default_rng(3)
    # New transitions all at the highest priority yet: drawn as uniformly, weights 1.
    batch = memory.sample(4000, rng)
    assert abs(np.mean(batch["depth"][:, -1, 0, 1] >= 5) - 15 / 110) < 0.03
    assert np.all(batch["weight"] == 1.0)
    # Every slot index names the sampled transition's own slot.
    assert np.array_equal(memory.frames.reshape(-1, *HW)[batch["index"]], batch["depth"][:, -1])
    # TD errors: 8.999 on group 2's transitions (episodes 5-9), 0 on group 0's.
    errors = np.where(batch["depth"][:, -1, 0, 1] >= 5, 8.999, 0.0)
    memory.update_priorities(batch["index"], errors)
    high, low = 9.0**alpha, 1e-3**alpha
    assert memory.max_priority == pytest.approx(9.0)
    batch = memory.sample(4000, rng)
    share = np.mean(batch["depth"][:, -1, 0, 1] >= 5)
    assert abs(share - 15 * high / (15 * high + 95 * low)) < 0.01
    # (N P)^-beta over the batch's largest: a group 0 row weighs (high / low)^beta more.
    group2 = batch["depth"][:, -1, 0, 1] >= 5
    assert not group2.all()
    np.testing.assert_allclose(batch["weight"][~group2], 1.0)
    np.testing.assert_allclose(batch["weight"][group2], (low / high) ** beta, rtol=1e-6)
    # A new transition starts at the highest priority yet.
    memory.start(_frame(0, 10, 0)[None, None], np.zeros((1, 3)))
    memory.add([0], [0.0], [False], [False], _frame(0, 10, 1)[None, None], np.zeros((1, 3)))
    slot = (memory.written[0] - 2) % memory.slots
    assert memory.priorities[0, slot] == pytest.approx(high)
    with pytest.raises(ValueError, match="no shares"):
        memory.sample(8, rng, [0.5, 0.5])


def test_prioritized_slots_follow_their_transitions_around_the_rings():
    memory = _memory(capacity=2 * 30, n_envs=2, frame_stack=2, n_step=2, priority_alpha=0.6)
    envs = _FakeEnvs(memory, seed=4, next_step=False)
    rng = np.random.default_rng(0)
    for _ in range(80):  # both rings wrap more than once
        envs.step()
        if memory.written.min() > 4:
            batch = memory.sample(16, rng)
            newest = memory.frames.reshape(-1, *HW)[batch["index"]]
            assert np.array_equal(newest, batch["depth"][:, -1])
            memory.update_priorities(batch["index"], rng.random(16) * 5)
    acted = (memory.flags & HAS_ACTION) > 0
    assert np.all((memory.priorities > 0) == acted)  # a slot without a transition is never drawn


def test_a_state_without_groups_loads_into_group_zero():
    memory = _grouped_memory()
    state = memory.state_dict()
    del state["groups"], state["episode_group"]
    other = _memory()
    other.load_state_dict(state)
    assert not other.groups.any() and np.array_equal(other.frames, memory.frames)


def test_refuses_misuse():
    memory = _memory()
    frame = _frame(0, 0, 0)[None, None]
    with pytest.raises(ValueError, match="call start first"):
        memory.add([0], [0.0], [False], [False], frame, np.zeros((1, 3)))
    with pytest.raises(ValueError, match="uint8"):
        memory.start(frame.astype(np.float32), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="memory holds"):
        memory.start(np.zeros((1, 1, 3, 3), np.uint8), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="slots per env"):
        ReplayMemory(8, n_envs=4, frame_stack=2, image_hw=HW)
    other = _memory(frame_stack=2)
    with pytest.raises(ValueError, match="settings differ"):
        other.load_state_dict(memory.state_dict())
