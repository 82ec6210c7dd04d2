"""Bad input and long runs: every mistake a user can make at the CLI is one line and exit 2, a
hostile checkpoint is refused without running its code, and the env survives thousands of random
episodes and gives the same rollouts on one Numba thread and on two.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import TINY_ENV

from quaddqn import arena as arenas
from quaddqn.agent import load_policy
from quaddqn.checkpoint import FORMAT_VERSION, load_checkpoint, save_checkpoint
from quaddqn.cli import main
from quaddqn.dqn import DQNConfig
from quaddqn.env import NavConfig, NavVectorEnv
from quaddqn.errors import QuaddqnError
from quaddqn.runconfig import RunConfig, TrainConfig
from quaddqn.sim.scene import distance_to_obstacles
from quaddqn.train import Trainer

CHILD_ENV = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
# The fault tests' env; a learner with fewer, later updates (only loading and saving matter here).
TINY_DQN = DQNConfig(
    buffer_size=300, learning_starts=16, train_freq=16, batch_size=8, hidden=32, precision="fp32"
)


def _invoke(args: list[str]):
    result = CliRunner().invoke(main, args)
    assert "Traceback" not in result.output + result.stderr
    return result


def _one_line_error(result) -> str:
    """The single stderr line of a failed command (exit code 2)."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("quaddqn: error: "), lines
    return lines[0]


# ---------------------------------------------------------------- CLI bad input


@pytest.fixture(scope="module")
def places(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("places")
    blocker = root / "file"
    blocker.write_text("a file, not a folder")
    deep = root / "deep.toml"
    deep.write_text("[env]\narena = " + "[" * 3000 + "]" * 3000 + "\n")
    return {"root": root, "file": blocker, "deep": deep}


BAD_INPUT = [
    (["train", "--arena", "nowhere"], "nowhere: no such arena file or built-in arena"),
    (["train", "--zone", "Q"], "wobbles.toml: zones: unknown zone 'Q'"),
    (["train", "--zone", ","], "wobbles.toml: zones: empty zone list"),
    (["eval", "--policy", "random", "--zone", "Q"], "unknown zone 'Q'"),
    (["replay", "--policy", "random", "--arena", "nowhere", "--out", "{root}/r.gif"], "nowhere"),
    (["arena", "show", "wobbles", "--zone", "Q", "--out", "{root}/m.png"], "unknown zone 'Q'"),
    (["train", "--episodes", "abc"], "'--episodes': 'abc' is not a valid integer"),
    (["train", "--episodes", "0"], "'--episodes': 0 is not in the range x>=1"),
    (["train", "--steps", "-5"], "'--steps': -5 is not in the range x>=1"),
    (["train", "--seed", "1.5"], "'--seed': '1.5' is not a valid integer"),
    (["train", "--num-envs", "0"], "'--num-envs'"),
    (["train", "--device", "gpu"], "'--device': 'gpu' is not one of"),
    (["eval", "--policy", "random", "--episodes", "-3"], "'--episodes'"),
    (["eval", "--policy", "random", "--num-envs", "x"], "'--num-envs'"),
    (["plot", "{root}", "--window", "0"], "'--window'"),
    (["arena", "depth", "wobbles", "--pose", "1,2,x,4", "--out", "{root}/d.npy"], "--pose"),
    (["arena", "depth", "wobbles", "--pose", "1,2,nan,4", "--out", "{root}/d.npy"], "finite"),
    (["arena", "depth", "wobbles", "--pose", "1,2,3", "--out", "{root}/d.npy"], "--pose"),
    (["arena", "depth", "wobbles", "--pose", "1,2,3,4", "--out", "{root}/d.txt"], "--out"),
    (["train", "--run-dir", "{file}"], "'--run-dir': Directory '{file}' is a file"),
    (["train", "--config", "{root}/missing.toml"], "missing.toml: no such file"),
    (["train", "--config", "{deep}"], "deep.toml: not valid TOML: nested too deeply"),
    (["train", "--resume", "{root}/missing"], "missing/resume.pt: no such checkpoint file"),
    (["train", "--init", "{root}/missing.pt"], "missing.pt: no such checkpoint file"),
    (["eval", "{root}/missing.pt"], "missing.pt: no such checkpoint file"),
    (["eval"], "give a checkpoint or --policy"),
    (["eval", "--policy", "random", "--json", "{file}/x.json"], "{file}/x.json: --json: cannot"),
    (["eval", "--policy", "random", "--record", "{file}/rec"], "{file}/rec: --record: cannot"),
    (["replay", "--policy", "random", "--out", "{file}/x.gif"], "{file}/x.gif: --out: cannot"),
    (["replay", "--policy", "random", "--out", "{root}/x.txt"], "--out: must end in .gif"),
    (["replay", "{root}/missing.npz", "--out", "{root}/x.gif"], "missing.npz: no such recording"),
    (["arena", "show", "wobbles", "--out", "{file}/m.png"], "{file}/m.png: --out: cannot"),
    (["arena", "export", "wobbles", "--out", "{file}/m.glb"], "{file}/m.glb: --out: cannot"),
    (["arena", "export", "wobbles", "--out", "{root}/m.xyz"], "m.xyz"),
    (["arena", "depth", "wobbles", "--pose", "1,2,1,0", "--out", "{file}/d.npy"], "--out: cannot"),
    (["plot", "{root}/missing"], "missing/metrics.csv: no such file"),
    (["plot", "{file}"], "'RUN_DIR': Directory '{file}' is a file"),
    (["bogus"], "No such command 'bogus'"),
    (["--bogus"], "No such option '--bogus'"),
    (["arena", "bogus"], "No such command 'bogus'"),
]


@pytest.mark.parametrize(("args", "expected"), BAD_INPUT, ids=[" ".join(a) for a, _ in BAD_INPUT])
def test_bad_input_is_one_line_naming_the_flag_or_file(places, monkeypatch, args, expected):
    monkeypatch.chdir(places["root"])
    fill = {k: str(v) for k, v in places.items()}
    line = _one_line_error(_invoke([a.format(**fill) for a in args]))
    assert expected.format(**fill) in line, line
    assert not (places["root"] / "runs").exists()


def test_a_read_only_output_folder_is_refused_before_the_work(tmp_path, monkeypatch):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    if os.geteuid() == 0:  # root may write anywhere: the OS call answers as for anyone else
        real = os.access

        def access(path, mode, *args, **kwargs):
            if Path(path) == folder and mode & os.W_OK:
                return False
            return real(path, mode, *args, **kwargs)

        monkeypatch.setattr(os, "access", access)
    try:
        line = _one_line_error(
            _invoke(["eval", "--policy", "random", "--json", str(folder / "x.json")])
        )
    finally:
        folder.chmod(0o755)
    assert f"{folder / 'x.json'}: --json: the folder {folder} is not writable" in line


def test_a_missing_output_folder_is_created(tmp_path):
    out = tmp_path / "new" / "deeper" / "eval.json"
    result = _invoke(["eval", "--policy", "straight", "--zone", "A", "--episodes", "1"]
                     + ["--json", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert out.is_file()


def test_real_processes_print_one_line_and_no_traceback(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cases = [
        (["train", "--episodes", "abc"], "'--episodes'"),
        (["eval", "--policy", "random", "--json", f"{blocker}/x.json"], "--json"),
        (["arena", "show", "wobbles", "--zone", "Q", "--out", f"{tmp_path}/m.png"], "zone 'Q'"),
    ]
    for args, expected in cases:
        done = subprocess.run(
            [sys.executable, "-m", "quaddqn.cli", *args],
            capture_output=True,
            text=True,
            env=CHILD_ENV,
            timeout=120,
        )
        assert done.returncode == 2, (args, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (args, lines)
        assert done.stdout == ""


# ---------------------------------------------------------------- hostile checkpoints


class _Exploit:
    """Unpickling this object creates ``marker``: a checkpoint that runs code on load."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("hostile") / "run"
    config = TrainConfig(
        env=TINY_ENV,
        dqn=TINY_DQN,
        run=RunConfig(num_envs=2, episodes=0, steps=40, threads=1, checkpoint_interval=20),
    )
    trainer = Trainer(config, run, seed=0)
    trainer.start()
    trainer.run(progress=False)
    return run


def _hostile(kind: str, run: Path, folder: Path, role: str) -> Path:
    """A bad checkpoint of ``kind`` standing in for ``role`` (``latest.pt`` or ``resume.pt``)."""
    good = run / role
    path = folder / role
    folder.mkdir(parents=True, exist_ok=True)
    if kind == "truncated":
        data = good.read_bytes()
        path.write_bytes(data[: len(data) // 3])
    elif kind == "random-bytes":
        path.write_bytes(np.random.default_rng(7).integers(0, 256, 50_000, np.uint8).tobytes())
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "newer-version":
        torch.save({"format_version": FORMAT_VERSION + 1, "payload": {}}, path)
    elif kind in ("code-on-load-torch", "code-on-load-pickle"):
        marker = folder / "pwned"
        document = {
            "format_version": FORMAT_VERSION,
            "payload": {"kind": "quaddqn-policy", "config": _Exploit(str(marker))},
        }
        if kind.endswith("torch"):
            torch.save(document, path)
        else:
            path.write_bytes(pickle.dumps(document, protocol=2))
    elif kind == "other-shape":
        payload = load_checkpoint(good)
        payload["config"]["dqn"]["hidden"] = 64  # its tensors stay 32 wide
        save_checkpoint(path, payload)
    else:
        raise AssertionError(kind)
    return path


HOSTILE = [
    ("truncated", "not a readable quaddqn checkpoint"),
    ("random-bytes", "not a readable quaddqn checkpoint"),
    ("empty", "not a readable quaddqn checkpoint"),
    ("newer-version", "format_version: 3 is newer than this quaddqn reads (2)"),
    ("code-on-load-torch", "not a readable quaddqn checkpoint"),
    ("code-on-load-pickle", "not a readable quaddqn checkpoint"),
    ("other-shape", "does not fit"),
]


@pytest.mark.parametrize("command", ["eval", "init", "resume"])
@pytest.mark.parametrize(("kind", "expected"), HOSTILE, ids=[k for k, _ in HOSTILE])
def test_hostile_checkpoints_are_refused_and_never_run(tiny_run, tmp_path, command, kind, expected):
    live = tmp_path / "live"
    pickle.loads(pickle.dumps(_Exploit(str(live)))).close()
    assert live.exists(), "the exploit must really run code when unpickled"
    folder = tmp_path / "bad"
    if command == "resume":
        path = _hostile(kind, tiny_run, folder, "resume.pt")
        args = ["train", "--resume", str(folder), "--steps", "60", "--quiet"]
    elif command == "init":
        hidden = 32
        if kind == "other-shape":  # a real checkpoint of a narrower network than the config's
            path, hidden = tiny_run / "latest.pt", 48
        else:
            path = _hostile(kind, tiny_run, folder, "latest.pt")
        config = tmp_path / "tiny.toml"
        config.write_text(
            f'[env]\nzone = "A"\nwidth = 52\nheight = 52\n[dqn]\nhidden = {hidden}\n'
            "precision = 'fp32'\nbuffer_size = 300\n[run]\nnum_envs = 2\nthreads = 1\n"
        )
        args = ["train", "--config", str(config), "--init", str(path), "--steps", "10"]
        args += ["--run-dir", str(tmp_path / "new"), "--quiet"]
    else:
        path = _hostile(kind, tiny_run, folder, "latest.pt")
        args = ["eval", str(path), "--episodes", "1"]
    line = _one_line_error(_invoke(args))
    assert str(path) in line and expected in line, line
    assert not (folder / "pwned").exists()
    assert not (tmp_path / "new" / "latest.pt").exists()


def test_a_resume_checkpoint_is_not_a_policy(tiny_run):
    line = _one_line_error(_invoke(["eval", str(tiny_run / "resume.pt")]))
    assert "resume.pt: kind: 'quaddqn-resume' is not a policy checkpoint" in line


def test_a_policy_checkpoint_is_not_a_resume_checkpoint(tiny_run, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "resume.pt").write_bytes((tiny_run / "latest.pt").read_bytes())
    line = _one_line_error(_invoke(["train", "--resume", str(folder)]))
    assert "resume.pt: learner: missing from the checkpoint" in line


def test_crafted_code_never_runs_in_a_real_process(tiny_run, tmp_path):
    path = _hostile("code-on-load-torch", tiny_run, tmp_path, "latest.pt")
    done = subprocess.run(
        [sys.executable, "-m", "quaddqn.cli", "eval", str(path)],
        capture_output=True,
        text=True,
        env=CHILD_ENV,
        timeout=120,
    )
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "pwned").exists()


@pytest.fixture
def nan_policy(tiny_run, tmp_path) -> Path:
    payload = load_checkpoint(tiny_run / "latest.pt")
    name = next(k for k in payload["model"] if k.endswith("weight"))
    payload["model"][name].view(-1)[0] = float("nan")
    return save_checkpoint(tmp_path / "nan.pt", payload)


def test_a_network_with_non_finite_output_raises_where_it_acts(nan_policy):
    config, act = load_policy(nan_policy)
    env = NavVectorEnv(1, config)
    obs, _ = env.reset(seed=0)
    with pytest.raises(QuaddqnError, match=r"nan\.pt: model: the network outputs non-finite"):
        act(obs)
    line = _one_line_error(_invoke(["eval", str(nan_policy), "--episodes", "1"]))
    assert "nan.pt: model: the network outputs non-finite Q-values" in line


def test_init_from_a_non_finite_network_is_refused(nan_policy, tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(
        '[env]\nzone = "A"\nwidth = 52\nheight = 52\n[dqn]\nhidden = 32\nprecision = "fp32"\n'
        "buffer_size = 300\n[run]\nnum_envs = 2\nthreads = 1\n"
    )
    line = _one_line_error(
        _invoke(
            ["train", "--config", str(config), "--init", str(nan_policy), "--steps", "10"]
            + ["--run-dir", str(tmp_path / "new")]
        )  # fmt: skip
    )
    assert "nan.pt: model: holds non-finite weights" in line


# ---------------------------------------------------------------- long runs


def _random_episodes(name: str, episodes: int, num_envs: int, seed: int, **env) -> dict:
    """Fly random actions over every zone of arena ``name`` until ``episodes`` have ended.

    Checks each step: finite rewards, observations and state; a drone whose sphere reaches
    into a wall or an obstacle (by a plain NumPy distance, not the collision kernel) has its
    collision reported in that step. Returns counts of end reasons.
    """
    config = NavConfig(arena=name, zone="all", **env)
    vec = NavVectorEnv(num_envs, config, autoreset=False)
    sim = vec.sim
    radius = sim.params.radius_m
    rng = np.random.default_rng(seed)
    obs, _ = vec.reset(seed=seed)
    reasons: dict[str, int] = {}
    zones: set[str] = set()
    finished = 0
    while finished < episodes:
        actions = rng.integers(0, vec.single_action_space.n, num_envs)
        obs, reward, terminated, truncated, info = vec.step(actions)
        assert np.all(np.isfinite(reward)), reward
        assert np.all(np.isfinite(sim.state)), "non-finite physics state"
        assert np.all(np.isfinite(obs["goal"]))
        positions = sim.state[:, 0:3]
        for i in np.flatnonzero(~info["collision"]):
            lo, hi = sim.batch.bounds[i]
            wall_m = min(np.min(positions[i] - lo), np.min(hi - positions[i]))
            scene = sim.batch.scene(i).at_time(float(sim.time_s[i]) - config.control_period_s)
            obstacle_m = distance_to_obstacles(scene, positions[i])
            assert min(wall_m, obstacle_m) > radius - 1e-3, (
                f"{name} {info['zone'][i]}: drone {i} at {positions[i]} is "
                f"{radius - min(wall_m, obstacle_m):.3f} m into a surface without a collision"
            )
        done = terminated | truncated
        for i in np.flatnonzero(done):
            reasons[str(info["end_reason"][i])] = reasons.get(str(info["end_reason"][i]), 0) + 1
            zones.add(str(info["zone"][i]))
        finished += int(done.sum())
        if done.any():
            obs, _ = vec.reset(options={"reset_mask": done})
    assert zones == set(arenas.load(name).zones), zones
    return reasons


@pytest.mark.parametrize("name", arenas.builtin_names())
def test_random_episodes_over_every_zone_stay_finite_and_report_collisions(name):
    reasons = _random_episodes(name, 30, 10, seed=3, width=16, height=16, max_steps=60)
    assert reasons.get("collision", 0) > 0


@pytest.mark.slow
@pytest.mark.parametrize("name", arenas.builtin_names())
def test_thousands_of_random_episodes_over_every_zone(name):
    reasons = _random_episodes(name, 2500, 32, seed=11)
    assert sum(reasons.values()) >= 2500
    assert set(reasons) <= {"collision", "goal", "off_route", "too_far", "time_limit"}


ROLLOUT = """
import hashlib, sys
import numba
import numpy as np
from quaddqn.env import NavConfig, NavVectorEnv

print(numba.get_num_threads())
for name in sys.argv[2:]:
    env = NavVectorEnv(6, NavConfig(arena=name, zone="all", max_steps=25))
    digest = hashlib.sha256()
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(int(sys.argv[1])):
        obs, reward, terminated, truncated, info = env.step(rng.integers(0, 5, 6))
        for array in (obs["depth"], obs["goal"], reward, terminated, truncated, env.sim.state):
            digest.update(np.ascontiguousarray(array).tobytes())
    print(name, digest.hexdigest())
"""


def _rollout_hashes(threads: int, steps: int) -> list[str]:
    """``arena sha256`` lines of the rollouts of every built-in arena on ``threads`` threads."""
    done = subprocess.run(
        [sys.executable, "-c", ROLLOUT, str(steps), *arenas.builtin_names()],
        capture_output=True,
        text=True,
        env={**CHILD_ENV, "NUMBA_NUM_THREADS": str(threads)},
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    used, *hashes = done.stdout.splitlines()
    assert int(used) == threads
    assert len(hashes) == len(arenas.builtin_names())
    return hashes


def test_batched_rollouts_are_the_same_on_one_thread_and_two():
    one = _rollout_hashes(1, 40)
    assert one == _rollout_hashes(2, 40)
    assert len({line.split()[1] for line in one}) == len(one)  # the arenas differ


# ---------------------------------------------------------------- damaged recordings


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    from quaddqn.evaluate import run_episodes
    from quaddqn.policies import make_policy

    folder = tmp_path_factory.mktemp("recording")
    config = NavConfig(zone="A", max_steps=6, width=52, height=52)
    policy = make_policy("straight", config, np.random.default_rng(0))
    run_episodes(config, policy, 1, num_envs=1, record_dir=folder)
    return folder / "episode_0000.npz"


def _npz(arrays: dict) -> bytes:
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _damaged(kind: str, good: Path) -> bytes:
    data = good.read_bytes()
    arrays = dict(np.load(good))
    n = len(arrays["positions"])
    changes = {
        "missing-key": {"positions": None},
        "object-array": {"positions": np.array([None, 1], dtype=object)},
        "flat-positions": {"positions": np.zeros(3)},
        "short-yaws": {"yaws": arrays["yaws"][:1]},
        "flat-depths": {"depths": np.zeros((n, 5))},
        "zero-period": {"control_period_s": np.array(0.0)},
        "nan-range": {"max_range_m": np.array(np.nan)},
        "text-version": {"version": np.array("one")},
        "newer-version": {"version": np.array(99)},
    }
    if kind == "truncated":
        return data[: len(data) // 2]
    if kind == "random-bytes":
        return np.random.default_rng(1).integers(0, 256, 3000, np.uint8).tobytes()
    for key, value in changes[kind].items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    return _npz(arrays)


DAMAGED = [
    "truncated",
    "random-bytes",
    "missing-key",
    "object-array",
    "flat-positions",
    "short-yaws",
    "flat-depths",
    "zero-period",
    "nan-range",
    "text-version",
    "newer-version",
]


@pytest.mark.parametrize("kind", DAMAGED)
def test_damaged_recordings_are_one_line_errors(recording, tmp_path, kind):
    path = tmp_path / "episode.npz"
    path.write_bytes(_damaged(kind, recording))
    line = _one_line_error(_invoke(["replay", str(path), "--out", str(tmp_path / "e.gif")]))
    assert f"{path}: " in line, line
    assert not (tmp_path / "e.gif").exists()


def test_the_recording_fixture_replays(recording, tmp_path):
    result = _invoke(["replay", str(recording), "--out", str(tmp_path / "e.gif")])
    assert result.exit_code == 0, result.output
