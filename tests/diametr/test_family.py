"""A trained family loaded from disk and scored as one agent: its test-time rules, records and refusals."""

import pytest

from diametr.family import FamilyAgent, FamilyError, load_family, variant_tag
from leaderboard.protocol import score_family
from leaderboard.records import read_record
from shiftbench_app.cli import main


def test_loading_refusals_name_what_is_wrong(family_dir, tmp_path):
    with pytest.raises(FamilyError, match="is a family of PointNav-OOS-v0, not of WindNav-OOS-v1"):
        load_family(family_dir, "WindNav-OOS")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "family.json").write_text((family_dir / "family.json").read_text())
    with pytest.raises(FamilyError, match="is incomplete: member epsilon = 0 has no actor.json"):
        load_family(broken)
    with pytest.raises(FamilyError, match="selector must be one of"):
        FamilyAgent(load_family(family_dir), "greedy")
    with pytest.raises(FamilyError, match="chooses its member at test time: adapt first"):
        FamilyAgent(load_family(family_dir), "adapt").reset(3)


def test_test_time_rules_write_records_with_the_selection(family_dir, tmp_path, capsys):
    results = tmp_path / "results"
    (path,) = score_family(family_dir, results, splits=["test-3"], adapt_iterations=2, adapt_meta_episodes=4)
    record = read_record(path)
    assert record["method"] == "diametr-adapt" and len(record["scores"]) == 100
    selection = record["selection"]
    assert selection["epsilons"] == [0.0, 0.4] and len(selection["arms"]) == 8 and selection["chosen"] in (0, 1)
    assert len(record["adaptation"]["curve"]) == 2
    assert (
        main(["adapt", str(family_dir), "--split", "test-3", "--selector", "conservative", "--results", str(results)])
        == 0
    )
    conservative = read_record(results / "PointNav-OOS-v0__test-3__diametr-conservative__seed0.json")
    assert conservative["selection"] is None and conservative["adaptation"] is None
    assert main(["adapt", str(family_dir), "--split", "test-3", "--results", str(results)]) == 2
    assert "already exist" in capsys.readouterr().err  # never overwritten
    assert main(["adapt", str(tmp_path), "--split", "test-3"]) == 2
    assert "holds no family" in capsys.readouterr().err


def test_a_variants_tag_names_its_family_directories():
    assert variant_tag("structured", False) == "" and variant_tag(None, False) == ""
    assert variant_tag("vanilla", False) == "-vanilla" and variant_tag("structured", True) == "-rs"
    assert variant_tag("vanilla", True) == "-vanilla-rs"
