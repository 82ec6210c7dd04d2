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
        "quaddqn: error: nowhere: no such arena file or built-in arena (built-in: blocks, wobbles)"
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
