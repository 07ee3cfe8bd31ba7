"""report/targets.py and README.md state the same targets: each TARGETS entry that README states
quotes it, and the quote is found there with the entry's comparison and number."""
import math
import pathlib
import re

import pytest

from torchretarget.report.targets import TARGETS, Target, target_for

ROOT = pathlib.Path(__file__).resolve().parents[2]

_QUOTE = re.compile(r"^(?:(<=|>=|<|>)\s*)?(-?\d+(?:\.\d+)?)\s*(%|rad|flips)?$")


def _readme_place(readme: str, anchor: str) -> str:
    """The target column of the benchmark table's row for script ``anchor``, or the paragraph starting
    with ``anchor``."""
    if anchor.endswith(".py"):
        rows = [ln for ln in readme.splitlines() if ln.startswith(f"| `{anchor}`")]
        assert rows, f"README.md: no benchmark table row for {anchor}"
        cells = re.split(r"(?<!\\) \| ", rows[0].strip().strip("|"))
        return cells[-1].strip()  # the script's first row (a --flag variant has its own)
    paras = [p for p in readme.split("\n\n") if p.lstrip().startswith(anchor) or f"\n{anchor}" in p]
    assert paras, f"README.md: no paragraph beginning with {anchor!r}"
    return " ".join(paras[0].split())


def parse_quote(quote: str):
    """``(op or None, bound)`` of a README quote such as ``<= 0.5 %`` (0.005), ``mean <= 1.0``, ``0 flips``."""
    words = quote.split()
    while words and not re.match(r"^(<=|>=|<|>|-?\d)", words[0]):
        words = words[1:]  # a leading name ("mean")
    m = _QUOTE.match(" ".join(words))
    assert m, f"cannot read a comparison and a number in {quote!r}"
    op, num, unit = m.groups()
    return op, float(num) / (100.0 if unit == "%" else 1.0)


def test_quotes_parse():
    assert parse_quote("<= 0.5 %") == ("<=", 0.005)
    assert parse_quote("mean <= 1.0") == ("<=", 1.0)
    assert parse_quote("0 flips") == (None, 0.0)
    assert parse_quote("<= 0.35 rad") == ("<=", 0.35)
    with pytest.raises(AssertionError):
        parse_quote("fast")


@pytest.mark.parametrize("key", [k for k, t in TARGETS.items() if t.readme is not None])
def test_readme_states_each_target_as_targets_py_does(key):
    entry = TARGETS[key]
    anchor, quote = entry.readme
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    place = _readme_place(readme, anchor)
    assert quote in place, (f"README.md ({anchor}) no longer says {quote!r} for {key}; its target now reads: "
                            f"{place[:300]!r}: update report/targets.py with README (or README with it)")
    op, bound = parse_quote(quote)
    assert op in (None, entry.op), f"{key}: README says {op}, targets.py {entry.op}"
    assert isinstance(entry.bound, (int, float)) and math.isclose(bound, entry.bound, rel_tol=1e-12, abs_tol=1e-15), \
        f"{key}: README says {bound:g}, targets.py {entry.bound}"


def test_every_target_citing_the_readme_quotes_it():
    """A target whose source names the README carries the quote that ties it there."""
    for key, entry in TARGETS.items():
        assert isinstance(entry, Target)
        if "README" in entry.source:
            assert entry.readme is not None, f"{key}: its source cites README.md but it quotes nothing there"


def test_a_changed_bound_is_caught(monkeypatch):
    """The check fails where the two disagree: a bound changed in targets.py only."""
    key = "vertex_error.max_relative"
    monkeypatch.setitem(TARGETS, key, TARGETS[key]._replace(bound=0.004))
    with pytest.raises(AssertionError, match="README says 0.005"):
        test_readme_states_each_target_as_targets_py_does(key)
    assert target_for(key, 0.0045, {})[:2] == ("<= 0.004", False)
