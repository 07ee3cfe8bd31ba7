"""The README's config reference is the one generated from the dataclasses (docs cannot drift)."""
import importlib.util
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_readme_config_reference_is_current():
    spec = importlib.util.spec_from_file_location("config_reference", ROOT / "scripts" / "config_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = readme.split(mod.START, 1)[1].split(mod.END, 1)[0]
    assert block.strip() == mod.reference().strip(), "run: python scripts/config_reference.py --write"


def test_readme_commands_match_ci():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "python -m pytest" in readme and "python -m pytest" in ci
    assert "torch==2.13.0" in readme and "torch==2.13.0" in ci
