"""experiments/candidates.py: the table that sets what each kept candidate flies beside what
its run's confirmation saw of it."""

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "candidates.py"
spec = importlib.util.spec_from_file_location("candidates_script", SCRIPT)
candidates = importlib.util.module_from_spec(spec)
spec.loader.exec_module(candidates)

CONFIRMATION = (
    "episode,global_step,validation_score,confirmation_score,score,success_rate,"
    "collision_rate,chosen,success_D,success_fields:slalom\n"
    "100,5000,0.5,0.5,0.5,0.9,0.1,0,0.95,0.5\n"
    "200,10000,0.8,0.8,0.8,0.97,0.03,1,0.99,0.8\n"
)


def _summary(d: float, slalom: float) -> dict:
    by_zone = {
        "D": {"success_rate": d, "collision_rate": 1.0 - d},
        "fields:slalom": {"success_rate": slalom, "collision_rate": 0.0},
    }
    return {"by_zone": by_zone}


def test_the_table_joins_each_candidate_with_its_confirmation(tmp_path):
    (tmp_path / "candidates").mkdir()
    for episode in (100, 200):
        (tmp_path / "candidates" / f"episode-{episode:06d}.pt").write_bytes(b"")
    (tmp_path / "confirmation.csv").write_text(CONFIRMATION)
    flown = {"episode-000100": _summary(0.9, 0.6), "episode-000200": _summary(1.0, 0.7)}
    outs = []

    def fly(candidate, out):
        outs.append(out)
        out.write_text(json.dumps(flown[candidate.stem]))
        return flown[candidate.stem]

    text = candidates.table(tmp_path, ["D", "fields:slalom"], 3, fly)
    rows = [
        [c.strip() for c in line.strip("|").split("|")] for line in text.strip().splitlines()[2:]
    ]
    # pooled weakest / mean: the zones' columns only, not the overall success_rate
    assert [r[:4] for r in rows] == [
        ["100", "0", "50.0", "72.5"],
        ["200", "1", "80.0", "89.5"],
    ]
    # evaluation: success (collisions) a zone, then the candidate's mean and weakest zone
    assert rows[0][4:] == ["90.0 (10.0)", "60.0 (0.0)", "75.0", "60.0"]
    assert rows[1][4:] == ["100.0 (0.0)", "70.0 (0.0)", "85.0", "70.0"]
    assert [o.name for o in outs] == ["episode-000100_seed3.json", "episode-000200_seed3.json"]


def test_a_row_without_confirmation_leaves_the_pooled_cells_empty():
    assert candidates.pooled_zones({"success_rate": "0.9", "success_D": "nan"}) == []
