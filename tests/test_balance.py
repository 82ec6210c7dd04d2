"""``[dqn] balance_zones``: the replay draws each zone entry's transitions as often as the run
draws its episodes, whatever their length; the groups the memory keeps are the episodes' zone
entries; resumed exactly; off by default (the memory then keeps no groups)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from conftest import assert_resumes_exactly, tiny_config

from quaddqn.memory import START
from quaddqn.train import Trainer


def _balanced(steps: int, balance: bool = True):
    config = tiny_config(steps, zone="A,B,B")
    return replace(config, dqn=replace(config.dqn, balance_zones=balance))


def test_the_memory_keeps_each_episode_s_zone_entry_and_draws_by_entry(tmp_path):
    trainer = Trainer(_balanced(300), tmp_path / "run", seed=3)
    trainer.start()
    trainer.run(progress=False)
    memory, sim = trainer.memory, trainer.env.sim
    assert set(np.unique(memory.groups[:, : len(memory) // memory.n_envs])) == {0, 1, 2}
    for env in range(memory.n_envs):
        # the episode under way: from its START slot to the write head, its zone entry
        head = int(memory.written[env])
        t = head - 1
        while not memory.flags[env, t % memory.slots] & START:
            t -= 1
        episode = memory.groups[env, [s % memory.slots for s in range(t, head)]]
        assert (episode == sim.zone_of[env]).all()
    shares = trainer.replay_shares()
    np.testing.assert_allclose(shares, [1 / 3] * 3)
    env, t = memory._grouped_draw(shares)(30_000, np.random.default_rng(0))
    drawn = np.bincount(memory.groups[env, t % memory.slots], minlength=3) / len(t)
    np.testing.assert_allclose(drawn, shares, atol=0.015)
    # the focus's shares, when set, are the ones the replay follows
    sim.zone_weights = np.array([0.6, 0.2, 0.2])
    np.testing.assert_allclose(trainer.replay_shares(), [0.6, 0.2, 0.2])


def test_a_balanced_run_resumes_exactly(tmp_path):
    assert_resumes_exactly(_balanced, 240, tmp_path, seed=4)


def test_balance_off_keeps_no_groups(tmp_path):
    trainer = Trainer(_balanced(100, balance=False), tmp_path / "run", seed=3)
    trainer.start()
    trainer.run(progress=False)
    assert trainer.replay_shares() is None and not trainer.memory.groups.any()
