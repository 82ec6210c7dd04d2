"""Env steps per second while learning: quaddqn's Double DQN beside Stable-Baselines3's DQN.

Both learn on the same env (``QuadNavEnv``, Wobbles zone A by default), in one process on the
same threads, with the same network and settings:

- quaddqn: :func:`quaddqn.bench.train.prepare` and :func:`~quaddqn.bench.train.measure`, the
  default ``TrainConfig`` (4 drones in one ``NavVectorEnv``; precision, layout and threads as
  :mod:`quaddqn.machine` resolves them here: bf16 where the CPU has it in hardware, else fp32;
  channels-last; every core);
- SB3: ``DQN("MultiInputPolicy")`` on ``make_vec_env(QuadNavEnv, n_envs=4)`` (a
  ``DummyVecEnv`` of 4 envs stepped in a Python loop, SB3's usual way), with quaddqn's
  ``QNetwork`` as its network: the features extractor is the QNetwork's convolutional trunk on
  depth / 255 with the goal vector fused, then its 512-unit dense layer; SB3's own head
  (``net_arch=[]``) is the one linear layer to the Q-values, so the two networks are the same
  shape (checked: equal parameter counts). Same batch (32), memory (100,000), learning starts
  (2,000 env steps), one gradient step per 4 env steps (SB3 ``train_freq=1`` vec step of 4
  envs), target copy every 2,000 env steps, Huber loss, Adam (lr 1e-4, eps 1.5e-4), gradient
  clipping at 10, gamma 0.99.

What differs, by design of each library: SB3's target is plain DQN (``max_a Q_target``: two
forward passes a step) where quaddqn's is Double DQN (a third, ``argmax_a Q_online(s')``); SB3
runs in float32 with NCHW tensors, quaddqn in the precision resolved for the machine (bf16:
autocast's numbers, the weights cast to bf16 once a change, not at every forward pass) and
channels-last, its first convolution (8x8, stride 4) run as the equal 2x2 stride-1 one on the
frames' 4x4 space-to-depth (``--forced`` adds quaddqn runs forced to fp32 and to bf16, both
channels-last, so that the default can be set beside the faster of them); SB3 stores every
observation twice (obs and next obs), quaddqn's memory each frame once; SB3 explores with one
coin for all envs, quaddqn one per drone. Both collect untimed to learning starts, take 400
more env steps untimed, then are timed in alternating rounds (so that other load on a shared
machine falls on both alike)::

    .venv/bin/python benchmarks/bench_train_sb3.py [--steps 2000] [--rounds 3] [--forced]
        [--device cpu|cuda] [--json FILE]

Both run on the same torch threads (the count the default resolves: every usable core).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from quaddqn.bench import numba_threads, report
from quaddqn.bench.train import WARMUP_STEPS, Timed, measure, prepare
from quaddqn.env import QuadNavEnv


def sb3_model(arena: str, zone: str, trainer, seed: int, device: str = "cpu"):
    """SB3's DQN with the settings of ``trainer``'s config and quaddqn's network."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_vec_env

    from quaddqn.sb3 import QuaddqnFeatures  # QNetwork's trunk and dense layer

    cfg = trainer.config
    n = cfg.run.num_envs
    env = make_vec_env(QuadNavEnv, n_envs=n, seed=seed, env_kwargs={"arena": arena, "zone": zone})
    return DQN(
        "MultiInputPolicy",
        env,
        learning_rate=cfg.dqn.lr,
        buffer_size=cfg.dqn.buffer_size,
        learning_starts=cfg.dqn.learning_starts,
        batch_size=cfg.dqn.batch_size,
        gamma=cfg.dqn.gamma,
        train_freq=max(cfg.dqn.train_freq // n, 1),  # vec steps: 4 env steps
        gradient_steps=cfg.dqn.gradient_steps,
        target_update_interval=cfg.dqn.target_update_interval,
        exploration_initial_eps=cfg.dqn.eps_start,
        exploration_final_eps=cfg.dqn.eps_end,
        max_grad_norm=cfg.dqn.max_grad_norm,
        policy_kwargs={
            "features_extractor_class": QuaddqnFeatures,
            "net_arch": [],
            "normalize_images": False,
            "optimizer_kwargs": {"eps": cfg.dqn.adam_eps},
        },
        device=device,
        seed=seed,
    )


def sb3_measure(model, steps: int) -> dict:
    """Time ``model.learn`` for ``steps`` env steps; seconds in its ``train`` and env steps."""
    train, step = Timed(model.train), Timed(model.env.step)
    model.train, model.env.step = train, step
    try:
        first = model.num_timesteps
        begin = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False, log_interval=10**9)
        seconds = time.perf_counter() - begin
    finally:
        del model.train, model.env.step
    return {
        "seconds": seconds,
        "env_steps": model.num_timesteps - first,
        "updates": train.calls,
        "train_s": train.seconds,
        "env_s": step.seconds,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arena", default="wobbles")
    parser.add_argument("--zone", default="A")
    parser.add_argument("--steps", type=int, default=2000, help="Env steps timed per round.")
    parser.add_argument("--rounds", type=int, default=3, help="Alternating timing rounds.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--forced", action="store_true", help="Also quaddqn forced to fp32 and to bf16."
    )
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--json", type=Path, default=None, help="Also write figures here.")
    args = parser.parse_args()

    result: dict = {"arena": args.arena, "zone": args.zone, "steps_per_round": args.steps}
    result["load_avg_1min_before"] = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        where = {"device": args.device}
        runs = {"quaddqn": prepare(Path(tmp) / "q", args.arena, args.zone, args.seed, run=where)}
        trainer = runs["quaddqn"]
        result["default_precision"] = trainer.config.dqn.precision
        result["default_channels_last"] = trainer.config.dqn.channels_last
        result["cpu"] = trainer.compute.cpu
        if args.forced:
            for precision in ("fp32", "bf16"):
                forced = {"precision": precision, "channels_last": True}
                runs[f"quaddqn_{precision}"] = prepare(
                    Path(tmp) / precision, args.arena, args.zone, args.seed, forced, run=where
                )
        model = sb3_model(args.arena, args.zone, trainer, args.seed, args.device)
        model.learn(trainer.config.dqn.learning_starts + WARMUP_STEPS, log_interval=10**9)
        ours_params = sum(p.numel() for p in trainer.learner.online.parameters())
        sb3_params = sum(p.numel() for p in model.q_net.parameters())
        if ours_params != sb3_params:
            raise SystemExit(f"networks differ: {ours_params} vs {sb3_params} parameters")
        result["network_parameters"] = ours_params
        totals: dict[str, dict] = {}
        per_round: dict[str, list[float]] = {}
        for _ in range(args.rounds):
            parts = {name: measure(t, args.steps) for name, t in runs.items()}
            parts["sb3"] = sb3_measure(model, args.steps)
            for name, m in parts.items():
                total = totals.setdefault(name, dict.fromkeys(m, 0.0))
                for key, value in m.items():
                    total[key] += value
                per_round.setdefault(name, []).append(m["env_steps"] / m["seconds"])
    for name, m in totals.items():
        result[f"{name}_steps_per_s"] = m["env_steps"] / m["seconds"]
        update_s = m["train_s"] if name == "sb3" else m["sample_s"] + m["update_s"]
        result[f"{name}_update_ms"] = 1e3 * update_s / max(m["updates"], 1)  # sample included
        result[f"{name}_env_pct"] = 100.0 * m["env_s"] / m["seconds"]
    for name in totals:
        if name != "sb3":
            ratios = np.array(per_round[name]) / np.array(per_round["sb3"])
            result[f"{name}_over_sb3"] = result[f"{name}_steps_per_s"] / result["sb3_steps_per_s"]
            result[f"{name}_over_sb3_rounds"] = [round(float(r), 3) for r in ratios]
    forced = [
        result[f"quaddqn_{p}_steps_per_s"]
        for p in ("fp32", "bf16")
        if f"quaddqn_{p}_steps_per_s" in result
    ]
    if forced:
        result["default_over_best_forced"] = result["quaddqn_steps_per_s"] / max(forced)
    result["threads"] = numba_threads()
    result["torch_threads"] = torch.get_num_threads()
    result["load_avg_1min_after"] = os.getloadavg()[0]
    report(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
