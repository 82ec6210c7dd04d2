"""The experiment configs (``experiments/configs``) are valid ``--config`` layers, alone and as
the ablation scripts layer them over the protocol's phases; the sweep files
(``experiments/*.toml``) load, every trial's config checked."""

from __future__ import annotations

from pathlib import Path

import pytest

from quaddqn.runconfig import TrainConfig, load_config_file

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
CONFIGS = EXPERIMENTS / "configs"
PHASES = ["wobbles_AB", "wobbles_D", "wobbles_all"]
ABLATIONS = sorted(p.stem for p in CONFIGS.glob("ablate_*.toml"))


def layered(*names: str) -> TrainConfig:
    layers = [(f"{name}.toml", load_config_file(CONFIGS / f"{name}.toml")) for name in names]
    return TrainConfig.layered(layers, source=" + ".join(names))


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.toml")))
def test_every_config_is_a_valid_layer(name):
    layered(name)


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
