"""The docs that are generated from code must match it."""
from conftest import ROOT
from taichi_silo.docs import scene_keys_markdown


def test_scenes_md_lists_every_key_as_the_schema_does():
    assert scene_keys_markdown() in (ROOT / "docs" / "scenes.md").read_text()


def test_readme_opens_with_the_two_commands_ci_uses():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "python -m taichi_silo scene soybean_50mm" in readme
    assert "CI=1 python -m pytest -q" in readme and "python -m pytest -q" in ci
