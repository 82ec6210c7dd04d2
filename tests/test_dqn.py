"""Double DQN: hand-computed targets, shapes, config, learner, schedules, a learning check."""

from __future__ import annotations

import copy
from dataclasses import replace
from functools import partial

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import assert_resumes_exactly, tiny_config
from torch import nn

from quaddqn.checkpoint import load_checkpoint, save_checkpoint
from quaddqn.dqn import (
    DQNConfig,
    DQNLearner,
    QNetwork,
    double_dqn_targets,
    measure_update_ms,
    space_to_depth,
    synthetic_batch,
)
from quaddqn.errors import QuaddqnError
from quaddqn.memory import ReplayMemory
from quaddqn.schedules import crossings, episode_max_steps, linear_decay
from quaddqn.train import Trainer


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """One intra-op thread: the suite runs one worker a core, and oversubscribed OpenMP threads
    spin-wait each other into 10-100x slowdowns on a shared machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


class _Table(nn.Module):
    """A stand-in Q-network: row ``depth[b, 0, 0, 0]`` of a fixed table of Q-values."""

    def __init__(self, rows) -> None:
        super().__init__()
        self.table = torch.tensor(rows, dtype=torch.float32)

    def forward(self, depth, goal=None):
        return self.table[depth[:, 0, 0, 0].long()]


def _states(ids) -> torch.Tensor:
    depth = torch.zeros(len(ids), 1, 2, 2, dtype=torch.uint8)
    depth[:, 0, 0, 0] = torch.tensor(ids, dtype=torch.uint8)
    return depth


# Next states 0..2. Online argmax: 1, 2, 0. Target argmax: 0, 2, 1.
ONLINE = [[1.0, 3.0, 2.0], [0.0, 0.0, 9.0], [7.0, 1.0, 1.0]]
TARGET = [[5.0, 0.5, 4.0], [1.0, 2.0, 3.0], [-1.0, 2.0, 0.0]]
BATCH = {
    "next_state": [0, 1, 2, 2],
    "reward": [1.0, 0.0, 2.0, -1.0],
    "terminated": [0.0, 0.0, 1.0, 0.0],
    "gamma_n": [0.9, 0.81, 0.9, 0.729],  # n = 1, 2, 1, 3 with gamma 0.9
}
# y = r + gamma_n (1 - terminated) Q_target(s', argmax_a Q_online(s', a)), by hand:
EXPECTED_DOUBLE = [1.0 + 0.9 * 0.5, 0.81 * 3.0, 2.0, -1.0 + 0.729 * -1.0]
# y = r + gamma_n (1 - terminated) max_a Q_target(s', a):
EXPECTED_PLAIN = [1.0 + 0.9 * 5.0, 0.81 * 3.0, 2.0, -1.0 + 0.729 * 2.0]


@pytest.mark.parametrize("double, expected", [(True, EXPECTED_DOUBLE), (False, EXPECTED_PLAIN)])
def test_targets_on_hand_built_batch(double, expected):
    y = double_dqn_targets(
        _Table(ONLINE),
        _Table(TARGET),
        torch.tensor(BATCH["reward"]),
        _states(BATCH["next_state"]),
        None,
        torch.tensor(BATCH["terminated"]),
        torch.tensor(BATCH["gamma_n"]),
        double=double,
    )
    assert y.dtype == torch.float32
    assert torch.allclose(y, torch.tensor(expected), atol=1e-6)


def test_double_target_is_below_plain_max_where_the_argmaxes_differ():
    args = (
        torch.tensor(BATCH["reward"]),
        _states(BATCH["next_state"]),
        None,
        torch.tensor(BATCH["terminated"]),
        torch.tensor(BATCH["gamma_n"]),
    )
    double = double_dqn_targets(_Table(ONLINE), _Table(TARGET), *args, double=True)
    plain = double_dqn_targets(_Table(ONLINE), _Table(TARGET), *args, double=False)
    # Rows 0 and 3: the online argmax is not the target argmax; rows 1 (same) and 2 (terminal).
    assert (double[[0, 3]] < plain[[0, 3]]).all()
    assert torch.equal(double[[1, 2]], plain[[1, 2]])


def test_network_shapes_plain_dueling_goal_and_stack():
    depth = torch.randint(0, 256, (3, 4, 84, 84), dtype=torch.uint8)
    goal = torch.randn(3, 3)
    for dueling in (False, True):
        net = QNetwork(5, in_frames=4, dueling=dueling, goal_dim=3)
        # 84 -> 20 (8s4) -> 9 (4s2) -> 7 (3s1) -> 5 (3s1): 64 * 5 * 5 image features.
        assert net.hidden[0].in_features == 64 * 5 * 5 + 3
        assert net(depth, goal).shape == (3, 5)
    assert QNetwork(3)(depth[:, :1]).shape == (3, 3)
    wide = torch.zeros(3, 1, 64, 96, dtype=torch.uint8)
    assert QNetwork(3, image_hw=(64, 96))(wide).shape == (3, 3)


def test_dueling_head_is_value_plus_centred_advantage():
    torch.manual_seed(0)
    net = QNetwork(4, dueling=True)
    depth = torch.randint(0, 256, (2, 1, 84, 84), dtype=torch.uint8)
    q = net(depth)
    hidden = net.hidden(net.trunk(depth.float() / 255.0))
    value, advantage = net.value(hidden), net.head(hidden)
    assert torch.allclose(q.mean(dim=1, keepdim=True), value, atol=1e-6)
    assert torch.allclose(q - value, advantage - advantage.mean(dim=1, keepdim=True), atol=1e-6)


def test_goal_fusion_uses_the_goal():
    torch.manual_seed(0)
    net = QNetwork(5, goal_dim=3)
    depth = torch.randint(0, 256, (1, 1, 84, 84), dtype=torch.uint8)
    near, far = torch.tensor([[1.0, 1.0, 0.0]]), torch.tensor([[9.0, 0.0, 1.0]])
    assert not torch.allclose(net(depth, near), net(depth, far))
    with pytest.raises(ValueError, match="goal of size 3"):
        net(depth)


def test_input_is_scaled_from_uint8():
    torch.manual_seed(0)
    net = QNetwork(2)
    white = torch.full((1, 1, 84, 84), 255, dtype=torch.uint8)
    by_hand = net.head(net.hidden(net.trunk(torch.ones(1, 1, 84, 84))))
    assert torch.allclose(net(white), by_hand, atol=1e-6)


def _space_to_depth_reference(frames: np.ndarray) -> np.ndarray:
    """(B, k, H, W) -> (B, 16 k, H // 4, W // 4) by loops over the 4x4 block offsets."""
    b, k, h, w = frames.shape
    h, w = h // 4, w // 4
    out = np.empty((b, 16 * k, h, w), frames.dtype)
    for c in range(k):
        for dy in range(4):
            for dx in range(4):
                out[:, 16 * c + 4 * dy + dx] = frames[:, c, dy : 4 * h : 4, dx : 4 * w : 4]
    return out


@pytest.mark.parametrize(
    "dtype, shape",
    [(torch.uint8, (2, 1, 84, 84)), (torch.uint8, (2, 3, 86, 90)), (torch.float32, (2, 2, 84, 88))],
)
def test_space_to_depth_moves_each_block_into_channels(dtype, shape):
    frames = torch.randint(0, 256, shape, dtype=torch.uint8).to(dtype)
    expected = _space_to_depth_reference(frames.numpy())
    for given in (frames, frames.transpose(2, 3).contiguous().transpose(2, 3)):  # any strides
        out = space_to_depth(given)
        assert out.dtype == dtype and out.is_contiguous(memory_format=torch.channels_last)
        assert np.array_equal(out.numpy(), expected)


def _loss_and_grads(net: nn.Module, depth: torch.Tensor, goal: torch.Tensor, forward=None):
    net.zero_grad()
    q = (forward or net)(depth, goal)
    (q * torch.arange(1.0, 6.0, dtype=q.dtype)).sum().backward()
    return q.detach().float(), [p.grad.float() for p in net.parameters()]


def _plain_forward(net: QNetwork, scaled: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The reference: the layers' own modules (nn.Conv2d, 8x8 stride 4) on depth / 255."""
    features = torch.cat([net.trunk(scaled), goal], dim=1)
    return net.head(net.hidden(features))


def _relative_errors(values, reference) -> np.ndarray:
    """Max abs error of each tensor relative to the largest magnitude of its reference."""
    pairs = zip(values, reference, strict=True)
    return np.array([float((v - r).abs().max() / r.abs().max()) for v, r in pairs])


@pytest.mark.parametrize("frames, image_hw", [(1, (84, 84)), (3, (86, 90))])
@pytest.mark.parametrize("bf16", [False, True])
def test_folded_scale_and_space_to_depth_give_the_plain_convolution(frames, image_hw, bf16):
    # The network on the unscaled frames (uint8, or cast to float: 1/255 folded into the first
    # weight), plain or as their space-to-depth (the weight as a 2x2 stride-1 convolution):
    # the Q-values and weight gradients of the plain float32 convolution on depth / 255. In
    # float32 to its rounding; in bf16 autocast (what the learner computes) no farther from
    # float32 than autocast's plain path on depth / 255 is (bf16 alone puts some gradients of
    # this random network 10% off), and the Q-values within 1%.
    torch.manual_seed(0)
    net = QNetwork(5, frames, image_hw, goal_dim=3, hidden=64)
    assert net.trunk[0].weight.shape == (32, frames, 8, 8)
    depth = torch.randint(0, 256, (4, frames, *image_hw), dtype=torch.uint8)
    goal = torch.randn(4, 3)
    scaled = depth.float() / 255.0
    plain = partial(_plain_forward, net)
    reference = _loss_and_grads(net, scaled, goal, plain)
    reference = [reference[0], *reference[1]]
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        q, grads = _loss_and_grads(net, scaled, goal, plain)
        bound = np.maximum(2 * _relative_errors([q, *grads], reference), 1e-2) if bf16 else 1e-5
        s2d = space_to_depth(depth)
        for given in (depth, s2d, depth.float(), s2d.float()):
            q, grads = _loss_and_grads(net, given, goal)
            errors = _relative_errors([q, *grads], reference)
            assert np.all(errors <= bound), (given.shape, given.dtype, errors)
            assert errors[0] <= (1e-2 if bf16 else 1e-5)


def test_learner_with_space_to_depth_gives_the_networks_q_values():
    obs = _obs(6, seed=2)
    plain = DQNLearner(5, _small_config(precision="fp32", channels_last=False))
    s2d = DQNLearner(5, _small_config(precision="fp32", channels_last=True))
    expected = plain.online(torch.as_tensor(obs["depth"]), torch.as_tensor(obs["goal"]))
    np.testing.assert_allclose(s2d.q_values(obs), expected.detach().numpy(), atol=1e-5)


def test_config_round_trip_and_refusals():
    config = DQNConfig(lr=3e-4, n_step=3, eps_fraction=0.2, dueling=True)
    data = config.to_dict()
    assert all(isinstance(v, bool | int | float | str | type(None)) for v in data.values())
    assert DQNConfig.from_dict(data) == config
    assert DQNConfig.from_dict({"lr": 1}).lr == 1.0  # an int is fine for a float
    with pytest.raises(QuaddqnError, match=r"run\.toml: learning_rate: unknown key"):
        DQNConfig.from_dict({"learning_rate": 1e-3}, source="run.toml")
    with pytest.raises(QuaddqnError, match=r"run\.toml: batch_size: must be an integer"):
        DQNConfig.from_dict({"batch_size": 32.5}, source="run.toml")
    with pytest.raises(QuaddqnError, match=r"dueling: must be true or false"):
        DQNConfig.from_dict({"dueling": 1})
    with pytest.raises(QuaddqnError, match=r"run\.toml: gamma: must be in \[0, 1\], got 1\.5"):
        DQNConfig.from_dict({"gamma": 1.5}, source="run.toml")
    assert DQNConfig(eps_fraction=0.1).epsilon_decay_steps(200_000) == 20_000
    assert DQNConfig(eps_decay_steps=123).epsilon_decay_steps(200_000) == 123


def _small_config(**overrides) -> DQNConfig:
    base = {"hidden": 64, "lr": 1e-3, "seed": 1, "precision": "fp32", "channels_last": True}
    return DQNConfig(**{**base, **overrides})


def _obs(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "depth": rng.integers(0, 256, (n, 1, 84, 84), dtype=np.uint8),
        "goal": rng.normal(size=(n, 3)).astype(np.float32),
    }


def test_act_is_epsilon_greedy_and_reproducible():
    learner = DQNLearner(5, _small_config())
    obs = _obs(64)
    greedy = learner.q_values(obs).argmax(axis=1)
    assert np.array_equal(learner.act(obs, 0.0, np.random.default_rng(0)), greedy)
    random = learner.act(obs, 1.0, np.random.default_rng(0))
    reference = np.random.default_rng(0)
    reference.random(64)  # act draws the explore coins first, then the random actions
    assert np.array_equal(random, reference.integers(0, 5, 64))
    a = learner.act(obs, 0.5, np.random.default_rng(7))
    b = learner.act(obs, 0.5, np.random.default_rng(7))
    assert np.array_equal(a, b) and a.dtype == np.int64 and a.shape == (64,)


def _chain_batch():
    """A 2-state chain with known Q*: actions 0 "stay-ish" and 1 "advance".

    s0 -a0-> s0 (r 0), s0 -a1-> s1 (r 0), s1 -a0-> s0 (r 0), s1 -a1-> end (r 1).
    With gamma 0.5: V(s1) = 1, V(s0) = 0.5, so Q* = [[0.25, 0.5], [0.25, 1.0]].
    """
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, 1, 84, 84), dtype=np.uint8)
    state, action, nxt = [0, 0, 1, 1], [0, 1, 0, 1], [0, 1, 0, 0]
    batch = {
        "depth": frames[state],
        "next_depth": frames[nxt],
        "goal": np.zeros((4, 3), np.float32),
        "next_goal": np.zeros((4, 3), np.float32),
        "action": np.array(action),
        "reward": np.array([0.0, 0.0, 0.0, 1.0], np.float32),
        "terminated": np.array([0.0, 0.0, 0.0, 1.0], np.float32),
        "discount": np.full(4, 0.5, np.float32),
    }
    return frames, batch, np.array([[0.25, 0.5], [0.25, 1.0]])


@pytest.mark.parametrize("bf16", [False, True])
def test_learns_the_analytic_q_of_a_two_state_chain(bf16):
    frames, batch, q_star = _chain_batch()
    learner = DQNLearner(2, _small_config(precision="bf16" if bf16 else "fp32", gamma=0.5))
    losses = []
    for step in range(160):
        losses.append(learner.update(batch)["td_loss"])
        if step % 20 == 19:
            learner.sync_target()
    q = learner.q_values({"depth": frames, "goal": np.zeros((2, 3), np.float32)})
    assert np.abs(q - q_star).max() < 0.05
    assert np.mean(losses[-20:]) < 0.01 * np.mean(losses[:20])


def test_sync_target_hard_and_polyak():
    for tau in (1.0, 0.25):
        learner = DQNLearner(3, _small_config(tau=tau))
        before = {k: v.clone() for k, v in learner.target.state_dict().items()}
        for p in learner.online.parameters():
            p.data.add_(1.0)
        learner.sync_target()
        for key, online in learner.online.state_dict().items():
            expected = tau * online + (1 - tau) * before[key]
            assert torch.allclose(learner.target.state_dict()[key], expected, atol=1e-6)


def test_sync_target_hard_copy_on_request():
    learner = DQNLearner(3, _small_config(tau=0.1))
    for p in learner.online.parameters():
        p.data.add_(1.0)
    learner.sync_target(1.0)
    for a, b in zip(learner.online.parameters(), learner.target.parameters(), strict=True):
        assert torch.equal(a, b)


def test_update_takes_a_replay_memory_batch():
    config = _small_config(n_step=3, dueling=True, fuse_goal=False)
    memory = ReplayMemory(200, n_envs=2, frame_stack=2, n_step=3, gamma=config.gamma)
    rng = np.random.default_rng(0)
    obs = _obs(2)
    stacked = np.repeat(obs["depth"], 2, axis=1)
    memory.start(stacked, obs["goal"])
    for step in range(12):
        done = np.array([step % 5 == 4, False])
        memory.add(
            rng.integers(0, 5, 2),
            rng.normal(size=2),
            done,
            np.zeros(2, dtype=bool),
            stacked,
            obs["goal"],
        )
        if done.any():
            memory.start(stacked[done], obs["goal"][done], envs=np.flatnonzero(done))
    learner = DQNLearner(5, config, in_frames=2)
    assert learner.goal_dim == 0
    result = learner.update(memory.sample(8, rng))
    assert set(result) == {"td_loss", "q_values"}
    assert all(isinstance(v, float) and np.isfinite(v) for v in result.values())


def test_importance_weights_scale_each_transition_s_loss():
    _, batch, _ = _chain_batch()
    config = _small_config(gamma=0.5)
    plain, ones, half, zeros = (DQNLearner(2, config) for _ in range(4))
    plain.update(batch)
    ones.update({**batch, "weight": np.ones(4, np.float32)})
    # Rows 2 and 3 weighted 0 of 4: the loss of rows 0 and 1 alone at half weight.
    result = zeros.update({**batch, "weight": np.array([1, 1, 0, 0], np.float32)})
    half.update({**{k: v[:2] for k, v in batch.items()}, "weight": np.full(2, 0.5, np.float32)})
    for a, b, c, d in zip(
        *(n.online.parameters() for n in (plain, ones, half, zeros)), strict=True
    ):
        torch.testing.assert_close(a, b)
        torch.testing.assert_close(c, d)
    assert zeros.td_errors.shape == (4,) and (zeros.td_errors >= 0).all()
    huber = np.where(zeros.td_errors < 1, 0.5 * zeros.td_errors**2, zeros.td_errors - 0.5)
    assert result["td_loss"] == pytest.approx(float((huber * [1, 1, 0, 0]).mean()), rel=1e-5)


def test_state_round_trip_continues_identically(tmp_path):
    frames, batch, _ = _chain_batch()
    config = _small_config(gamma=0.5, precision="fp32")
    first = DQNLearner(2, config)
    for _ in range(3):
        first.update(batch)
    save_checkpoint(tmp_path / "l.pt", {"learner": first.state_dict()})
    state = load_checkpoint(tmp_path / "l.pt")["learner"]
    # Another seed: only load_state_dict can make the two agree.
    second = DQNLearner(2, DQNConfig.from_dict({**state["config"], "seed": 99}))
    second.load_state_dict(state)
    assert second.updates == 3
    for _ in range(3):
        assert first.update(batch) == second.update(batch)
    for a, b in zip(first.online.parameters(), second.online.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("bf16", [False, True])
def test_policy_average_is_the_moving_average_of_the_online_weights(bf16):
    frames, batch, _ = _chain_batch()
    decay = 0.8
    learner = DQNLearner(
        2, _small_config(gamma=0.5, precision="bf16" if bf16 else "fp32", policy_average=decay)
    )
    expected = {k: v.double() for k, v in learner.online.state_dict().items()}
    for _ in range(5):
        learner.update(batch)
        for key, online in learner.online.state_dict().items():
            expected[key] = decay * expected[key] + (1 - decay) * online.double()
    average = learner.policy_state_dict()
    for key, value in expected.items():
        torch.testing.assert_close(average[key].double(), value, rtol=1e-6, atol=1e-7)
        assert not torch.equal(average[key], learner.online.state_dict()[key])
    # The policy's Q-values are those of a plain network holding the average weights.
    reference = QNetwork(2, 1, (84, 84), goal_dim=3, hidden=64)
    reference.load_state_dict(average)
    obs = {"depth": frames, "goal": np.zeros((len(frames), 3), np.float32)}
    with torch.no_grad():
        want = reference(torch.as_tensor(frames), torch.as_tensor(obs["goal"])).numpy()
    np.testing.assert_allclose(learner.policy_q_values(obs), want, rtol=0.05, atol=0.02)


def test_without_averaging_the_policy_is_the_online_network():
    learner = DQNLearner(3, _small_config())
    assert learner.average is None
    assert learner.policy_state_dict().keys() == learner.online.state_dict().keys()
    policy, online = learner.policy_state_dict(), learner.online.state_dict()
    for a, b in zip(policy.values(), online.values(), strict=True):
        assert a.data_ptr() == b.data_ptr()
    obs = _obs(4)
    np.testing.assert_array_equal(learner.policy_q_values(obs), learner.q_values(obs))


def test_state_round_trip_keeps_the_average(tmp_path):
    _, batch, _ = _chain_batch()
    config = _small_config(gamma=0.5, precision="fp32", policy_average=0.5)
    first = DQNLearner(2, config)
    first.update(batch)
    save_checkpoint(tmp_path / "l.pt", {"learner": first.state_dict()})
    second = DQNLearner(2, DQNConfig.from_dict({**config.to_dict(), "seed": 7}))
    second.load_state_dict(load_checkpoint(tmp_path / "l.pt")["learner"])
    first.update(batch), second.update(batch)
    a_weights, b_weights = first.policy_state_dict(), second.policy_state_dict()
    for a, b in zip(a_weights.values(), b_weights.values(), strict=True):
        assert torch.equal(a, b)


def _autocast_update(online, target, optimizer, batch, config) -> float:
    """The update as plain bf16 autocast on the float32 networks (the reference)."""
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    if config.channels_last:
        t["depth"], t["next_depth"] = space_to_depth(t["depth"]), space_to_depth(t["next_depth"])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        best = online(t["next_depth"], t["next_goal"]).argmax(1, keepdim=True)
        with torch.no_grad():
            bootstrap = target(t["next_depth"], t["next_goal"]).float().gather(1, best)
        y = t["reward"] + t["discount"] * (1 - t["terminated"]) * bootstrap.squeeze(1).detach()
        q = online(t["depth"], t["goal"]).float().gather(1, t["action"][:, None]).squeeze(1)
    loss = F.smooth_l1_loss(q, y)
    optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(online.parameters(), config.max_grad_norm)
    optimizer.step()
    return float(loss.detach())


@pytest.mark.parametrize("channels_last", [False, True])
def test_bf16_learner_computes_what_autocast_computes(channels_last):
    # The learner runs on bfloat16 copies of its weights; autocast on the float32 networks must
    # give the same numbers: losses, weights after Adam steps, Q-values, after a target sync
    # and after weights loaded from outside. Channels-last, the learner feeds the networks the
    # space-to-depth frames, and so does the reference.
    config = _small_config(precision="bf16", channels_last=channels_last)
    learner = DQNLearner(5, config)
    online, target = copy.deepcopy(learner.online), copy.deepcopy(learner.target)
    optimizer = torch.optim.Adam(online.parameters(), lr=config.lr, eps=config.adam_eps, fused=True)
    obs = _obs(4, seed=5)
    for i in range(4):
        batch = synthetic_batch(8, 5, DQNConfig(seed=i))
        assert learner.update(batch)["td_loss"] == _autocast_update(
            online, target, optimizer, batch, config
        )
        if i == 1:
            learner.sync_target()
            target.load_state_dict(online.state_dict())
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            depth = torch.as_tensor(obs["depth"])
            depth = space_to_depth(depth) if channels_last else depth
            expected = online(depth, torch.as_tensor(obs["goal"]))
        assert np.array_equal(learner.q_values(obs), expected.float().numpy())
    for a, b in zip(learner.online.parameters(), online.parameters(), strict=True):
        assert torch.equal(a, b)
    other = DQNLearner(5, _small_config(precision="fp32", seed=9))
    learner.online.load_state_dict(other.online.state_dict())
    np.testing.assert_allclose(learner.q_values(obs), other.q_values(obs), rtol=0.05, atol=0.05)


def test_same_seed_same_network_regardless_of_global_rng():
    torch.manual_seed(1)
    a = DQNLearner(5, _small_config(seed=3))
    torch.manual_seed(2)
    b = DQNLearner(5, _small_config(seed=3))
    for pa, pb in zip(a.online.parameters(), b.online.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_linear_decay_at_given_steps():
    assert linear_decay(0, 1.0, 0.1, 1000) == 1.0
    assert linear_decay(500, 1.0, 0.1, 1000) == pytest.approx(0.55)
    assert linear_decay(1000, 1.0, 0.1, 1000) == pytest.approx(0.1)
    assert linear_decay(10**9, 1.0, 0.1, 1000) == pytest.approx(0.1)
    assert linear_decay(5, 1.0, 0.1, 0) == pytest.approx(0.1)


def test_the_learning_rate_anneals_linearly_and_holds():
    config = DQNConfig(lr=1e-4, lr_end=1e-5, lr_decay_steps=60_000)
    assert config.learning_rate(0) == pytest.approx(1e-4)
    assert config.learning_rate(30_000) == pytest.approx(5.5e-5)
    assert config.learning_rate(60_000) == pytest.approx(1e-5)
    assert config.learning_rate(10**7) == pytest.approx(1e-5)
    assert DQNConfig(lr=3e-4).learning_rate(10**7) == 3e-4  # unset: the rate all run
    assert DQNConfig.from_dict(config.to_dict()) == config
    with pytest.raises(QuaddqnError, match=r"lr_end: must be in \(0, lr\]"):
        DQNConfig(lr=1e-4, lr_end=2e-4, lr_decay_steps=10)
    with pytest.raises(QuaddqnError, match=r"lr_decay_steps: must be >= 1 with lr_end"):
        DQNConfig(lr_end=1e-5)


def test_a_run_anneals_adam_s_rate_and_resumes_on_the_schedule(tmp_path):
    def annealed(steps: int):
        config = tiny_config(steps)
        return replace(config, dqn=replace(config.dqn, lr_end=1e-5, lr_decay_steps=300))

    trainer = assert_resumes_exactly(annealed, 400, tmp_path, seed=5)
    (group,) = trainer.learner.optimizer.param_groups
    assert group["lr"] == pytest.approx(1e-5)  # past lr_decay_steps: held at lr_end
    midway = Trainer(annealed(150), tmp_path / "midway", seed=5)
    midway.start()
    midway.run(progress=False)
    (group,) = midway.learner.optimizer.param_groups
    lr = midway.config.dqn.lr
    assert group["lr"] == pytest.approx(lr + 150 / 300 * (1e-5 - lr))  # half way down


def test_episode_length_curriculum():
    assert episode_max_steps(0) == 1000
    assert episode_max_steps(10) == 1200  # the paper's 1000 + 20 per episode
    assert episode_max_steps(100, base=200, slope=5, cap=500) == 500
    assert episode_max_steps(7, base=300, slope=0) == 300


def test_crossings_count_events_of_a_batched_counter():
    assert crossings(0, 4, 4) == 1
    assert crossings(3, 4, 4) == 1
    assert crossings(4, 7, 4) == 0
    assert crossings(0, 16, 4) == 4  # 16 drones stepping at once: 4 events of "every 4 steps"
    assert crossings(10, 10, 4) == 0
    assert crossings(0, 100, 0) == 0


def test_update_timing_helper_runs_every_variant():
    # Runs the helper behind the fp32/bf16 comparison once; the figures themselves are not tested.
    result = measure_update_ms(batch_size=2, repeats=1)
    assert set(result) == {"fp32_ms", "fp32_channels_last_ms", "bf16_channels_last_ms"}
    assert all(v > 0 for v in result.values())
