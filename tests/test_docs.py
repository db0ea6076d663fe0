"""The front door and the docs site: a one-page README, every page in the site's nav, the generated blocks."""
import importlib.util
import re
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def script(name, monkeypatch):
    """Import ``scripts/<name>.py`` (the scripts import their neighbour generated_block)."""
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def block(text, start, end):
    found = re.search(re.escape(start) + r"\n(.*)\n" + re.escape(end), text, flags=re.S)
    assert found is not None, f"markers {start} ... {end} not found"
    return found[1]


def test_the_readme_is_one_page_that_opens_with_the_two_set_up_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 160, f"README.md has {len(lines)} lines; move reference material to docs/"
    assert lines[0] == "# dmzoo" and lines[2] == "```bash"
    commands = [line.split("#")[0].strip() for line in lines[3:5]]
    assert commands == ["make demo", "make test"] and lines[5] == "```"


def nav_pages(entries):
    for entry in entries:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        if isinstance(value, list):
            yield from nav_pages(value)
        else:
            yield value


def test_every_docs_page_is_in_the_nav_and_every_nav_entry_is_a_page():
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    nav = list(nav_pages(config["nav"]))
    pages = sorted(str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md"))
    assert sorted(set(pages) - set(nav)) == [], "add these pages to mkdocs.yml's nav"
    assert sorted(set(nav) - set(pages)) == []
    assert len(nav) == len(set(nav))


def test_the_readme_and_the_models_page_hold_the_same_current_weight_licences(monkeypatch):
    """Run ``make model-table`` when this fails (a tag or its licence changed)."""
    model_table = script("model_table", monkeypatch)
    readme = (ROOT / "README.md").read_text()
    current = model_table.weight_licences()
    assert block(readme, model_table.LICENCES_START, model_table.LICENCES_END) == current
    assert "- CC BY-NC 4.0 (non-commercial): `van_gansbeke2019.kitti`" in current.splitlines()
    models = (ROOT / "docs" / "models.md").read_text()
    assert block(models, model_table.START, model_table.END) == block(readme, model_table.START, model_table.END)


def test_a_generated_block_is_rewritten_in_every_file_that_has_its_markers(tmp_path, monkeypatch, capsys):
    generated_block = script("generated_block", monkeypatch)
    both, one, none = tmp_path / "both.md", tmp_path / "one.md", tmp_path / "none.md"
    both.write_text("a\n<!-- x -->\nold\n<!-- /x -->\nb\n<!-- y -->\n<!-- /y -->\n")
    one.write_text("<!-- y -->\nold\n<!-- /y -->\n")
    blocks = {"x block": ("<!-- x -->", "<!-- /x -->", lambda: "X"), "y block": ("<!-- y -->", "<!-- /y -->", lambda: "Y")}
    monkeypatch.setattr(sys, "argv", ["gen", "--update", str(both), str(one)])
    generated_block.block_main("test", blocks)
    assert both.read_text() == "a\n<!-- x -->\nX\n<!-- /x -->\nb\n<!-- y -->\nY\n<!-- /y -->\n"
    assert one.read_text() == "<!-- y -->\nY\n<!-- /y -->\n"
    assert capsys.readouterr().out.splitlines() == [f"updated the x block and y block in {both}",
                                                    f"updated the y block in {one}"]
    none.write_text("nothing\n")
    monkeypatch.setattr(sys, "argv", ["gen", "--update", str(none)])
    with pytest.raises(SystemExit, match=re.escape(f"{none}: no block markers found (<!-- x --> ... <!-- /x -->, "
                                                   "<!-- y --> ... <!-- /y -->); add them where the block belongs")):
        generated_block.block_main("test", blocks)
    assert none.read_text() == "nothing\n"
