"""The experiment configs (``experiments/configs``) are valid ``--config`` layers, alone and as
the ablation scripts layer them over the protocol's phases; the sweep files
(``experiments/*.toml``) load, every trial's config checked."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from quaddqn.arena import builtin_dir
from quaddqn.curriculum import builtin, parse, plan
from quaddqn.runconfig import TrainConfig, load_config_file

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
CONFIGS = EXPERIMENTS / "configs"
PHASES = ["wobbles_AB", "wobbles_D", "wobbles_all"]
ABLATIONS = sorted(p.stem for p in CONFIGS.glob("ablate_*.toml"))


def layered(*names: str) -> TrainConfig:
    """The configs layered as ``--config`` layers them (a ``[curriculum]`` table apart)."""
    layers = []
    for name in names:
        data = load_config_file(CONFIGS / f"{name}.toml")
        if "curriculum" in data:
            parse(data.pop("curriculum"), f"{name}.toml")
        layers.append((f"{name}.toml", data))
    return TrainConfig.layered(layers, source=" + ".join(names))


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.toml")))
def test_every_config_is_a_valid_layer(name):
    layered(name)


def _curriculum_file(name: str):
    return parse(load_config_file(CONFIGS / f"{name}.toml")["curriculum"], f"{name}.toml")


def test_the_yaw5_curriculum_is_the_built_in_one_but_its_mixed_phase():
    general = builtin(builtin_dir() / "wobbles.toml", "general")
    yaw5 = _curriculum_file("general_yaw5")
    mixed, before = general.phases[-1], yaw5.phases[-1]
    assert replace(yaw5, description="", phases=yaw5.phases[:-1]) == replace(
        general, description="", phases=general.phases[:-1]
    )
    assert before.zone == mixed.zone.replace(",fields:rooms,", ",")
    assert mixed.env == {**before.env, "action_set": "yaw5_slow"}
    assert mixed.dqn == {**before.dqn, "lr_end": 0.00001, "lr_decay_steps": 60_000}
    assert replace(before, zone=mixed.zone, env=mixed.env, dqn=mixed.dqn) == mixed


def test_the_blocks_once_curriculum_is_the_yaw5_one_but_its_zone_list():
    yaw5 = _curriculum_file("general_yaw5")
    once = _curriculum_file("general_blocks1")
    mixed = yaw5.phases[-1]
    assert mixed.zone.endswith(",blocks:goals,blocks:goals")
    assert once.phases[-1].zone == mixed.zone.removesuffix(",blocks:goals")
    assert replace(once, description="", phases=once.phases[:-1]) == replace(
        yaw5, description="", phases=yaw5.phases[:-1]
    )
    assert replace(once.phases[-1], zone=mixed.zone) == mixed


@pytest.mark.parametrize(
    ("config", "curriculum"),
    [("general_mixed", None), ("general_mixed_yaw5", "general_yaw5")],
)
def test_the_mixed_phase_configs_are_their_curriculum_s_last_phase(config, curriculum):
    """configs/general_mixed.toml, beside experiments/starts/, is the mixed phase as the
    built-in general curriculum plans it for a one-thread trial; general_mixed_yaw5.toml the
    same of general_yaw5.toml's."""
    if curriculum is None:
        general = builtin(builtin_dir() / "wobbles.toml", "general")
    else:
        general = _curriculum_file(curriculum)
    planned = TrainConfig.layered(
        [("planned", plan(general, [], {"run": {"threads": 1}})[-1].config)]
    )
    assert layered(config).to_dict() == planned.to_dict()
    starts = sorted(p.name for p in (EXPERIMENTS / "starts").glob("*.pt"))
    assert starts == [f"general-walls-seed{s}.pt" for s in range(3)]


@pytest.mark.parametrize("name", sorted(p.stem for p in EXPERIMENTS.glob("*.toml")))
def test_every_sweep_file_loads(name):
    from quaddqn import sweepfile
    from quaddqn.files import zone_tag

    sweep = sweepfile.load(EXPERIMENTS / f"{name}.toml")
    assert sweep.trials and len({t["name"] for t in sweep.trials}) == len(sweep.trials)
    for trial in sweep.trials:  # names fit any file system: no ":" of arena-prefixed zones
        assert all(c.isalnum() or c in "-_" for c in trial["name"]), trial["name"]
        for zone in trial["eval"]["zones"]:
            assert ":" not in zone_tag(zone)


@pytest.mark.parametrize("phase", PHASES)
@pytest.mark.parametrize("ablation", ABLATIONS)
def test_an_ablation_changes_what_it_names_and_nothing_else(phase, ablation):
    base, varied = layered(phase), layered(phase, ablation)
    before, after = base.to_dict(), varied.to_dict()
    changed = {
        (table, key)
        for table in ("env", "dqn", "run")
        for key, value in before[table].items()
        if after[table][key] != value
    }
    named = {
        (table, key)
        for table, keys in load_config_file(CONFIGS / f"{ablation}.toml").items()
        for key in keys
    }
    assert changed and changed <= named
