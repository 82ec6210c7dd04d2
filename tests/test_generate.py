"""Generated zones: feasible, bounded, reproducible layouts; strict keys; the CLI around them."""

import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from quaddqn import arena as arenas
from quaddqn import generate, geodesic
from quaddqn.cli import main
from quaddqn.errors import QuaddqnError
from quaddqn.sim.scene import distance_to_obstacles

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "wobbles-seed1.pt"

FIELDS = arenas.load("fields")
ZONES = list(FIELDS.zones)


def _corners(box: np.ndarray) -> np.ndarray:
    cx, cy, _cz, hx, hy, _hz, yaw = box
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return local @ np.array([[c, s], [-s, c]]) + [cx, cy]


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(ZONES), st.integers(0, 2**32 - 1))
def test_layouts_are_feasible_and_inside_their_zone(zone_name, seed):
    zone = FIELDS.zone(zone_name)
    episode = arenas.sample_episode(zone, np.random.default_rng(seed))
    scene = episode.scene
    lo, hi = zone.scene.bounds
    assert len(scene.boxes) <= zone.capacity()[0]
    assert len(scene.cylinders) <= zone.capacity()[1]
    for box in scene.boxes:
        corners = _corners(box)
        assert (corners >= lo[:2] - 1e-9).all() and (corners <= hi[:2] + 1e-9).all()
        assert lo[2] - 1e-9 <= box[2] - box[5] and box[2] + box[5] <= hi[2] + 1e-9
    for cx, cy, r, z0, z1 in scene.cylinders:
        assert lo[0] <= cx - r and cx + r <= hi[0] and lo[1] <= cy - r and cy + r <= hi[1]
        assert lo[2] <= z0 < z1 <= hi[2]
    for point in (episode.start, episode.goal):
        assert distance_to_obstacles(scene, point) >= zone.generate.keep_clear_m - 1e-9
    # an independent check of the route: the reference search on the clearance grid
    grid = geodesic.occupancy(
        scene, episode.start[2], generate.FEASIBILITY_RESOLUTION_M, zone.generate.clearance_m / 2
    )
    assert geodesic.reachable_reference(grid, [episode.start, episode.goal])


@pytest.mark.parametrize("zone_name", ZONES)
def test_the_same_seed_draws_the_same_layout(zone_name):
    zone = FIELDS.zone(zone_name)
    a = arenas.sample_episode(zone, np.random.default_rng(7))
    b = arenas.sample_episode(zone, np.random.default_rng(7))
    c = arenas.sample_episode(zone, np.random.default_rng(8))
    for key in ("boxes", "cylinders", "movers"):
        np.testing.assert_array_equal(getattr(a.scene, key), getattr(b.scene, key))
    np.testing.assert_array_equal(a.start, b.start)
    assert not all(
        getattr(a.scene, k).shape == getattr(c.scene, k).shape
        and np.array_equal(getattr(a.scene, k), getattr(c.scene, k))
        for k in ("boxes", "cylinders")
    )


def test_every_family_ships_and_some_obstacles_move():
    families = {FIELDS.zone(z).generate.family for z in ZONES}
    assert families == set(generate.FAMILIES)
    movers = [
        len(arenas.sample_episode(FIELDS.zone("mix"), np.random.default_rng(s)).scene.movers)
        for s in range(10)
    ]
    assert sum(movers) > 0


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(["slalom", "rooms"]), st.integers(0, 2**32 - 1))
def test_spaced_walls_keep_their_spacing_from_each_other_the_start_and_the_goal(family, seed):
    zone = FIELDS.zone(family)
    spacing = zone.generate.spacing_m
    assert spacing > 0
    episode = arenas.sample_episode(zone, np.random.default_rng(seed))
    # walls run across the zone (along y here); a wall's pieces share its x
    walls = np.unique(np.round(episode.scene.boxes[:, 0], 9))
    assert zone.generate.count[0] <= len(walls) <= zone.generate.count[1]
    assert (np.diff(walls) >= spacing - 1e-9).all()
    assert walls[0] - episode.start[0] >= spacing - 1e-9
    assert episode.goal[0] - walls[-1] >= spacing - 1e-9


def test_spaced_walls_are_as_many_as_fit():
    places = generate._spaced_places(np.random.default_rng(0), 9, 0.0, 20.0, 6.0)
    assert len(places) == 4 and np.all(np.diff(places) >= 6.0 - 1e-12)
    assert 0.0 <= places[0] and places[-1] <= 20.0


def _arena(generate_table: dict) -> dict:
    zone = {"start": [2.0, 5.0, 1.5], "goal": [28.0, 5.0, 1.5], "generate": generate_table}
    return {"bounds": {"min": [0.0, 0.0, 0.0], "max": [30.0, 10.0, 5.0]}, "zones": {"G": zone}}


@pytest.mark.parametrize(
    "table, key, words",
    [
        ({"family": "forest", "count": [1, 2]}, "zones.G.generate.family", "must be one of"),
        ({"family": "pillars"}, "zones.G.generate.count", "is required"),
        ({"family": "pillars", "count": [5, 2]}, "zones.G.generate.count", "low <= high"),
        ({"family": "pillars", "count": [1.5, 2]}, "zones.G.generate.count[0]", "whole number"),
        ({"family": "pillars", "count": [1, 2], "density": [1, 2]}, "zones.G.generate.density",
         "not both"),
        ({"family": "slalom", "count": [1, 2], "gap_m": [0.5, 1]}, "zones.G.generate.gap_m",
         "clearance_m"),
        ({"family": "mix", "count": [1, 2], "moving": 1.5}, "zones.G.generate.moving", "[0, 1]"),
        ({"family": "mix", "count": [1, 2], "height_m": 9.0}, "zones.G.generate.height_m", "<="),
        ({"family": "mix", "count": [1, 2], "colour": "red"}, "zones.G.generate.colour",
         "unknown key"),
        ({"family": "pillars", "count": [1, 2], "spacing_m": 5.0}, "zones.G.generate.spacing_m",
         "only slalom and rooms"),
        ({"family": "rooms", "count": [1, 2], "spacing_m": -1.0}, "zones.G.generate.spacing_m",
         ">= 0"),
        ({"family": "pillars", "count": [400, 400], "radius_m": [0.6, 0.6], "tries": 3},
         "zones.G.generate", "no feasible layout in 3 draws"),
    ],
)  # fmt: skip
def test_bad_generator_keys_name_the_file_and_key(table, key, words):
    with pytest.raises(QuaddqnError) as info:
        arenas.parse(_arena(table), source="gen.toml")
    message = str(info.value)
    assert message.startswith(f"gen.toml: {key}:"), message
    assert words in message


def test_a_bad_generator_in_a_file_is_one_line_and_exit_2(tmp_path):
    path = tmp_path / "gen.toml"
    path.write_text(tomli_w.dumps(_arena({"family": "rooms", "count": [0, 2]})))
    result = CliRunner().invoke(
        main, ["arena", "show", str(path), "--out", str(tmp_path / "m.png")]
    )
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        "quaddqn: error: gen.toml: zones.G.generate.count[0]: must be >= 1, got 0"
    ]


def test_generate_freezes_the_layout_the_seed_draws(tmp_path):
    out = tmp_path / "layout.toml"
    result = CliRunner().invoke(
        main, ["arena", "generate", "fields", "--zone", "rooms", "--seed", "11", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    frozen = arenas.load(out).zone("rooms")
    assert frozen.generate is None
    drawn = arenas.sample_episode(FIELDS.zone("rooms"), np.random.default_rng(11))
    again = arenas.sample_episode(frozen, np.random.default_rng(999))  # nothing left to draw
    np.testing.assert_allclose(again.scene.boxes, drawn.scene.boxes, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(again.start, drawn.start)
    np.testing.assert_array_equal(again.goal, drawn.goal)
    shown = CliRunner().invoke(
        main, ["arena", "show", "fields", "--zone", "rooms", "--seed", "11", "--out",
               str(tmp_path / "m.png")],
    )  # fmt: skip
    assert shown.exit_code == 0, shown.output
    assert (tmp_path / "m.png").stat().st_size > 1000


# --------------------------------------------------------------------------- in the env


def test_a_generated_zone_is_a_valid_env_with_reproducible_rollouts():
    from gymnasium.utils.env_checker import check_env

    from quaddqn.env import NavConfig, QuadNavEnv

    config = NavConfig(arena="fields", zone="streets")
    check_env(QuadNavEnv(config), skip_render_check=True)
    runs = []
    for _ in range(2):
        env = QuadNavEnv(config)
        obs, _ = env.reset(seed=5)
        trace = [obs["depth"].copy()]
        for t in range(25):
            obs, reward, terminated, truncated, info = env.step(t % 5)
            trace += [obs["depth"].copy(), np.array([reward])]
            if terminated or truncated:
                break
        runs.append(trace)
    assert len(runs[0]) == len(runs[1])
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("arena_name", "zone", "mode", "geodesic"),
    [
        ("fields", "mix", "auto", True),
        ("wobbles", "D", "auto", False),
        ("wobbles", "D", "geodesic", True),
        ("fields", "mix", "straight", False),
    ],
)
def test_route_distance_picks_geodesic_routes(arena_name, zone, mode, geodesic):
    from quaddqn.env import NavConfig, NavSimulator

    sim = NavSimulator(NavConfig(arena=arena_name, zone=zone, route_distance=mode), 1)
    sim.reset_drone(0)
    assert bool(sim.routes.geodesic[0]) == geodesic
    if geodesic:  # the start's to-go is the path's length: at least the straight line's
        straight = np.linalg.norm(sim.routes.waypoints[0, 0] - sim.state[0, :3])
        assert sim.routes.start_to_go[0] >= straight - 0.5


# --------------------------------------------------------------------------- augmentations


def test_a_mirrored_layout_keeps_every_distance():
    zone = arenas.load("wobbles").zone("D")
    episode = arenas.sample_episode(zone, np.random.default_rng(3))
    flipped = arenas.mirrored(episode, zone.scene.bounds)
    lo, hi = zone.scene.bounds
    mid2 = lo[1] + hi[1]  # zone D is longer east-west: y flips
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = rng.uniform(lo, hi)
        q = p.copy()
        q[1] = mid2 - p[1]
        assert np.isclose(
            distance_to_obstacles(flipped.scene, q), distance_to_obstacles(episode.scene, p),
            rtol=0, atol=1e-9,
        )  # fmt: skip
    assert np.isclose(flipped.start[1], mid2 - episode.start[1])
    assert np.isclose(flipped.start_yaw_rad, -episode.start_yaw_rad)
    np.testing.assert_allclose(flipped.checkpoints[:, 1], mid2 - episode.checkpoints[:, 1])
    again = arenas.mirrored(flipped, zone.scene.bounds)
    np.testing.assert_allclose(again.scene.boxes, episode.scene.boxes, rtol=0, atol=1e-12)


def test_a_reversed_route_runs_goal_to_start_and_back_again():
    zone = arenas.load("wobbles").zone("D")
    episode = arenas.sample_episode(zone, np.random.default_rng(4))
    back = arenas.reversed_route(episode)
    np.testing.assert_array_equal(back.start, episode.goal)
    np.testing.assert_array_equal(back.goal, episode.start)
    np.testing.assert_array_equal(back.checkpoints, episode.checkpoints[::-1])
    again = arenas.reversed_route(back)
    np.testing.assert_array_equal(again.start, episode.start)
    assert np.isclose(np.cos(again.start_yaw_rad - episode.start_yaw_rad), 1.0)


def test_mirror_and_reverse_draw_half_the_episodes_each(tmp_path):
    raw = tomllib.loads((arenas.builtin_dir() / "wobbles.toml").read_text())
    raw["zones"]["A"]["randomize"].update(mirror=True, reverse=True)
    zone = arenas.parse(raw, source="w.toml").zone("A")
    plain = arenas.load("wobbles").zone("A")
    flips = reverses = 0
    for seed in range(60):
        e = arenas.sample_episode(zone, np.random.default_rng(seed))
        p = arenas.sample_episode(plain, np.random.default_rng(seed))
        reverses += e.start[0] > 20.0  # zone A runs from x = 2 to x = 37
        flips += not np.isclose(e.scene.cylinders[0, 1], p.scene.cylinders[0, 1])
    assert 15 < flips < 45 and 15 < reverses < 45
    raw = tomllib.loads((arenas.builtin_dir() / "blocks.toml").read_text())
    raw["zones"]["goals"].setdefault("randomize", {})["reverse"] = True
    with pytest.raises(QuaddqnError, match="blocks.toml: zones.goals.randomize: reverse"):
        arenas.parse(raw, source="blocks.toml")


def test_a_midroute_start_flies_the_rest_of_the_route_from_a_checkpoint():
    zone = arenas.load("wobbles").zone("D")
    episode = arenas.sample_episode(zone, np.random.default_rng(5))
    for k in range(len(episode.checkpoints)):
        later = arenas.midroute_start(episode, k)
        np.testing.assert_array_equal(later.start, episode.checkpoints[k, :3])
        np.testing.assert_array_equal(later.checkpoints, episode.checkpoints[k + 1 :])
        np.testing.assert_array_equal(later.goal, episode.goal)
        ahead = episode.checkpoints[k + 1, :3] if k + 1 < len(episode.checkpoints) else episode.goal
        bearing = np.arctan2(*(ahead - later.start)[1::-1])
        first = np.arctan2(*(episode.checkpoints[0, :3] - episode.start)[1::-1])
        # the start's offset from its bearing is kept
        assert np.isclose(
            np.cos(later.start_yaw_rad - bearing - (episode.start_yaw_rad - first)), 1.0
        )
    raw = tomllib.loads((arenas.builtin_dir() / "wobbles.toml").read_text())
    raw["zones"]["D"]["randomize"]["midroute"] = True
    mid = arenas.parse(raw, source="w.toml").zone("D")
    plain = arenas.sample_episode(zone, np.random.default_rng(0)).checkpoints
    later = sum(
        len(arenas.sample_episode(mid, np.random.default_rng(seed)).checkpoints) < len(plain)
        for seed in range(60)
    )
    assert 15 < later < 45
    raw["zones"]["A"].setdefault("randomize", {})["midroute"] = True
    with pytest.raises(QuaddqnError, match="w.toml: zones.A.randomize: midroute"):
        arenas.parse(raw, source="w.toml")


def test_training_augmentations_switch_on_for_training_and_off_for_evaluation():
    from quaddqn.env import NavConfig, NavSimulator

    config = NavConfig(
        arena="fields", zone="wobbles:D,blocks:goals,pillars",
        augment_mirror=True, augment_reverse=True, augment_midroute=True,
    )  # fmt: skip
    d, goals, pillars = (z.randomize for z in NavSimulator(config, 1).zones)
    assert d.mirror and d.reverse and pillars.mirror and pillars.reverse
    assert goals.mirror and not goals.reverse  # eight goals: no single route to reverse
    assert d.midroute and not goals.midroute  # zone D has checkpoints, Blocks goals none
    plain = NavSimulator(config.for_evaluation(), 1).zones
    assert not any(z.randomize.mirror or z.randomize.reverse or z.randomize.midroute for z in plain)
    assert arenas.augmented(plain[0], False, False) is plain[0]


def test_a_checkpoint_flies_its_zones_without_the_training_augmentations(tmp_path):
    from quaddqn.agent import load_policy
    from quaddqn.checkpoint import load_checkpoint, save_checkpoint

    payload = load_checkpoint(SHIPPED)
    payload["config"]["env"].update(
        augment_mirror=True, augment_reverse=True, augment_midroute=True
    )
    save_checkpoint(tmp_path / "augmented.pt", payload)
    config, _ = load_policy(tmp_path / "augmented.pt", zone="D")
    assert not (config.augment_mirror or config.augment_reverse or config.augment_midroute)


# --------------------------------------------------------------------------- across arenas


def test_a_zone_spec_takes_zones_of_other_arenas():
    pairs = arenas.resolve_zones("fields", "pillars,mix,wobbles:D,blocks:goals,fields:rooms")
    assert [label for label, _ in pairs] == [
        "pillars", "mix", "wobbles:D", "blocks:goals", "rooms"
    ]  # fmt: skip
    assert [label for label, _ in arenas.resolve_zones("wobbles", "all")] == ["A", "B", "C", "D"]
    with pytest.raises(QuaddqnError, match="unknown zone 'Q'"):
        arenas.resolve_zones("fields", "mix,wobbles:Q")

    from quaddqn.env import NavConfig, NavVectorEnv

    env = NavVectorEnv(4, NavConfig(arena="fields", zone="streets,wobbles:D,blocks:goals"))
    env.reset(seed=0)
    seen = set()
    for t in range(30):
        _, _, _, _, info = env.step(np.full(4, t % 5))
        seen |= set(info["zone"])
    assert seen <= {"streets", "wobbles:D", "blocks:goals"} and len(seen) >= 2
