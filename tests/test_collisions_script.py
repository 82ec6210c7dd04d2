"""experiments/collisions.py: the goal's compass sector it groups Blocks goals' episodes by."""

import importlib.util
import math
from pathlib import Path
from types import SimpleNamespace

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "collisions.py"
spec = importlib.util.spec_from_file_location("collisions_script", SCRIPT)
collisions = importlib.util.module_from_spec(spec)
spec.loader.exec_module(collisions)


@pytest.mark.parametrize("sector", range(0, 360, 45))
def test_goal_sector_of_the_eight_blocks_goals(sector):
    # Blocks goals: a 20 m ring around the start, goals jittered by up to a few metres
    start = (30.0, 30.0, 1.5)
    for jitter in (-15.0, 0.0, 15.0):  # degrees off the ring's point, inside its sector
        a = math.radians(sector + jitter)
        goal = (30.0 + 20.0 * math.cos(a), 30.0 + 20.0 * math.sin(a), 1.5)
        recording = SimpleNamespace(goal=goal, positions=[start, (31.0, 30.0, 1.5)])
        assert collisions.goal_sector(recording) == sector


def test_no_sector_without_a_goal():
    # an avoid-only episode (Blocks avoid): no goal, so no direction to group it by
    start = [(30.0, 30.0, 1.5)]
    assert collisions.goal_sector(SimpleNamespace(goal=None, positions=start)) is None
