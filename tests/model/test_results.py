"""The results tables of README.md (the headline view) and docs/results.md (in full) come from the
evaluation JSON files, by command."""

import json
from pathlib import Path

from model.evaluate import main as evaluate
from model.report_tables import perception_table
from model.results import BEGIN, END, HEADLINE_BEGIN, main, render

ROOT = Path(__file__).resolve().parents[2]


def test_tables_are_generated_and_checked(small_world, checkpoints, tmp_path, capsys):
    art = tmp_path / "artifacts" / "tiny"
    art.mkdir(parents=True)
    base = ["--checkpoint", str(checkpoints["tiny"]), "--data", str(small_world)]
    assert evaluate([*base, "--ad-mlp", str(checkpoints["ad_mlp"]), "--json", str(art / "eval.json")]) == 0
    assert evaluate([*base, "--blank-cameras", "--json", str(art / "eval_blank.json")]) == 0
    block = render(tmp_path / "artifacts")
    n = len(json.loads((art / "eval.json").read_text())["results"])  # subsets
    for row in ("| constant velocity |", "| AD-MLP |", "| tiny |", "| tiny (blank cameras) |"):
        # the headline table, both protocols on every subset, the tagged splits, the reaction split,
        # and for the planner's own report (not its blank-camera run) the perception heads' table
        assert block.count(row) == 1 + 2 * n + 2 + (row == "| tiny |"), row
    assert "Perception heads on val" in block and "| Model | agents P / R | car P / R |" in block
    assert "turning" in block and "Reaction split on every" in block
    assert "vad protocol, VAD collision" in block and "standard protocol, exact collision" in block
    assert block.index("Headline: val less zero-shot") < block.index("val (")
    headline = render(tmp_path / "artifacts", headline=True)
    assert "standard protocol" in headline and "vad protocol" not in headline and "turning" in headline
    for row in ("| constant velocity |", "| AD-MLP |", "| tiny |", "| tiny (blank cameras) |"):
        assert headline.count(row) == 3, row  # the headline, the standardized protocol, the tagged splits
    assert "- tiny vs constant velocity:" in headline
    assert "- tiny (blank cameras) vs constant velocity:" in headline
    assert "Scenario mix of val less zero-shot: " in headline and "| tiny | n/a" not in headline

    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{BEGIN}\nold\n{END}\n\nafter\n")
    args = ["--artifacts", str(tmp_path / "artifacts")]
    assert main([*args, "--check", str(readme)]) == 1
    assert main([*args, "--write", str(readme)]) == 0
    assert main([*args, "--check", str(readme)]) == 0
    text = readme.read_text()
    assert "old" not in text and text.endswith("after\n") and "| tiny |" in text
    assert "vad protocol" in text
    assert main([*args, "--headline", "--check", str(readme)]) == 2  # the headline view has its own marker
    readme.write_text(f"# x\n\n{HEADLINE_BEGIN}\nold\n{END}\n")
    assert main([*args, "--headline", "--check", str(readme)]) == 1
    assert main([*args, "--headline", "--write", str(readme)]) == 0
    assert main([*args, "--headline", "--check", str(readme)]) == 0
    assert "vad protocol" not in readme.read_text() and "| tiny |" in readme.read_text()
    assert main(["--artifacts", str(tmp_path / "none")]) == 2
    readme.write_text("no markers")
    assert main([*args, "--check", str(readme)]) == 2
    capsys.readouterr()


def _strip(obj):
    """A report as written before the per-frame values, intervals, reaction split, scenario mix,
    VAD's collision and per-class perception existed."""
    new = {"per_frame", "intervals", "reaction", "scenarios", "collision", "per_class"}
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in new}
    return obj


def test_old_reports_render_with_n_a(small_world, checkpoints, tmp_path, capsys):
    art = tmp_path / "artifacts" / "tiny"
    art.mkdir(parents=True)
    base = ["--checkpoint", str(checkpoints["tiny"]), "--data", str(small_world)]
    assert evaluate([*base, "--json", str(art / "eval.json")]) == 0
    new = json.loads((art / "eval.json").read_text())
    (art / "eval.json").write_text(json.dumps(_strip(new)))
    for headline in (True, False):
        text = render(tmp_path / "artifacts", headline=headline)
        assert "| tiny | n/a | n/a |" in text  # the headline table: no intervals in an old report
        assert "n/a (the reports hold no per-frame values)" in text
        assert "Scenario mix of val less zero-shot: n/a" in text
    full = render(tmp_path / "artifacts")
    # its VAD-protocol rows were measured with the exact collision: not shown as VAD's
    vad = full[full.index("val (") :].split("vad protocol, VAD collision:")[1].split("\n\n")[1]
    assert "| tiny |" in vad and vad.split("| tiny |")[1].split("\n")[0].count("n/a") == 4
    # a new report beside an old one: the new one's figures, n/a for the old one's
    (tmp_path / "artifacts" / "tiny_new").mkdir()
    (tmp_path / "artifacts" / "tiny_new" / "eval.json").write_text(
        json.dumps(new).replace('"tiny"', '"tiny2"')
    )
    text = render(tmp_path / "artifacts", headline=True)
    assert "| tiny | n/a" in text and "| tiny2 | n/a" not in text and "- tiny2 vs constant velocity:" in text
    capsys.readouterr()


def test_readme_tables_match_the_shipped_evaluations(capsys):
    art = ["--artifacts", str(ROOT / "artifacts")]
    assert main([*art, "--headline", "--check", str(ROOT / "README.md")]) == 0
    assert main([*art, "--check", str(ROOT / "docs" / "results.md")]) == 0
    capsys.readouterr()


def test_perception_table_says_n_a_where_a_head_predicted_nothing():
    seen = {"a": {"agent_precision": 0.5, "agent_recall": 0.25, "map_chamfer_m": 1.234, "map_recall": 0.5,
                  "per_class": {"car": {"precision": 0.5, "recall": 0.25},
                                "cyclist": {"precision": None, "recall": 0.0}}},
            "old": {"agent_precision": None, "agent_recall": 0.0, "map_chamfer_m": None,
                    "map_recall": None}}  # fmt: skip
    lines = perception_table(seen).splitlines()
    assert lines[0] == "| Model | agents P / R | car P / R | cyclist P / R | map Chamfer (m) | map recall |"
    assert lines[2] == "| a | 0.50 / 0.25 | 0.50 / 0.25 | n/a / 0.00 | 1.23 | 0.50 |"
    assert lines[3] == "| old | n/a / 0.00 | n/a | n/a | n/a | n/a |"
