"""The results tables of README.md (the headline view) and docs/results.md (in full) come from the
evaluation JSON files, by command."""

from pathlib import Path

from model.evaluate import main as evaluate
from model.results import BEGIN, END, HEADLINE_BEGIN, main, render

ROOT = Path(__file__).resolve().parents[2]


def test_tables_are_generated_and_checked(small_world, checkpoints, tmp_path, capsys):
    art = tmp_path / "artifacts" / "tiny"
    art.mkdir(parents=True)
    base = ["--checkpoint", str(checkpoints["tiny"]), "--data", str(small_world)]
    assert evaluate([*base, "--ad-mlp", str(checkpoints["ad_mlp"]), "--json", str(art / "eval.json")]) == 0
    assert evaluate([*base, "--blank-cameras", "--json", str(art / "eval_blank.json")]) == 0
    block = render(tmp_path / "artifacts")
    for row in ("| constant velocity |", "| AD-MLP |", "| tiny |", "| tiny (blank cameras) |"):
        assert block.count(row) == 3, row  # once per protocol, once in the tagged-splits table
    assert "turning" in block
    headline = render(tmp_path / "artifacts", headline=True)
    assert "standard protocol" in headline and "vad protocol" not in headline and "turning" in headline
    for row in ("| constant velocity |", "| AD-MLP |", "| tiny |", "| tiny (blank cameras) |"):
        assert headline.count(row) == 2, row  # the standardized protocol and the tagged-splits table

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


def test_readme_tables_match_the_shipped_evaluations(capsys):
    art = ["--artifacts", str(ROOT / "artifacts")]
    assert main([*art, "--headline", "--check", str(ROOT / "README.md")]) == 0
    assert main([*art, "--check", str(ROOT / "docs" / "results.md")]) == 0
    capsys.readouterr()
