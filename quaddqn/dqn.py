"""Double DQN: the Q-network, the target of van Hasselt et al. (2016), and the learner.

The network is the paper's 4 convolutional + 2 dense layers on the depth image (the Nature-DQN
trunk with a fourth 3x3 convolution), with two options the paper names as future work: a dueling
head (Wang et al. 2016) and fusing the goal vector (distance, cos and sin of the bearing) into the
dense layers.

The update reads beside the paper's equation::

    a*  = argmax_a Q_online(s', a)
    y   = r + gamma^n (1 - terminated) Q_target(s', a*)
    L   = Huber(Q_online(s, a) - y)

``terminated`` is true termination only (a crash, leaving the arena, reaching the goal): a time
limit (truncation) bootstraps from the true final observation, which the replay memory keeps.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from quaddqn import config as configs
from quaddqn.errors import where
from quaddqn.schedules import epsilon_greedy, linear_decay

#: Convolutions of the trunk: (out channels, kernel, stride).
CONV_LAYERS = ((32, 8, 4), (64, 4, 2), (64, 3, 1), (64, 3, 1))
#: The uint8 depth value of the far limit: the network sees depth / DEPTH_SCALE in [0, 1].
DEPTH_SCALE = 255.0


class QNetwork(nn.Module):
    """Q-values of every action from a stack of depth frames and, optionally, the goal vector.

    Parameters: ``n_actions``; ``in_frames`` (frame stack k); ``image_hw`` (H, W), at least
    52x52 for the four convolutions; ``dueling`` (V + A - mean A); ``goal_dim`` (0: no goal
    input; else the goal is concatenated to the image features, the input of the dense layers);
    ``hidden`` (width of the dense layer).
    """

    def __init__(
        self,
        n_actions: int,
        in_frames: int = 1,
        image_hw: tuple[int, int] = (84, 84),
        dueling: bool = False,
        goal_dim: int = 0,
        hidden: int = 512,
    ) -> None:
        super().__init__()
        self.n_actions = int(n_actions)
        self.in_frames = int(in_frames)
        self.goal_dim = int(goal_dim)
        self.dueling = bool(dueling)
        layers: list[nn.Module] = []
        channels = in_frames
        for out, kernel, stride in CONV_LAYERS:
            layers += [nn.Conv2d(channels, out, kernel, stride), nn.ReLU()]
            channels = out
        self.trunk = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_features = self.trunk(torch.zeros(1, in_frames, *image_hw)).shape[1]
        self.hidden = nn.Sequential(nn.Linear(n_features + self.goal_dim, hidden), nn.ReLU())
        self.head = nn.Linear(hidden, self.n_actions)
        self.value = nn.Linear(hidden, 1) if self.dueling else None
        # True where the first convolution's weight already holds the 1 / DEPTH_SCALE (the
        # bfloat16 copy of a network, which folds it once a change: see Bf16Copy).
        self.prescaled = False

    def forward(self, depth: torch.Tensor, goal: torch.Tensor | None = None) -> torch.Tensor:
        """Q-values ``(B, n_actions)`` of ``depth`` and ``goal`` ``(B, goal_dim)`` float
        (``None`` when ``goal_dim`` is 0).

        ``depth`` is the frames ``(B, k, H, W)`` or their :func:`space_to_depth` ``(B, 16 k,
        H // 4, W // 4)`` (the same Q-values; the first convolution then runs as a 2x2 stride-1
        convolution, which oneDNN computes faster), in the frames' units (0-255): uint8, or a
        floating tensor of the same integers (``depth.to(dtype)``, exact in bfloat16). The
        scaling to [0, 1] is folded into the first convolution's weight (``weight / 255``), so
        that no pass over the images divides.
        """
        if not depth.is_floating_point():
            depth = depth.to(self.trunk[0].weight.dtype)
        features = self._features(depth)  # (B, 64 * h * w)
        if self.goal_dim:
            if goal is None:
                raise ValueError(f"this network takes a goal of size {self.goal_dim}")
            features = torch.cat([features, goal.to(features.dtype)], dim=1)
        hidden = self.hidden(features)  # (B, hidden)
        advantage = self.head(hidden)  # (B, n_actions)
        if self.value is None:
            return advantage
        return self.value(hidden) + advantage - advantage.mean(dim=1, keepdim=True)

    def _features(self, depth: torch.Tensor) -> torch.Tensor:
        """The trunk's output ``(B, 64 * h * w)`` of the frames (0-255) or their space-to-depth."""
        first = self.trunk[0]
        weight = first.weight if self.prescaled else first.weight / DEPTH_SCALE
        if depth.shape[1] == self.in_frames:
            x = F.conv2d(depth, weight, first.bias, first.stride)  # (B, 32, h, w)
        else:
            x = F.conv2d(depth, space_to_depth_weight(weight), first.bias)  # (B, 32, h, w)
        for layer in itertools.islice(self.trunk, 1, None):
            x = layer(x)
        return x


#: Block of :func:`space_to_depth`: the stride of the first convolution.
BLOCK = CONV_LAYERS[0][2]


def space_to_depth(depth: torch.Tensor) -> torch.Tensor:
    """Frames ``(B, k, H, W)`` as ``(B, 16 k, H // 4, W // 4)``, channels-last in memory.

    Channel ``16 c + 4 dy + dx`` of cell ``(i, j)`` is pixel ``(4 i + dy, 4 j + dx)`` of frame
    ``c``. Rows and columns past the last whole 4x4 block are dropped: the first convolution
    (8x8, stride 4) never reads them. Any dtype; uint8 is rearranged 4 pixels at a time.
    """
    batch, _, height, width = depth.shape
    h, w = height // BLOCK, width // BLOCK
    depth = depth[:, :, : h * BLOCK, : w * BLOCK]
    if depth.dtype == torch.uint8 and depth.is_contiguous() and depth.storage_offset() % 4 == 0:
        # A row of a block is one int32: the copy moves 4x fewer (and aligned) elements.
        rows = depth.view(torch.int32).unflatten(2, (h, BLOCK))  # (B, k, h, dy, w)
        blocks = rows.permute(0, 2, 4, 1, 3).contiguous().view(torch.uint8)  # (B, h, w, k, 16)
    else:
        blocks = depth.unflatten(2, (h, BLOCK)).unflatten(4, (w, BLOCK))  # (B, k, h, dy, w, dx)
        blocks = blocks.permute(0, 2, 4, 1, 3, 5).contiguous()  # (B, h, w, k, dy, dx)
    return blocks.reshape(batch, h, w, -1).permute(0, 3, 1, 2)  # (B, 16 k, h, w)


def space_to_depth_weight(weight: torch.Tensor) -> torch.Tensor:
    """The first convolution's weight ``(O, k, 8, 8)`` as ``(O, 16 k, 2, 2)``: the 2x2 stride-1
    convolution of :func:`space_to_depth`'s output that equals the 8x8 stride-4 one of the
    frames (tap ``(ky, kx)`` of channel ``16 c + 4 dy + dx`` is tap ``(4 ky + dy, 4 kx + dx)``
    of frame ``c``)."""
    out, frames, kh, kw = weight.shape
    taps = weight.unflatten(2, (kh // BLOCK, BLOCK)).unflatten(4, (kw // BLOCK, BLOCK))
    taps = taps.permute(0, 1, 3, 5, 2, 4)  # (O, k, dy, dx, ky, kx)
    return taps.reshape(out, frames * BLOCK * BLOCK, kh // BLOCK, kw // BLOCK)


@torch.no_grad()
def double_dqn_targets(
    online: nn.Module,
    target: nn.Module,
    reward: torch.Tensor,
    next_depth: torch.Tensor,
    next_goal: torch.Tensor | None,
    terminated: torch.Tensor,
    gamma_n: torch.Tensor | float,
    double: bool = True,
) -> torch.Tensor:
    """TD targets ``(B,)`` float32: ``y = r + gamma_n (1 - terminated) Q_target(s', a*)``.

    ``a* = argmax_a Q_online(s', a)`` (Double DQN, van Hasselt et al. 2016), or with ``double``
    false ``a* = argmax_a Q_target(s', a)`` (the plain DQN max, for ablations). ``reward`` ``(B,)``
    is the (n-step) return, ``gamma_n`` ``(B,)`` or scalar the discount ``gamma^n`` of the
    bootstrap, ``terminated`` ``(B,)`` true only for real terminations. ``next_depth`` is uint8
    or already cast to the networks' dtype, so that the two networks share one cast.
    """
    q_target = target(next_depth, next_goal).float()  # (B, A)
    if double:
        best = online(next_depth, next_goal).argmax(dim=1, keepdim=True)  # (B, 1)
    else:
        best = q_target.argmax(dim=1, keepdim=True)
    bootstrap = q_target.gather(1, best).squeeze(1)  # (B,)
    not_done = 1.0 - terminated.float()
    return reward.float() + gamma_n * not_done * bootstrap


def large_margin_loss(
    q_all: torch.Tensor, action: torch.Tensor, demo: torch.Tensor, margin: float
) -> torch.Tensor:
    """DQfD's supervised loss, the mean over the demonstration rows (``demo`` 1) of
    ``max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E)``: zero once the demonstrator's action
    ``a_E`` scores ``margin`` above every other."""
    margins = torch.full_like(q_all, margin).scatter(1, action[:, None], 0.0)
    shortfall = (q_all + margins).max(dim=1).values - q_all.gather(1, action[:, None]).squeeze(1)
    return (shortfall * demo).sum() / demo.sum().clamp(min=1.0)


@dataclass(frozen=True)
class DQNConfig:
    """Every hyperparameter of the learner; intervals are counted in env steps (all drones).

    Defaults aim at a run that learns on a laptop CPU in hours, not the 10M-step Atari budget.
    """

    lr: float = 1e-4  # Adam learning rate
    # if set: the learning rate falls linearly from lr to lr_end over lr_decay_steps env steps,
    # then stays there (annealed, so the late networks move less); unset: lr all run
    lr_end: float | None = None
    lr_decay_steps: int = 0
    adam_eps: float = 1.5e-4
    gamma: float = 0.99
    batch_size: int = 32
    buffer_size: int = 100_000  # transitions (frames) kept; 100k at 84x84 is about 0.7 GB
    learning_starts: int = 2_000  # env steps collected before the first gradient step
    train_freq: int = 4  # env steps per round of gradient steps
    gradient_steps: int = 1  # gradient steps per round
    target_update_interval: int = 2_000  # env steps between target updates
    tau: float = 1.0  # 1: hard copy; < 1: Polyak averaging at each target update
    # > 0: the greedy policy (validation, best.pt, latest.pt) is an exponential moving average
    # of the online weights with this decay per gradient step; 0: the online network itself
    policy_average: float = 0.0
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_steps: int = 20_000  # env steps of the linear decay (about 300 early episodes)
    eps_fraction: float | None = None  # if set: decay over this fraction of the run's steps
    # > 0: this share of training episodes is flown by the planner that sees the map
    # (quaddqn.planner), its transitions stored like any other: demonstrations for the replay
    demo_share: float = 0.0
    # the zones whose episodes may be demonstrations, demo_share of each, comma-separated as the
    # run names them (metrics.csv's zone column: "fields:slalom,D"); empty: every zone
    demo_zones: str = ""
    # > 0: a large-margin loss on the demonstrations' steps (DQfD, Hester et al. 2018): the
    # demonstrator's action must score this much above every other, or the shortfall is
    # added to the loss, weighted by demo_weight and averaged over the batch's demo steps
    demo_margin: float = 0.0
    demo_weight: float = 1.0
    # true: the replay draws each zone's transitions as often as the run draws that zone's
    # episodes (each entry of the zone list alike, or [run] focus_failures' shares), not in
    # proportion to the steps its episodes take (zone D's long episodes fill more of it)
    balance_zones: bool = False
    # > 0: prioritized replay (Schaul et al. 2016): transitions drawn in proportion to
    # (|TD error| + 1e-3)^priority_alpha, new ones at the highest priority yet, and the loss
    # weighted by (N P)^-priority_beta over the batch's largest (quaddqn.memory); 0: uniform
    priority_alpha: float = 0.0
    priority_beta: float = 0.5
    n_step: int = 3  # n-step returns (1: the paper's one-step target; 3 learns faster here)
    huber: bool = True  # Huber (smooth L1) loss; false: mean squared error
    max_grad_norm: float = 10.0  # gradient clipping by global norm; <= 0: off
    double: bool = True  # Double DQN target; false: plain DQN max
    dueling: bool = False
    fuse_goal: bool = True  # feed the goal vector to the dense layers
    hidden: int = 512
    seed: int = 0
    # "auto": bf16 where the hardware computes it (AMX, AVX512-BF16), else fp32 (quaddqn.machine);
    # bf16 runs as autocast would, on bfloat16 copies of the float32 weights
    precision: str = "auto"
    # NHWC convolutions, the first on the space-to-depth frames; unset: decided for the machine
    channels_last: bool | None = None

    @property
    def bf16(self) -> bool:
        """Whether the learner computes in bfloat16 (the precision resolved)."""
        return self.precision == "bf16"

    @property
    def resolved(self) -> bool:
        """Whether nothing is left for the machine to decide."""
        return self.precision != "auto" and self.channels_last is not None

    def __post_init__(self) -> None:
        configs.check(
            "dqn",
            self,
            [
                (self.lr > 0, "lr", "> 0"),
                (
                    self.lr_end is None or 0 < self.lr_end <= self.lr,
                    "lr_end",
                    "in (0, lr] (the rate it anneals to)",
                ),
                (
                    self.lr_end is None or self.lr_decay_steps >= 1,
                    "lr_decay_steps",
                    ">= 1 with lr_end (the env steps it anneals over)",
                ),
                (self.adam_eps > 0, "adam_eps", "> 0"),
                (0.0 <= self.gamma <= 1.0, "gamma", "in [0, 1]"),
                (self.batch_size >= 1, "batch_size", ">= 1"),
                (self.buffer_size >= 1, "buffer_size", ">= 1"),
                (self.learning_starts >= 0, "learning_starts", ">= 0"),
                (self.train_freq >= 1, "train_freq", ">= 1"),
                (self.gradient_steps >= 1, "gradient_steps", ">= 1"),
                (self.target_update_interval >= 1, "target_update_interval", ">= 1"),
                (0.0 < self.tau <= 1.0, "tau", "in (0, 1]"),
                (0.0 <= self.policy_average < 1.0, "policy_average", "in [0, 1)"),
                (0.0 <= self.eps_start <= 1.0, "eps_start", "in [0, 1]"),
                (0.0 <= self.eps_end <= 1.0, "eps_end", "in [0, 1]"),
                (self.eps_decay_steps >= 0, "eps_decay_steps", ">= 0"),
                (
                    self.eps_fraction is None or 0.0 <= self.eps_fraction <= 1.0,
                    "eps_fraction",
                    "in [0, 1]",
                ),
                (0.0 <= self.demo_share < 1.0, "demo_share", "in [0, 1)"),
                (self.demo_margin >= 0, "demo_margin", ">= 0"),
                (self.demo_weight >= 0, "demo_weight", ">= 0"),
                (0.0 <= self.priority_alpha <= 1.0, "priority_alpha", "in [0, 1]"),
                (0.0 <= self.priority_beta <= 1.0, "priority_beta", "in [0, 1]"),
                (
                    not (self.priority_alpha > 0 and self.balance_zones),
                    "priority_alpha",
                    "0 with balance_zones (the replay draws by priority or by zone, not both)",
                ),
                (self.n_step >= 1, "n_step", ">= 1"),
                (self.hidden >= 1, "hidden", ">= 1"),
                (self.precision in ("auto", "fp32", "bf16"), "precision", "auto, fp32 or bf16"),
            ],
        )

    def epsilon_decay_steps(self, total_steps: int | None) -> int:
        """Env steps of the epsilon decay: ``eps_fraction * total_steps`` if both are set."""
        if self.eps_fraction is not None and total_steps:
            return int(round(self.eps_fraction * total_steps))
        return self.eps_decay_steps

    def learning_rate(self, global_step: int) -> float:
        """Adam's learning rate at ``global_step``: ``lr``, or its anneal to ``lr_end``."""
        if self.lr_end is None:
            return self.lr
        return linear_decay(global_step, self.lr, self.lr_end, self.lr_decay_steps)

    def to_dict(self) -> dict[str, Any]:
        """The config as plain types (for TOML, JSON and checkpoints)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "", path: str = "") -> DQNConfig:
        """A config from ``data``; missing keys keep their defaults. An unknown key, a value of
        the wrong type or out of range is a :class:`QuaddqnError` naming ``source`` and the key
        (:func:`quaddqn.config.from_dict`)."""
        data = dict(data)
        # The frame stack is the env's ([env] frame_stack, the observation's shape): configs
        # and checkpoints written before kept a copy here (TrainConfig checks that it agreed).
        data.pop("frame_stack", None)
        if "bf16" in data and "precision" not in data:
            # Configs written before ``precision`` record ``bf16 = true | false``: their runs
            # resume, and their checkpoints load, in the precision they were trained in.
            legacy = data.pop("bf16")
            if not isinstance(legacy, bool):
                key = f"{path}.bf16" if path else "bf16"
                raise where(source, key, f"must be true or false, got {legacy!r}")
            data["precision"] = "bf16" if legacy else "fp32"
        return configs.from_dict(cls, data, source, path)


class DQNLearner:
    """Online and target Q-networks with Adam: acting, the Double DQN update, target sync; and,
    with ``config.policy_average``, the greedy policy's network, a moving average of the online
    weights (:meth:`policy_state_dict`, :meth:`policy_q_values`).

    ``n_actions`` is the env's number of discrete actions; ``in_frames`` and ``image_hw`` the
    shape of its depth observation (frame stack, height, width); ``goal_dim`` the size of the
    goal vector (used only if ``config.fuse_goal``); ``device`` a torch device string. Networks are
    initialised from ``config.seed`` without touching the global torch generator.
    """

    def __init__(
        self,
        n_actions: int,
        config: DQNConfig | None = None,
        image_hw: tuple[int, int] = (84, 84),
        goal_dim: int = 3,
        device: str = "cpu",
        in_frames: int = 1,
    ) -> None:
        config = config or DQNConfig()
        if not config.resolved:
            from quaddqn.machine import resolve

            compute = resolve(config.precision, config.channels_last, threads=1, device=device)
            config = dataclasses.replace(
                config, precision=compute.precision, channels_last=compute.channels_last
            )
        self.config = config
        self.n_actions = int(n_actions)
        self.device = torch.device(device)
        self.goal_dim = int(goal_dim) if self.config.fuse_goal else 0
        cfg = self.config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.online, self.target = (
                QNetwork(n_actions, in_frames, image_hw, cfg.dueling, self.goal_dim, cfg.hidden)
                for _ in range(2)
            )
        self.memory_format = torch.channels_last if cfg.channels_last else torch.contiguous_format
        for net in (self.online, self.target):
            net.to(self.device, memory_format=self.memory_format)
        self.target.load_state_dict(self.online.state_dict())
        self.target.requires_grad_(False)
        self.average = copy.deepcopy(self.target) if cfg.policy_average > 0 else None
        # The fused Adam kernel is several times faster on CPU than the per-tensor loop.
        self.optimizer = torch.optim.Adam(
            self.online.parameters(), lr=cfg.lr, eps=cfg.adam_eps, fused=True
        )
        self.updates = 0
        self.td_errors = np.zeros(0, dtype=np.float32)  # |TD error| of the last weighted batch
        # bf16: the networks run on bfloat16 copies of their float32 weights, cast once a
        # change instead of by autocast at every forward pass (the same numbers).
        self._online_bf16 = Bf16Copy(self.online) if cfg.bf16 else None
        self._target_bf16 = Bf16Copy(self.target) if cfg.bf16 else None
        self._average_bf16 = (
            Bf16Copy(self.average) if cfg.bf16 and self.average is not None else None
        )
        self._compute_dtype = torch.bfloat16 if cfg.bf16 else torch.float32

    def _autocast(self) -> torch.autocast:
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.config.bf16)

    def _online_net(self) -> nn.Module:
        """The network that computes the online Q-values (the bf16 copy when bf16 is on)."""
        return self.online if self._online_bf16 is None else self._online_bf16.module()

    def _target_net(self) -> nn.Module:
        return self.target if self._target_bf16 is None else self._target_bf16.module()

    def _tensors(self, depth: np.ndarray, goal: np.ndarray | None):
        """Depth ``(B, k, H, W)`` uint8 and goal ``(B, goal_dim)`` as tensors on the device;
        with channels-last, the depth as its :func:`space_to_depth` (cheap on uint8)."""
        depth_t = torch.as_tensor(depth, device=self.device)
        if self.config.channels_last:
            depth_t = space_to_depth(depth_t)  # (B, 16 k, H // 4, W // 4)
        else:
            depth_t = depth_t.contiguous()
        if not self.goal_dim:
            return depth_t, None
        goal_t = torch.as_tensor(np.asarray(goal, dtype=np.float32), device=self.device)
        return depth_t, goal_t

    @torch.no_grad()
    def q_values(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Q-values ``(N, n_actions)`` float32 of a batch of observations (``depth``, ``goal``)."""
        return self._q_values(self._online_net(), obs)

    @torch.no_grad()
    def policy_q_values(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Q-values of the greedy policy's network (the average, else the online network)."""
        if self.average is None:
            return self.q_values(obs)
        average = self.average if self._average_bf16 is None else self._average_bf16.module()
        return self._q_values(average, obs)

    def _q_values(self, network: nn.Module, obs: dict[str, np.ndarray]) -> np.ndarray:
        depth, goal = self._tensors(obs["depth"], obs.get("goal"))
        with self._autocast():
            return network(depth, goal).float().cpu().numpy()

    def policy_state_dict(self) -> dict[str, torch.Tensor]:
        """The greedy policy's weights: what ``best.pt`` and ``latest.pt`` hold."""
        return (self.online if self.average is None else self.average).state_dict()

    @torch.no_grad()
    def reset_average(self) -> None:
        """Start the average afresh at the online weights (after loading pretrained ones)."""
        if self.average is not None:
            self.average.load_state_dict(self.online.state_dict())

    def act(
        self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Epsilon-greedy actions ``(N,)`` int64 for a batch of N observations.

        Draws exactly ``N`` uniforms and ``N`` random actions from ``rng`` on every call, whatever
        ``epsilon`` is, so the stream of random numbers does not depend on the Q-values.
        """

        def greedy() -> np.ndarray:
            return self.q_values(obs).argmax(axis=1)

        return epsilon_greedy(greedy, len(obs["depth"]), self.n_actions, epsilon, rng)

    def set_learning_rate(self, lr: float) -> None:
        """Adam's step size from now on (the trainer sets it from :meth:`DQNConfig.learning_rate`
        before each round of updates, so a resumed run continues the schedule)."""
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One gradient step on a batch from the replay memory; returns ``td_loss`` and
        ``q_values`` (mean Q of the taken actions) as floats.

        ``batch`` holds ``depth``, ``next_depth`` ``(B, k, H, W)`` uint8; ``goal``, ``next_goal``
        ``(B, g)``; ``action`` ``(B,)`` int; ``reward`` (n-step return), ``terminated``,
        ``discount`` (``gamma^n``) ``(B,)``; and, for ``demo_margin``, ``demo`` ``(B,)`` (1: a
        demonstrator's step), whose :func:`large_margin_loss` joins the TD loss; with
        ``weight`` ``(B,)`` (prioritized replay) the TD loss is the weighted mean and
        :attr:`td_errors` the batch's absolute TD errors (NumPy, for the new priorities).
        """
        cfg = self.config
        depth, goal = self._tensors(batch["depth"], batch.get("goal"))
        next_depth, next_goal = self._tensors(batch["next_depth"], batch.get("next_goal"))
        action = torch.as_tensor(batch["action"], device=self.device).long()
        reward = torch.as_tensor(batch["reward"], device=self.device).float()
        terminated = torch.as_tensor(batch["terminated"], device=self.device).float()
        gamma_n = torch.as_tensor(batch["discount"], device=self.device).float()
        online = self._online_net()
        with self._autocast():
            y = double_dqn_targets(
                online,
                self._target_net(),
                reward,
                next_depth.to(self._compute_dtype),  # one cast for both networks
                next_goal,
                terminated,
                gamma_n,
                cfg.double,
            )  # (B,)
            q_all = online(depth, goal).float()  # (B, A)
        q = q_all.gather(1, action[:, None]).squeeze(1)  # (B,)
        if "weight" in batch:
            weight = torch.as_tensor(batch["weight"], device=self.device).float()
            each = (F.smooth_l1_loss if cfg.huber else F.mse_loss)(q, y, reduction="none")
            td_loss = (weight * each).mean()
            self.td_errors = (q - y).detach().abs().cpu().numpy()
        else:
            td_loss = F.smooth_l1_loss(q, y) if cfg.huber else F.mse_loss(q, y)
        loss = td_loss
        if cfg.demo_margin > 0 and "demo" in batch:
            demo = torch.as_tensor(batch["demo"], device=self.device).float()
            if bool(demo.any()):
                loss = td_loss + cfg.demo_weight * large_margin_loss(
                    q_all, action, demo, cfg.demo_margin
                )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self._online_bf16 is not None:
            self._online_bf16.grads_to_master()
        if cfg.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self.online.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        if self._online_bf16 is not None:
            self._online_bf16.master_changed()  # Adam's in-place step goes unversioned
        if self.average is not None:
            with torch.no_grad():
                online = list(self.online.parameters())
                torch._foreach_lerp_(
                    list(self.average.parameters()), online, 1 - cfg.policy_average
                )
            if self._average_bf16 is not None:
                self._average_bf16.master_changed()
        self.updates += 1
        return {"td_loss": float(td_loss.detach()), "q_values": float(q.detach().mean())}

    @torch.no_grad()
    def sync_target(self, tau: float | None = None) -> None:
        """Move the target network towards the online one: a copy if ``tau`` is 1, else
        ``target = tau * online + (1 - tau) * target`` (Polyak). ``tau`` defaults to the
        config's; pass 1.0 for a hard copy (e.g. after loading pretrained weights)."""
        tau = self.config.tau if tau is None else tau
        pairs = zip(
            self.target.state_dict().values(), self.online.state_dict().values(), strict=True
        )
        for t, o in pairs:
            if tau >= 1.0 or not t.is_floating_point():
                t.copy_(o)
            else:
                t.lerp_(o, tau)
        if self._target_bf16 is not None:
            self._target_bf16.master_changed()

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimizer, config and update count, as tensors and plain types."""
        return {
            "config": self.config.to_dict(),
            "n_actions": self.n_actions,
            "goal_dim": self.goal_dim,
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
            **({} if self.average is None else {"average": self.average.state_dict()}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (the networks must have the same shape)."""
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
        if self.average is not None:
            self.average.load_state_dict(state["average"])
        for shadow in (self._online_bf16, self._target_bf16, self._average_bf16):
            if shadow is not None:
                shadow.master_changed()


class Bf16Copy:
    """A bfloat16 copy of a float32 :class:`QNetwork` that computes for it, as bf16 autocast would.

    Autocast casts every weight to bfloat16 at every forward pass; this copy casts them once per
    change of the float32 weights (the master, which the optimizer steps and checkpoints hold).
    The first convolution's weight is held as ``bf16(weight / DEPTH_SCALE)``, the value autocast
    gives the folded weight, and its gradient goes back through the same division, so that the
    numbers stay autocast's. :meth:`module` refreshes the copy when the master changed: after
    :meth:`master_changed`, or when any master tensor's version counter moved
    (``load_state_dict``, ``copy_``, in-place ops; not ``.data`` writes, nor the fused
    optimizers, whose callers say so). Gradients of a backward pass through the copy go to the
    master with :meth:`grads_to_master`, cast to float32 as autocast's backward casts them.
    """

    def __init__(self, master: QNetwork) -> None:
        self.master = master
        self._copy = copy.deepcopy(master).to(torch.bfloat16)
        self._copy.prescaled = True
        # Every parameter but the first convolution's weight (index 0) is a plain cast.
        self._mine = list(self._copy.parameters())
        self._masters = list(master.parameters())
        assert self._masters[0] is master.trunk[0].weight
        self._versions: tuple[int, ...] | None = None  # of the master at the last refresh

    def master_changed(self) -> None:
        """Mark the master's weights as changed (refreshed at the next :meth:`module`)."""
        self._versions = None

    def module(self) -> QNetwork:
        """The bfloat16 network, its weights those of the master rounded to bfloat16."""
        versions = tuple(p._version for p in self._masters)
        if versions != self._versions:
            with torch.no_grad():
                torch._foreach_copy_(self._mine[1:], self._masters[1:])
                self._mine[0].copy_(self._masters[0] / DEPTH_SCALE)
            self._versions = versions
        return self._copy

    def grads_to_master(self) -> None:
        """Move the copy's gradients to the master's ``.grad`` as float32; the copy keeps none."""
        into, grads = [], []
        for master, mine in zip(self._masters, self._mine, strict=True):
            if mine.grad is None:
                master.grad = None
                continue
            if master.grad is None:
                master.grad = torch.empty_like(master)
            into.append(master.grad)
            grads.append(mine.grad)
            mine.grad = None
        if grads:
            torch._foreach_copy_(into, grads)  # one call for all the casts
        if self._masters[0].grad is not None:
            self._masters[0].grad.div_(DEPTH_SCALE)  # the fold's backward, in float32 as autocast


def synthetic_batch(
    batch_size: int,
    n_actions: int,
    config: DQNConfig,
    image_hw=(84, 84),
    goal_dim: int = 3,
    frames: int = 1,
) -> dict[str, np.ndarray]:
    """A random batch shaped like the replay memory's (``frames`` stacked), for timing and
    smoke checks."""
    rng = np.random.default_rng(config.seed)
    shape = (batch_size, frames, *image_hw)
    return {
        "depth": rng.integers(0, 256, shape, dtype=np.uint8),
        "next_depth": rng.integers(0, 256, shape, dtype=np.uint8),
        "goal": rng.normal(size=(batch_size, goal_dim)).astype(np.float32),
        "next_goal": rng.normal(size=(batch_size, goal_dim)).astype(np.float32),
        "action": rng.integers(0, n_actions, batch_size),
        "reward": rng.normal(size=batch_size).astype(np.float32),
        "terminated": (rng.random(batch_size) < 0.1).astype(np.float32),
        "discount": np.full(batch_size, config.gamma, dtype=np.float32),
    }


#: Settings :func:`measure_update_ms` compares: name -> (precision, channels_last).
UPDATE_VARIANTS = {
    "fp32_ms": ("fp32", False),
    "fp32_channels_last_ms": ("fp32", True),
    "bf16_channels_last_ms": ("bf16", True),
}


def measure_update_ms(
    batch_size: int = 32,
    n_actions: int = 5,
    repeats: int = 30,
    variants=UPDATE_VARIANTS,
    frames: int = 1,
) -> dict[str, float]:
    """Median wall time (ms) of one :meth:`DQNLearner.update` at ``batch_size`` on stacks of
    ``frames`` depth frames, per variant.

    The variants run interleaved in one process, so a busy machine slows them alike; compare them
    with each other, not across runs.
    """
    runs = {}
    for name, (precision, channels_last) in variants.items():
        config = DQNConfig(batch_size=batch_size, precision=precision, channels_last=channels_last)
        learner = DQNLearner(n_actions, config, in_frames=frames)
        batch = synthetic_batch(batch_size, n_actions, config, frames=frames)
        for _ in range(3):  # warm-up: oneDNN picks its kernels on first use
            learner.update(batch)
        runs[name] = (learner, batch, [])
    for _ in range(repeats):
        for learner, batch, times in runs.values():
            start = time.perf_counter()
            learner.update(batch)
            times.append(1e3 * (time.perf_counter() - start))
    return {name: float(np.median(times)) for name, (_, _, times) in runs.items()}
