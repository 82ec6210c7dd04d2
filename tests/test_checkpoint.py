"""Checkpoints: round trip with weights_only=True, atomic writes, and every refusal."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from quaddqn.checkpoint import (
    FORMAT_VERSION,
    load_checkpoint,
    numpy_rng_state,
    save_checkpoint,
    set_numpy_rng_state,
    set_torch_rng_state,
    torch_rng_state,
)
from quaddqn.errors import QuaddqnError


class _Exploit:
    """Unpickling this object would create ``marker``: it must never happen."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _payload() -> dict:
    return {
        "model": {"w": torch.arange(6, dtype=torch.float32).reshape(2, 3)},
        "frames": np.arange(24, dtype=np.uint8).reshape(2, 3, 4),
        "flags": np.array([True, False]),
        "counters": {"global_step": 12345, "episode": 7, "best": -1.5},
        "name": "run",
        "nothing": None,
        "betas": (0.9, 0.999),
        "sizes": [1, 2, 3],
        "by_int": {0: "a", 1: "b"},
        "np_scalar": np.float32(2.5),
    }


def test_round_trip_restores_every_value(tmp_path):
    path = save_checkpoint(tmp_path / "ckpt.pt", _payload())
    loaded = load_checkpoint(path, required=("model", "counters"))
    assert torch.equal(loaded["model"]["w"], torch.arange(6.0).reshape(2, 3))
    assert loaded["frames"].dtype == torch.uint8
    assert np.array_equal(loaded["frames"].numpy(), np.arange(24).reshape(2, 3, 4))
    assert loaded["flags"].tolist() == [True, False]
    assert loaded["counters"] == {"global_step": 12345, "episode": 7, "best": -1.5}
    assert loaded["name"] == "run" and loaded["nothing"] is None
    assert loaded["betas"] == (0.9, 0.999) and loaded["sizes"] == [1, 2, 3]
    assert loaded["by_int"] == {0: "a", 1: "b"}
    assert loaded["np_scalar"] == 2.5 and type(loaded["np_scalar"]) is float


def test_file_is_readable_by_plain_weights_only_load(tmp_path):
    path = save_checkpoint(tmp_path / "ckpt.pt", {"x": torch.ones(2)})
    document = torch.load(path, weights_only=True)
    assert document["format_version"] == FORMAT_VERSION
    assert torch.equal(document["payload"]["x"], torch.ones(2))


def test_random_states_round_trip(tmp_path):
    rng = np.random.default_rng(42)
    rng.random(5)
    torch.manual_seed(3)
    torch.rand(4)
    save_checkpoint(tmp_path / "c.pt", {"np": numpy_rng_state(rng), "torch": torch_rng_state()})
    expected_np = rng.random(8)
    expected_torch = torch.rand(8)
    loaded = load_checkpoint(tmp_path / "c.pt")
    fresh = np.random.default_rng(0)
    set_numpy_rng_state(fresh, loaded["np"])
    set_torch_rng_state(loaded["torch"])
    assert np.array_equal(fresh.random(8), expected_np)
    assert torch.equal(torch.rand(8), expected_torch)


def test_save_replaces_atomically_and_leaves_no_temp_files(tmp_path):
    path = tmp_path / "sub" / "latest.pt"
    save_checkpoint(path, {"v": 1})
    save_checkpoint(path, {"v": 2})
    assert load_checkpoint(path)["v"] == 2
    assert sorted(os.listdir(path.parent)) == ["latest.pt"]


def test_save_refuses_other_objects_before_writing(tmp_path):
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"v": 1})
    with pytest.raises(TypeError, match=r"payload\.bad\.x"):
        save_checkpoint(path, {"bad": {"x": _Exploit(str(tmp_path / "m"))}})
    with pytest.raises(TypeError, match="object arrays"):
        save_checkpoint(path, {"a": np.array([None, 1], dtype=object)})
    with pytest.raises(TypeError, match="must be a dict"):
        save_checkpoint(path, [1, 2])
    assert load_checkpoint(path)["v"] == 1
    assert sorted(os.listdir(tmp_path)) == ["c.pt"]


def test_missing_file(tmp_path):
    with pytest.raises(QuaddqnError, match="nope.pt: no such checkpoint"):
        load_checkpoint(tmp_path / "nope.pt")


def test_truncated_file(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"x": torch.zeros(1000)})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(QuaddqnError, match=r"c\.pt: not a readable quaddqn checkpoint"):
        load_checkpoint(path)


def test_random_bytes(tmp_path):
    path = tmp_path / "noise.pt"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(QuaddqnError, match=r"noise\.pt: not a readable"):
        load_checkpoint(path)


@pytest.mark.parametrize("writer", ["pickle", "torch"])
def test_crafted_pickle_never_runs(tmp_path, writer):
    live = tmp_path / "live"
    pickle.loads(pickle.dumps(_Exploit(str(live)))).close()
    assert live.exists(), "the exploit payload must be real for this test to mean anything"
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    document = {"format_version": FORMAT_VERSION, "payload": {"x": _Exploit(str(marker))}}
    if writer == "pickle":
        path.write_bytes(pickle.dumps(document, protocol=2))
    else:
        torch.save(document, path)
    with pytest.raises(QuaddqnError, match=r"evil\.pt: not a readable"):
        load_checkpoint(path)
    assert not marker.exists()


def test_newer_format_version(tmp_path):
    path = tmp_path / "future.pt"
    torch.save({"format_version": FORMAT_VERSION + 1, "payload": {}}, path)
    with pytest.raises(QuaddqnError, match=r"future\.pt: format_version: .*newer"):
        load_checkpoint(path)


def test_not_a_quaddqn_document(tmp_path):
    path = tmp_path / "weights.pt"
    torch.save({"w": torch.ones(1)}, path)
    with pytest.raises(QuaddqnError, match=r"weights\.pt: format_version: missing"):
        load_checkpoint(path)
    torch.save({"format_version": FORMAT_VERSION}, path)
    with pytest.raises(QuaddqnError, match=r"weights\.pt: payload: missing"):
        load_checkpoint(path)


def test_missing_required_key(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"model": {}})
    with pytest.raises(QuaddqnError, match=r"c\.pt: optimizer: missing"):
        load_checkpoint(path, required=("model", "optimizer"))


def test_the_shipped_checkpoint_evaluates_on_a_fresh_clone():
    """checkpoints/ holds a trained Wobbles policy that eval and replay use without training."""
    from pathlib import Path

    from quaddqn.agent import load_policy
    from quaddqn.evaluate import run_episodes

    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "wobbles-seed1.pt"
    config, act = load_policy(shipped, zone="D")
    assert config.arena == "wobbles" and config.zone == "D"
    rows = run_episodes(config, act, 2, seed=0, num_envs=2)
    assert len(rows) == 2 and all(r["length"] > 0 for r in rows)


def test_the_shipped_generalist_flies_a_density_it_never_trained_on():
    """checkpoints/general-seed0.pt: the general curriculum's network, its 120-degree camera
    and its action set (it can slow down) in its config, flies held-out dense pillar fields
    as it is."""
    from pathlib import Path

    from quaddqn.agent import load_policy
    from quaddqn.evaluate import run_episodes

    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "general-seed0.pt"
    assert shipped.stat().st_size < 8 * 1024**2
    config, act = load_policy(shipped, arena="fields", zone="pillars-dense")
    assert (config.arena, config.zone, config.hfov_deg) == ("fields", "pillars-dense", 120.0)
    assert config.action_set == "yaw5_slow"
    rows = run_episodes(config, act, 2, seed=0, num_envs=2)
    assert len(rows) == 2 and all(r["length"] > 0 for r in rows)


def test_saved_checkpoints_are_readable_like_any_new_file(tmp_path):
    import os
    import stat

    path = save_checkpoint(tmp_path / "c.pt", {"x": 1})
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask


def test_a_flipped_byte_in_a_tensor_is_refused(tmp_path):
    # torch.load reads a flipped byte inside a tensor's data without a word: the checksum sees it.
    path = save_checkpoint(tmp_path / "c.pt", {"model": {"w": torch.full((64,), 1.5)}})
    raw = bytearray(path.read_bytes())
    at = raw.find(np.float32(1.5).tobytes() * 4)
    assert at > 0
    raw[at + 1] ^= 0x10
    path.write_bytes(bytes(raw))
    assert torch.load(path, weights_only=True)["payload"]["model"]["w"][0] != 1.5  # it loads
    with pytest.raises(QuaddqnError, match=r"c\.pt: checksum: .*corrupt"):
        load_checkpoint(path)


def test_a_checkpoint_written_before_the_checksum_still_loads(tmp_path):
    path = tmp_path / "old.pt"
    torch.save({"format_version": 1, "payload": {"model": {"w": torch.ones(2)}}}, path)
    assert torch.equal(load_checkpoint(path)["model"]["w"], torch.ones(2))


def test_a_refusal_is_one_line_on_stderr_with_exit_code_2(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps({"format_version": 1, "payload": {}}, protocol=2))
    flipped = save_checkpoint(tmp_path / "flip.pt", {"kind": "x", "w": torch.full((64,), 1.5)})
    raw = bytearray(flipped.read_bytes())
    raw[raw.find(np.float32(1.5).tobytes() * 4) + 2] ^= 0x01
    flipped.write_bytes(bytes(raw))
    for bad in (path, flipped):
        done = subprocess.run(
            [sys.executable, "-m", "quaddqn.cli", "eval", str(bad)],
            capture_output=True,
            text=True,
            check=False,
        )
        assert done.returncode == 2
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"quaddqn: error: {bad}"), done.stderr
