"""The CLI contract: subcommand names, arena commands, one-line errors."""

from __future__ import annotations

from click.testing import CliRunner

from quaddqn.cli import main

CONTRACT = ["arena", "bench", "eval", "plot", "replay", "train"]


def test_help_lists_the_contract_subcommands():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    for name in CONTRACT:
        assert f"  {name}" in result.output


def test_arena_subcommands():
    result = CliRunner().invoke(main, ["arena", "--help"])
    for name in ["list", "show", "export", "depth"]:
        assert f"  {name}" in result.output


def test_arena_list_names_builtin_arenas_and_zones():
    result = CliRunner().invoke(main, ["arena", "list"])
    assert result.exit_code == 0
    assert result.output.startswith("blocks: ")
    assert "  D (default): " in result.output


def test_unknown_arena_is_one_line_exit_2(tmp_path):
    result = CliRunner().invoke(
        main, ["arena", "show", "nowhere", "--out", str(tmp_path / "m.png")]
    )
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "quaddqn: error: nowhere: no such arena file or built-in arena "
        "(built-in: blocks, fields, wobbles)"
    ]


def test_unknown_zone_is_one_line_exit_2(tmp_path):
    result = CliRunner().invoke(
        main, ["arena", "show", "wobbles", "--zone", "Q", "--out", str(tmp_path / "m.png")]
    )
    assert result.exit_code == 2
    assert "wobbles.toml: zones: unknown zone 'Q'" in result.output


def test_show_writes_a_png(tmp_path):
    out = tmp_path / "maps" / "d.png"
    result = CliRunner().invoke(
        main, ["arena", "show", "wobbles", "--zone", "D", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_config_files_layer_in_order_and_errors_name_the_file(tmp_path):
    import tomllib

    base = tmp_path / "base.toml"
    base.write_text("[env]\nmax_steps = 30\n[dqn]\nhidden = 32\nlearning_starts = 1000\n")
    over = tmp_path / "over.toml"
    over.write_text("[dqn]\nhidden = 16\nprecision = 'fp32'\n[run]\nnum_envs = 1\n")
    run = tmp_path / "run"
    args = ["train", "--arena", "wobbles", "--zone", "A", "--steps", "3", "--quiet"]
    result = CliRunner().invoke(
        main, [*args, "--config", str(base), "--config", str(over), "--run-dir", str(run)]
    )
    assert result.exit_code == 0, result.output
    recorded = tomllib.loads((run / "config.toml").read_text())
    assert recorded["dqn"]["hidden"] == 16  # the later file wins
    assert recorded["dqn"]["learning_starts"] == 1000  # keys it does not set stay
    assert recorded["env"]["max_steps"] == 30 and recorded["run"]["num_envs"] == 1

    bad = tmp_path / "bad.toml"
    bad.write_text("[dqn]\nhiden = 8\n")
    result = CliRunner().invoke(
        main, [*args, "--config", str(base), "--config", str(bad), "--run-dir", str(run / "x")]
    )
    assert result.exit_code == 2
    assert "bad.toml" in result.output and "hiden" in result.output
    assert "base.toml" not in result.output


def test_epsilon_greedy_replaces_a_share_of_actions():
    import numpy as np

    from quaddqn.cli import epsilon_greedy

    obs = {"depth": np.zeros((1000, 1, 4, 4), dtype=np.uint8)}
    greedy = epsilon_greedy(lambda o: np.full(len(o["depth"]), 2), 5, 0.0, seed=0)
    assert (greedy(obs) == 2).all()
    noisy = epsilon_greedy(lambda o: np.full(len(o["depth"]), 2), 5, 0.5, seed=0)
    actions = np.concatenate([noisy(obs) for _ in range(20)])
    # action 2 stays with probability 0.5 + 0.5 / 5 = 0.6; every other with 0.1
    shares = np.bincount(actions, minlength=5) / len(actions)
    assert np.allclose(shares, [0.1, 0.1, 0.6, 0.1, 0.1], atol=0.01)
    first, second = (
        epsilon_greedy(lambda o: np.full(len(o["depth"]), 2), 5, 0.5, seed=3) for _ in range(2)
    )
    assert np.array_equal(first(obs), second(obs))  # the same seed, the same draws


def test_eval_epsilon_is_reproducible_and_checked(tmp_path):
    import json

    args = ["eval", "--policy", "straight", "--zone", "A", "--episodes", "3", "--num-envs", "3"]
    outs = []
    for name in ("a", "b"):
        path = tmp_path / f"{name}.json"
        result = CliRunner().invoke(main, [*args, "--epsilon", "0.5", "--json", str(path)])
        assert result.exit_code == 0, result.output
        outs.append(json.loads(path.read_text()))
    assert outs[0] == outs[1] and outs[0]["epsilon"] == 0.5
    result = CliRunner().invoke(main, [*args, "--epsilon", "1.5"])
    assert result.exit_code == 2 and "--epsilon" in result.output


def test_eval_per_zone_flies_each_zone_as_it_flies_alone(tmp_path):
    import json

    args = ["eval", "--policy", "straight", "--episodes", "2", "--num-envs", "2"]
    both = tmp_path / "both.json"
    result = CliRunner().invoke(main, [*args, "--zone", "A,B,B", "--per-zone", "--json", str(both)])
    assert result.exit_code == 0, result.output
    document = json.loads(both.read_text())
    # B named twice is flown once
    assert [r["zone"] for r in document["rows"]] == ["A", "A", "B", "B"]
    assert set(document["by_zone"]) == {"A", "B"} and document["episodes"] == 4
    for zone in ("A", "B"):
        alone = tmp_path / f"{zone}.json"
        result = CliRunner().invoke(main, [*args, "--zone", zone, "--json", str(alone)])
        assert result.exit_code == 0, result.output
        alone_document = json.loads(alone.read_text())
        rows = alone_document["rows"]
        assert [r for r in document["rows"] if r["zone"] == zone] == rows
        assert document["by_zone"][zone]["success_rate"] == alone_document["success_rate"]


def test_eval_threads_sets_the_cores_and_leaves_the_episodes_as_they_were(tmp_path):
    import json

    import numba
    import torch

    args = ["eval", "--policy", "reactive", "--zone", "A", "--episodes", "2", "--num-envs", "2"]
    before = torch.get_num_threads(), numba.get_num_threads()
    try:
        plain, one = tmp_path / "plain.json", tmp_path / "one.json"
        result = CliRunner().invoke(main, [*args, "--json", str(plain)])
        assert result.exit_code == 0, result.output
        result = CliRunner().invoke(main, [*args, "--threads", "1", "--json", str(one)])
        assert result.exit_code == 0, result.output
        assert torch.get_num_threads() == 1 and numba.get_num_threads() == 1
        assert json.loads(one.read_text())["rows"] == json.loads(plain.read_text())["rows"]
        result = CliRunner().invoke(main, [*args, "--threads", "0"])
        assert result.exit_code == 2 and "--threads" in result.output
    finally:
        torch.set_num_threads(before[0])
        numba.set_num_threads(before[1])
