"""Zone densities (``quaddqn arena stats``) against areas by hand and a Monte Carlo count."""

import copy
import math

import numpy as np
from click.testing import CliRunner
from test_arena import MINIMAL

from quaddqn import arena as arenas
from quaddqn import density
from quaddqn.cli import main
from quaddqn.sim.scene import Scene, distance_to_obstacles

#: test_arena's minimal file, with a swaying pillar and one that stays under the altitude.
TINY = copy.deepcopy(MINIMAL)
TINY["zones"]["A"]["cylinders"] += [
    {
        "center": [14.0, 7.0],
        "radius": 0.4,
        "top": 3.0,
        "motion": {"axis": [3.0, 4.0, 0.0], "amplitude": 1.5, "period": 6.0},
    },
    {"center": [14.0, 2.0], "radius": 0.4, "top": 1.0},
]


def test_a_fixed_zone_reads_its_areas_counts_and_mover_speed():
    zone = arenas.parse(copy.deepcopy(TINY), source="tiny.toml").zone("A")
    d = density.zone_density(zone, layouts=3)
    assert d.ground_m2 == 200.0
    np.testing.assert_array_equal(d.obstacles, [4, 4, 4])
    np.testing.assert_array_equal(d.moving, [1, 1, 1])
    np.testing.assert_allclose(d.per_100m2, 2.0)
    # the turned 1 x 2 m box and two discs; the low cylinder stays under the altitude
    area = 2.0 + math.pi * 0.5**2 + math.pi * 0.4**2
    np.testing.assert_allclose(d.blocked, area / 200.0, atol=4e-4)
    np.testing.assert_allclose(d.fastest_mps, 2.0 * math.pi * 1.5 / 6.0)


def test_blocked_share_matches_a_monte_carlo_count_on_generated_layouts():
    zone = arenas.load("fields").zone("mix-dense")
    rng = np.random.default_rng(5)
    for seed in (0, 1):
        episode = arenas.sample_episode(zone, arenas.layout_seed_rng(seed))
        still = Scene(episode.scene.bounds, episode.scene.boxes, episode.scene.cylinders)
        lo, hi = zone.scene.bounds
        n = 6000
        points = np.column_stack(
            [rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n), np.full(n, 1.5)]
        )
        inside = np.mean([distance_to_obstacles(still, p) <= 0.0 for p in points])
        share = density.blocked_share(episode.scene, zone.scene.bounds, 1.5)
        assert abs(share - inside) < 4 * math.sqrt(share * (1 - share) / n) + 1e-3


def test_generated_counts_stay_in_their_range_and_movers_under_the_default_speed():
    zone = arenas.load("fields").zone("pillars")
    d = density.zone_density(zone, layouts=20, seed=3)
    low, high = zone.generate.count
    assert low <= d.obstacles.min() and d.obstacles.max() <= high
    amplitude, period = zone.generate.amplitude_m[1], zone.generate.period_s[0]
    assert d.fastest_mps.max() <= 2 * math.pi * amplitude / period + 1e-9


def test_arena_stats_prints_a_row_a_zone_and_refuses_an_unknown_zone():
    result = CliRunner().invoke(
        main, ["arena", "stats", "wobbles", "--zone", "D", "--layouts", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "| D | 1056 | 15.0 | 1.42 | 1.9" in result.output and "| 1.0 | 1.26 |" in result.output
    bad = CliRunner().invoke(main, ["arena", "stats", "wobbles", "--zone", "Q"])
    assert bad.exit_code == 2
    assert "Q" in bad.output and "Traceback" not in bad.output
