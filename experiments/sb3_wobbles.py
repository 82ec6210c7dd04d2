"""Stable-Baselines3's DQN through the Wobbles protocol, with quaddqn's network, env and budget.

The same phases as ``experiments/wobbles.sh`` (zones A and B for 300 episodes, then zone D for
700 from that network), the same settings (the ``[env]`` and ``[dqn]`` tables of the configs in
``experiments/configs``, the learner's mapped by :func:`quaddqn.sb3.make_dqn`), 4 envs in SB3's
``DummyVecEnv``. As with ``quaddqn train --init``, the zone D phase is a new learner with the
pretrained weights in both networks, an empty replay memory, and epsilon from 0.3. Evaluated
like ``quaddqn eval`` (the same held-out episodes, greedy), the last network (SB3 keeps no
validation-picked one)::

    .venv/bin/python experiments/sb3_wobbles.py --seed 0 --out runs/sb3-seed0

Writes ``OUT/eval_D.json`` (the keys of ``quaddqn eval --json``) and ``OUT/sb3.json`` (episodes,
env steps and seconds of each phase).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes
from stable_baselines3.common.env_util import make_vec_env

from quaddqn.config import read_toml
from quaddqn.dqn import DQNConfig
from quaddqn.env import NavConfig, QuadNavEnv
from quaddqn.evaluate import run_episodes, summarise
from quaddqn.runconfig import INIT_EPS_START, TrainConfig
from quaddqn.sb3 import greedy_policy, make_dqn, set_epsilon, set_learning_rate

CONFIGS = Path(__file__).resolve().parent / "configs"
STEP_CAP = 10**7  # env steps a phase may take at most; the episode budget ends it first


def dqn_config(name: str, seed: int) -> DQNConfig:
    """The ``[dqn]`` table of ``configs/NAME.toml`` over the defaults."""
    layers = [(f"{name}.toml", read_toml(CONFIGS / f"{name}.toml"))]
    return TrainConfig.layered(layers, {"dqn": {"seed": seed}}).dqn


def env_table(name: str) -> dict:
    """The ``[env]`` table of ``configs/NAME.toml`` (keyword arguments of the env)."""
    return read_toml(CONFIGS / f"{name}.toml").get("env", {})


def phase(model, zone: str, episodes: int) -> dict:
    """Train ``model`` on its env for ``episodes`` episodes summed over its envs."""
    begin = time.perf_counter()
    stop = StopTrainingOnMaxEpisodes(max_episodes=max(1, episodes // model.n_envs))
    model.learn(STEP_CAP, callback=stop, reset_num_timesteps=True, log_interval=10**9)
    return {
        "episodes": int(stop.n_episodes),
        "env_steps": int(model.num_timesteps),
        "seconds": time.perf_counter() - begin,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--pre-episodes", type=int, default=300)
    parser.add_argument("--d-episodes", type=int, default=700)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--n-envs", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)

    def new_model(name: str, zone: str, seed: int):
        config = dqn_config(name, args.seed)
        kwargs = {**env_table(name), "arena": "wobbles", "zone": zone}
        env = make_vec_env(QuadNavEnv, n_envs=args.n_envs, seed=seed, env_kwargs=kwargs)
        return make_dqn(env, config, seed), config

    pre, pre_cfg = new_model("wobbles_AB", "A,B", args.seed)
    set_epsilon(pre, pre_cfg.eps_start, pre_cfg.eps_end, pre_cfg.eps_decay_steps, STEP_CAP)
    set_learning_rate(pre, pre_cfg, STEP_CAP)
    report = {"AB": phase(pre, "A,B", args.pre_episodes)}
    main_model, d_cfg = new_model("wobbles_D", "D", args.seed + 1)
    main_model.policy.load_state_dict(pre.policy.state_dict())  # online and target
    set_epsilon(main_model, INIT_EPS_START, d_cfg.eps_end, d_cfg.eps_decay_steps, STEP_CAP)
    set_learning_rate(main_model, d_cfg, STEP_CAP)
    report["D"] = phase(main_model, "D", args.d_episodes)
    main_model.save(args.out / "sb3_D.zip")

    rows = run_episodes(
        NavConfig(**{**env_table("wobbles_D"), "arena": "wobbles", "zone": "D"}),
        greedy_policy(main_model),
        args.eval_episodes,
    )
    evaluation = {**summarise(rows), "rows": rows}
    (args.out / "eval_D.json").write_text(json.dumps(evaluation, indent=2) + "\n")
    (args.out / "sb3.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report))
    print(
        f"zone D: success {evaluation['success_rate']:.1%}, "
        f"collisions {evaluation['collision_rate']:.1%}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
