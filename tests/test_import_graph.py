"""scripts/import_graph.py: the package's parts import each other without a cycle, and a cycle is caught."""
import importlib.util
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "scripts" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_package_has_no_import_cycle(capsys):
    assert _script().main(["--quiet"]) == 0, capsys.readouterr().err


def test_a_lazy_import_cycle_is_found(tmp_path, capsys):
    pkg = tmp_path / "pkg"
    for part, text in {"__init__.py": "", "core/__init__.py": "",
                       "a/__init__.py": "from . import x\n", "a/x.py": "from ..b.y import f\nfrom ..core import z\n",
                       "b/__init__.py": "", "b/y.py": "def f():\n    from ..a import x  # lazy, still an edge\n",
                       "core/z.py": "import os\n"}.items():
        (pkg / part).parent.mkdir(parents=True, exist_ok=True)
        (pkg / part).write_text(text)
    mod = _script()
    graph = mod.import_graph(pkg)
    assert graph == {"pkg": set(), "pkg.a": {"pkg.b", "pkg.core"}, "pkg.b": {"pkg.a"}, "pkg.core": set()}
    assert mod.find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.a"]
    assert mod.main(["--quiet", "--root", str(pkg)]) == 1
    assert "import cycle: pkg.a -> pkg.b -> pkg.a" in capsys.readouterr().err
    (pkg / "b" / "y.py").write_text("def f():\n    return 1\n")
    assert mod.main(["--quiet", "--root", str(pkg)]) == 0
