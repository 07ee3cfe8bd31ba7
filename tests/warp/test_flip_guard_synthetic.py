"""The flip guard's Newton descent (torchretarget/warp/flip_guard.py) on a fold made without shared data: the
synthetic character's left hand dragged through its body onto the right hand (the case
tests/pipelines/test_cartoon_retarget.py counts), so that the refinement alone inverts triangles."""
import numpy as np
import pytest
import torch

import torchretarget.warp.flip_guard as fg
from torchretarget.core import jit
from torchretarget.mesh2d.triangulate import triangulate_silhouette
from torchretarget.synthetic.cartoon import synthetic_character
from torchretarget.warp.arap import ARAPDeformer

pytestmark = pytest.mark.skipif(not jit.available(), reason="the Newton descent needs numba")


@pytest.fixture(scope="module")
def folded():
    """The guard of the synthetic character's mesh (its joints the handles), the folded frames of the
    refinement without the guard ``(G, V, 2)`` and the number of handles."""
    ch = synthetic_character()
    names = list(ch.joints)
    kp = torch.tensor([ch.joints[n] for n in names], dtype=torch.float64)
    mesh = triangulate_silhouette(ch.mask, points=kp)
    arap = ARAPDeformer(mesh.vertices, mesh.faces, torch.arange(len(kp)))
    motion = kp[None].repeat(8, 1, 1)
    k, other = names.index("l_hand"), names.index("r_hand")
    motion[:, k] += (kp[other] - kp[k])[None] * torch.linspace(0, 1.2, 8, dtype=torch.float64)[:, None]
    plain = arap.solve_report(motion, flip_rounds=0)
    X = plain.vertices.numpy()[plain.flipped.numpy() > 0]
    return arap._guard, X, len(kp)


def test_the_refinement_folds(folded):
    g, X, _ = folded
    assert X.shape[0] >= 4 and g.inverted(X).sum(1).max() >= 5  # measured 2 to 11 on 6 of 8 frames


def test_newton_lowers_the_guarded_energy_flip_free(folded, monkeypatch):
    """Against the guard with its Newton step switched off (an empty schedule), the whole guard lowers every
    frame's energy (measured 2 to 15 %, 11 % in all), inverts nothing and moves neither the handles nor a
    vertex the guard's patch left alone."""
    g, X, n_handles = folded
    monkeypatch.setattr(fg, "NEWTON_SCHEDULE", ())
    before = g.guard(X.copy(), 10, 12)
    monkeypatch.undo()
    after = g.guard(X.copy(), 10, 12)
    assert not g.inverted(before).any() and not g.inverted(after).any()
    e0, e1 = g.energy(before), g.energy(after)
    assert (e1 <= e0).all() and e1.sum() < 0.95 * e0.sum()
    moved = (before != after).any(-1)
    assert moved.any(1).all() and not moved[:, :n_handles].any()
    assert ((X != before).any(-1) | ~moved).all()


def test_each_newton_step_keeps_the_mesh_upright_and_never_raises_the_energy(folded, monkeypatch):
    """The schedule taken one step at a time from the guard's flip-free mesh (its Newton step off), on the
    triangles touching what the guard moved: after each step no triangle is inverted and no frame's energy
    is above the last step's."""
    g, X, _ = folded
    schedule = fg.NEWTON_SCHEDULE
    monkeypatch.setattr(fg, "NEWTON_SCHEDULE", ())
    x = g.guard(X.copy(), 10, 12)
    moved = (x != X).any(-1)
    region = (g.incidence @ moved.T.astype(np.float64)).T > 0
    energies = [g.energy(x)]
    for mu, steps in schedule:
        for _ in range(steps):
            x = g.newton(x, region, schedule=((mu, 1),))
            assert not g.inverted(x).any()
            energies.append(g.energy(x))
            assert (energies[-1] <= energies[-2]).all()
    assert energies[-1].sum() < 0.95 * energies[0].sum()
