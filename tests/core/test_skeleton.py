"""The one skeleton check: parents first, level by level; unknown parents, missing or extra entries, root
counts and cycles refused with the source named."""
import random

import pytest

from torchretarget.core.errors import InputError
from torchretarget.core.skeleton import index_order, skeleton_order

# root -> hip -> (l_knee -> l_foot, r_knee -> r_foot), root -> chest -> head; listed out of order
PARENTS = {"l_foot": "l_knee", "head": "chest", "l_knee": "hip", "root": None, "hip": "root",
           "r_knee": "hip", "chest": "root", "r_foot": "r_knee"}


def test_levels_in_listed_order():
    # closed form: depth 0, 1, 2, 3, each depth in the order the joints are listed
    assert skeleton_order(PARENTS) == ["root", "hip", "chest", "head", "l_knee", "r_knee", "l_foot", "r_foot"]
    assert skeleton_order({"a": None}) == ["a"]
    assert index_order([-1, 0, 1, 0]) == [0, 1, 3, 2]


def test_parents_first_against_naive_depth_sort():
    rng = random.Random(0)
    for _ in range(50):
        n = rng.randint(1, 30)
        par = [-1] + [rng.randrange(k) for k in range(1, n)]
        perm = list(range(n))
        rng.shuffle(perm)  # relabel so that parents do not always come first in the listing
        relabel = {old: new for new, old in enumerate(perm)}
        table = [-1] * n
        for k in range(n):
            table[relabel[k]] = relabel[par[k]] if par[k] >= 0 else -1
        order = index_order(table, one_root=True)

        def depth(k):
            return 0 if table[k] < 0 else 1 + depth(table[k])

        assert order == sorted(range(n), key=lambda k: (depth(k), k))  # naive reference: stable by depth


def test_bad_tables_name_the_source():
    with pytest.raises(InputError, match=r"char.yaml: skeleton: joint 'b': parent 'ghost' is not a joint \(a, b\); "
                                         "unknown parents ghost"):
        skeleton_order({"a": None, "b": "ghost"}, "char.yaml: skeleton")
    with pytest.raises(InputError, match=r"parents: expected a root \(a joint whose parent is None\), got none: a cycle among joints a, b"):
        skeleton_order({"a": "b", "b": "a"})
    with pytest.raises(InputError, match="got a cycle among joints b, c, d"):
        skeleton_order({"a": None, "b": "c", "c": "b", "d": "c"})
    with pytest.raises(InputError, match="char_parents: expected exactly one root .* got 2: 0, 1"):
        index_order([-1, -1, 0], "char_parents", one_root=True)
    assert index_order([-1, -1, 0], "char_parents") == [0, 1, 2]  # a forest, where one root is not required
    with pytest.raises(InputError, match="joint 1: parent 5 is not a joint"):
        index_order([-1, 5])


def test_names_must_be_covered_exactly():
    with pytest.raises(InputError, match=r"source.skeleton: expected a parent \(or None\) for every key-point "
                                         r"\(a, b\); missing b"):
        skeleton_order({"a": None}, "source.skeleton", names=["a", "b"], what="key-point")
    with pytest.raises(InputError, match="unknown key-points tail"):
        skeleton_order({"a": None, "b": "a", "tail": "a"}, "source.skeleton", names=["a", "b"], what="key-point")
    assert skeleton_order({"b": "a", "a": None}, names=["a", "b"]) == ["a", "b"]
