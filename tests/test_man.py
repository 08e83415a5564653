"""man/ must match what scripts/gen_man.py renders from the CLI."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _generator():
    spec = importlib.util.spec_from_file_location("gen_man", ROOT / "scripts" / "gen_man.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_man_pages_are_in_sync_with_the_cli():
    generator = _generator()
    pages = generator.render_pages()
    assert generator.stale_pages(pages) == [], "run: python scripts/gen_man.py"


def test_every_command_has_a_page_with_its_options():
    generator = _generator()
    pages = generator.render_pages()
    assert "mastl.1" in pages and "mastl-compile.1" in pages
    assert "\\-\\-trace" in pages["mastl-compile.1"]
    assert (ROOT / "man" / "mastl-spec.5").is_file()


def test_stale_page_is_detected(tmp_path, monkeypatch):
    generator = _generator()
    pages = generator.render_pages()
    for name, text in pages.items():
        (tmp_path / name).write_text(text)
    monkeypatch.setattr(generator, "MAN_DIR", tmp_path)
    assert generator.stale_pages(pages) == []
    (tmp_path / "mastl-compile.1").write_text("old\n")
    (tmp_path / "mastl-gone.1").write_text("removed command\n")
    assert generator.stale_pages(pages) == ["mastl-compile.1", "mastl-gone.1"]
