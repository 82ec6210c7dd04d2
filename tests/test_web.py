"""The 3D replay page (``quaddqn replay ... --out FILE.html``, ``quaddqn arena show ... --out
FILE.html``): what it embeds, its size, and, in headless Chromium, what it shows.

The browser tests skip, saying why, where no Chromium is installed (``make test`` installs
Debian's where it can)."""

from __future__ import annotations

import hashlib
import io
import math
import re
from pathlib import Path

import numpy as np
import pytest
from chromium import Chromium, find_chromium
from click.testing import CliRunner

from quaddqn import arena as arenas
from quaddqn.cli import main
from quaddqn.env import NavConfig, euler_angles
from quaddqn.recording import Recording
from quaddqn.sim.raycast import Camera, render_scene
from quaddqn.sim.scene import distance_to_obstacles
from quaddqn.viz import web, webdata

ASSETS = Path(web.__file__).parent / "assets"
MB = 1_000_000


# ---------------------------------------------------------------- recordings


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> Path:
    """A recorded episode of zone D (a moving pillar, checkpoints) by the reactive baseline."""
    from quaddqn.evaluate import run_episodes
    from quaddqn.policies import make_policy

    folder = tmp_path_factory.mktemp("flown")
    config = NavConfig(zone="D", max_steps=40)
    policy = make_policy("reactive", config, np.random.default_rng(0))
    run_episodes(config, policy, 1, num_envs=1, record_dir=folder)
    return folder / "episode_0000.npz"


def long_recording(steps: int = 500, noise: bool = False) -> Recording:
    """A ``steps``-step recording of zone D with the depth camera's true frames along a
    weaving path (or, with ``noise``, frames of random depths that no PNG compresses)."""
    zone = arenas.load("wobbles").zone("D")
    scene = zone.scene
    camera = Camera()
    rng = np.random.default_rng(3)
    rec = Recording(
        scene=scene,
        goal=zone.goals[0],
        checkpoints=zone.checkpoints,
        control_period_s=0.2,
        max_range_m=camera.max_range_m,
        zone="D",
        goal_radius_m=zone.goal_radius_m,
        action_set="yaw5",
    )
    lo, hi = scene.bounds
    for t in range(steps):
        f = t / (steps - 1)
        x = lo[0] + 1.0 + f * (hi[0] - lo[0] - 2.0)
        y = 0.5 * (lo[1] + hi[1]) + 5.0 * math.sin(6 * math.pi * f)
        yaw = 0.6 * math.cos(6 * math.pi * f)
        roll, pitch = 0.1 * math.sin(t / 7), 0.05 * math.cos(t / 5)
        quat = _quat_from_euler(roll, pitch, yaw)
        position = np.array([x, y, 1.5 + 0.2 * math.sin(t / 9)])
        if noise:
            depth = rng.uniform(0.0, camera.max_range_m, camera.image_shape)
        else:
            depth = render_scene(scene.at_time(t * 0.2), position, quat, camera)
        action = -1 if t == 0 else int(rng.integers(0, 5))
        rec.add(position, yaw, depth, action, 0.0 if t == 0 else float(rng.normal()), quat)
    return rec


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def _sheet(document: dict) -> np.ndarray:
    import base64

    from PIL import Image

    png = base64.b64decode(document["depth"]["png"])
    return np.asarray(Image.open(io.BytesIO(png)))


# ---------------------------------------------------------------- the page builder


def test_a_500_step_page_is_under_10_mb_and_embeds_the_recording(tmp_path):
    rec = long_recording(500)
    out = tmp_path / "long.html"
    size = web.write_replay_page(rec, out, None)
    assert size == out.stat().st_size
    print(f"500-step replay page: {size / MB:.2f} MB")
    assert size < 10 * MB
    document = web.page_document(out.read_text(encoding="utf-8"))
    steps = document["steps"]
    assert steps["count"] == 500
    np.testing.assert_allclose(steps["positions"], np.array(rec.positions), atol=6e-5)
    np.testing.assert_allclose(steps["quats"], np.array(rec.quats), atol=6e-6)
    roll, pitch, yaw = euler_angles(np.array(rec.quats))
    np.testing.assert_allclose(
        steps["rpy_deg"], np.degrees(np.stack([roll, pitch, yaw], axis=1)), atol=6e-3
    )
    assert steps["actions"] == rec.actions
    np.testing.assert_allclose(steps["rewards"], rec.rewards, atol=6e-6)
    np.testing.assert_allclose(steps["returns"], np.cumsum(rec.rewards), atol=1e-4)
    for t in (0, 137, 499):
        here = rec.scene.at_time(t * rec.control_period_s)
        expected = distance_to_obstacles(here, rec.positions[t])
        assert steps["clearance_m"][t] == pytest.approx(expected, abs=6e-5)
    assert document["action_labels"] == [
        "-40 deg/s",
        "-20 deg/s",
        "+0 deg/s",
        "+20 deg/s",
        "+40 deg/s",
    ]
    assert document["scene"]["movers"] == np.round(rec.scene.movers, 9).tolist()
    assert len(document["scene"]["boxes"]) == len(rec.scene.boxes)
    assert len(document["scene"]["cylinders"]) == len(rec.scene.cylinders)
    # Every depth frame, as the page decodes it, is the recording's quantised to 8 bits.
    d = document["depth"]
    sheet = _sheet(document)
    for t in range(500):
        frame = webdata.sheet_frame(sheet, t, d["columns"], d["height"], d["width"])
        assert np.array_equal(frame, webdata.quantise_depth(rec.depths[t], rec.max_range_m)), t
    quantised = webdata.quantise_depth(rec.depths[137], rec.max_range_m).astype(float)
    metres = quantised / 255.0 * rec.max_range_m
    assert np.abs(metres - np.asarray(rec.depths[137], dtype=float)).max() <= (
        rec.max_range_m / 255.0 / 2 + 0.02
    )


def test_even_incompressible_depth_frames_stay_under_10_mb(tmp_path):
    size = web.write_replay_page(long_recording(500, noise=True), tmp_path / "noise.html")
    print(f"500 steps of random depths: {size / MB:.2f} MB")
    assert size < 10 * MB


def test_the_page_fetches_nothing(flown, tmp_path):
    import json
    from html.parser import HTMLParser

    out = tmp_path / "d.html"
    web.write_replay_page(Recording.load(flown), out)
    text = out.read_text(encoding="utf-8")

    class Tags(HTMLParser):
        found: list = []

        def handle_starttag(self, tag, attrs):
            self.found.append((tag, dict(attrs)))

    tags = Tags()
    tags.feed(text)
    # No element loads anything: no src or href, no stylesheet, font, image or frame.
    assert not [t for t, attrs in tags.found if {"src", "href"} & set(attrs)]
    assert not {t for t, _ in tags.found} & {"link", "img", "iframe", "object", "embed"}
    scripts = [attrs.get("type") for t, attrs in tags.found if t == "script"]
    assert scripts == ["importmap", "application/json", "module"]
    style = text[text.index("<style>") : text.index("</style>")]
    assert "@import" not in style and "url(" not in style
    start = text.index('<script type="importmap">') + len('<script type="importmap">')
    mapped = json.loads(text[start : text.index("</script>", start)])["imports"]
    assert set(mapped) == {"three", "three/addons/controls/OrbitControls.js"}
    assert all(url.startswith("data:text/javascript;base64,") for url in mapped.values())
    # The viewer imports only what the map provides.
    viewer = web.asset("viewer.js")
    assert set(re.findall(r"from '([^']+)'", viewer)) == set(mapped)


def test_the_vendored_three_js_is_the_version_noted(tmp_path):
    note = (ASSETS / "three" / "VERSION.md").read_text()
    assert f"three@{web.THREE_VERSION}" in note
    for name in ("three.module.min.js", "OrbitControls.js"):
        digest = hashlib.sha256((ASSETS / "three" / name).read_bytes()).hexdigest()
        assert digest in note, name
    revision = web.THREE_VERSION.split(".")[1]
    assert web.asset("three/three.module.min.js").count(f'const t="{revision}"') == 1
    assert "MIT License" in (ASSETS / "three" / "LICENSE").read_text()


def test_text_in_the_document_cannot_break_out_of_its_script(tmp_path):
    document = {"kind": "arena", "name": "</script><script>alert(1)</script><!--", "zones": []}
    text = web.page(document, "t")
    assert "<script>alert" not in text
    assert web.page_document(text)["name"] == document["name"]


def test_an_old_recording_replays_level(flown, tmp_path):
    """A version 1 recording (no attitude) loads, and its page shows the drone level."""
    arrays = dict(np.load(flown))
    for key in ("quats", "goal_radius_m", "action_set", "hfov_deg"):
        del arrays[key]
    arrays["version"] = np.array(1)
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    rec = Recording.load(old)
    assert not rec.attitude_recorded and rec.action_set == "" and rec.goal_radius_m == 0.0
    yaws = np.array(rec.yaws)
    np.testing.assert_allclose(
        np.array(rec.quats), np.stack([np.cos(yaws / 2), 0 * yaws, 0 * yaws, np.sin(yaws / 2)], 1)
    )
    out = tmp_path / "old.html"
    web.write_replay_page(rec, out)
    document = web.page_document(out.read_text(encoding="utf-8"))
    assert document["attitude_recorded"] is False and document["action_labels"] is None


def test_recordings_keep_the_attitude(flown):
    rec = Recording.load(flown)
    quats = np.array(rec.quats)
    assert quats.shape == (len(rec), 4)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-9)
    _, _, yaw = euler_angles(quats)
    np.testing.assert_allclose(yaw, rec.yaws, atol=1e-12)
    assert np.abs(quats[:, 1:3]).max() > 0  # the drone banks and pitches: not a level stand-in
    assert rec.action_set == "yaw5" and rec.goal_radius_m > 0 and rec.hfov_deg == 90.0


def test_the_arena_document_has_every_zone_and_each_layout_once():
    blocks = arenas.load("blocks")
    document = webdata.arena_doc(blocks, list(blocks.zones))
    assert len(document["zones"]) == 2 and len(document["scenes"]) == 1  # goals, avoid: one layout
    goals = document["zones"][0]
    assert len(goals["goals"]) == 8 and len(goals["routes"]) == 8
    wobbles = arenas.load("wobbles")
    document = webdata.arena_doc(wobbles, list(wobbles.zones))
    assert [z["name"] for z in document["zones"]] == ["A", "B", "C", "D"]
    assert len(document["scenes"]) == 4
    d = document["zones"][3]
    assert d["routes"][0][0] == wobbles.zone("D").start.tolist()
    assert len(d["routes"][0]) == len(wobbles.zone("D").checkpoints) + 2
    assert d["moving"] == 1


# ---------------------------------------------------------------- the command line


def test_replay_and_arena_show_write_pages(flown, tmp_path):
    runner = CliRunner()
    out = tmp_path / "replay.html"
    result = runner.invoke(main, ["replay", str(flown), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output and "MB)" in result.output
    assert web.page_document(out.read_text(encoding="utf-8"))["kind"] == "episode"
    page = tmp_path / "arena.html"
    result = runner.invoke(main, ["arena", "show", "wobbles", "--zone", "D", "--out", str(page)])
    assert result.exit_code == 0, result.output
    document = web.page_document(page.read_text(encoding="utf-8"))
    assert [z["name"] for z in document["zones"]] == ["D"]


def test_replay_to_a_page_from_a_policy(tmp_path):
    out = tmp_path / "p.html"
    result = CliRunner().invoke(
        main, ["replay", "--policy", "straight", "--zone", "A", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    document = web.page_document(out.read_text(encoding="utf-8"))
    assert document["zone"] == "A" and document["steps"]["count"] >= 2


def test_bad_output_names_are_one_line_errors(flown, tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["replay", str(flown), "--out", str(tmp_path / "x.txt")])
    assert result.exit_code == 2
    assert "must end in .gif, .mp4 or .html" in result.output
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = runner.invoke(main, ["replay", str(flown), "--out", str(blocker / "x.html")])
    assert result.exit_code == 2 and "--out: cannot create the folder" in result.output
    assert len(result.output.strip().splitlines()) == 1


# ---------------------------------------------------------------- in the browser


@pytest.fixture(scope="module")
def browser():
    path, why = find_chromium()
    if path is None:
        pytest.skip(why)
    with Chromium(path, width=1280, height=800) as chromium:
        yield chromium


def blank(png: bytes) -> bool:
    """Whether a screenshot shows (almost) nothing: one colour, give or take."""
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
    colours = len(np.unique(pixels[:: max(1, len(pixels) // 50_000)], axis=0))
    return float(pixels.astype(float).std(axis=0).max()) < 4.0 or colours < 16


def _canvas_clip(browser: Chromium) -> dict:
    return browser.evaluate(
        "(() => { const r = document.getElementById('scene3d').getBoundingClientRect();"
        " return {x: r.x, y: r.y, width: r.width, height: r.height}; })()"
    )


def test_the_blank_check_sees_a_blank_screenshot(browser):
    browser.open("about:blank")
    assert blank(browser.screenshot())
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (64, 64), (233, 237, 242)).save(buffer, format="PNG")
    assert blank(buffer.getvalue())


def test_the_replay_page_plays_in_chromium(browser, flown, tmp_path):
    rec = Recording.load(flown)
    out = tmp_path / "replay.html"
    web.write_replay_page(rec, out)
    browser.send("Network.enable")
    browser.open(out.as_uri())
    state = browser.wait_for("window.quaddqn && window.quaddqn.ready && window.quaddqn")
    assert state["error"] is None and state["webgl"], state
    # The scene holds every obstacle of the recording, the movers and the checkpoints.
    counts = state["counts"]
    assert counts["boxes"] == len(rec.scene.boxes)
    assert counts["cylinders"] == len(rec.scene.cylinders)
    assert counts["obstacles"] == len(rec.scene.boxes) + len(rec.scene.cylinders)
    assert counts["movers"] == len(rec.scene.movers) == 1
    assert counts["checkpoints"] == len(rec.checkpoints)
    assert state["frame"] == 0 and state["steps"] == len(rec)
    # Seeking shows the drone where and as the recording has it, and moves the movers.
    k = len(rec) // 2
    browser.evaluate(f"window.quaddqn.seek({k})")
    pose = browser.evaluate("window.quaddqn.dronePose()")
    np.testing.assert_allclose(pose["position"], rec.positions[k], atol=1e-3)
    np.testing.assert_allclose(pose["quaternion"], rec.quats[k], atol=1e-5)
    movers = np.array(browser.evaluate("window.quaddqn.moverPositions()"))
    here = rec.scene.at_time(k * rec.control_period_s)
    kind, index = int(rec.scene.movers[0, 0]), int(rec.scene.movers[0, 1])
    row = (here.boxes if kind == 0 else here.cylinders)[index]
    expected = row[:3] if kind == 0 else [row[0], row[1], (row[3] + row[4]) / 2]
    np.testing.assert_allclose(movers[0], expected, atol=1e-4)
    # The depth panel shows the recording's frame, quantised.
    quantised = webdata.quantise_depth(rec.depths[k], rec.max_range_m)
    for r, c in ((0, 0), (41, 42), (quantised.shape[0] - 1, quantised.shape[1] - 1)):
        assert browser.evaluate(f"window.quaddqn.depthValue({k}, {r}, {c})") == quantised[r, c]
    # Playback advances the frame.
    browser.evaluate("window.quaddqn.seek(0); window.quaddqn.setSpeed(4); window.quaddqn.play()")
    frame = browser.wait_for("window.quaddqn.frame > 0 && window.quaddqn.frame", timeout_s=30)
    assert 0 < frame <= len(rec) - 1
    browser.wait_for("!window.quaddqn.playing", timeout_s=60)  # it stops at the end
    assert browser.evaluate("window.quaddqn.frame") == len(rec) - 1
    # The 3D view is drawn: not blank.
    browser.evaluate("window.quaddqn.setView('overview')")
    browser.wait_for("window.quaddqn.renders > 2")
    shot = browser.screenshot(_canvas_clip(browser))
    assert not blank(shot)
    (tmp_path / "replay.png").write_bytes(shot)
    assert browser.console_errors() == []
    fetched = [u for u in browser.requests() if not u.startswith(("data:", "blob:"))]
    assert fetched == [out.as_uri()], fetched


def test_the_arena_page_shows_every_zone_in_chromium(browser, tmp_path):
    out = tmp_path / "wobbles.html"
    result = CliRunner().invoke(main, ["arena", "show", "wobbles", "--out", str(out)])
    assert result.exit_code == 0, result.output
    browser.open(out.as_uri())
    state = browser.wait_for("window.quaddqn && window.quaddqn.ready && window.quaddqn")
    assert state["error"] is None and state["webgl"], state
    wobbles = arenas.load("wobbles")
    zones = list(wobbles.zones.values())
    assert state["counts"]["zones"] == len(zones)
    assert state["counts"]["obstacles"] == sum(
        len(z.scene.boxes) + len(z.scene.cylinders) for z in zones
    )
    assert state["counts"]["checkpoints"] == sum(len(z.checkpoints) for z in zones)
    assert not blank(browser.screenshot(_canvas_clip(browser)))
    # Playing moves the movers (arena pages have no steps: the clock runs).
    before = browser.evaluate("window.quaddqn.moverPositions()")
    browser.evaluate("window.quaddqn.play()")
    browser.wait_for("window.quaddqn.time_s > 0.5", timeout_s=30)
    browser.evaluate("window.quaddqn.pause()")
    assert browser.evaluate("window.quaddqn.moverPositions()") != before
    assert browser.console_errors() == []
