"""Issue 13: desired meshes from the source's joint rotations blended by the target's skin weights."""
import math

import numpy as np
import pytest
import torch

from torchretarget.rig import load_rig
from torchretarget.rig.rotations import axis_angle_to_matrix
from torchretarget.synthetic.rig import rigged_cylinder_glb
from torchretarget.transfer.gradients import deformation_gradients
from torchretarget.core.errors import InputError
from torchretarget.transfer.skinned import (ARAP_PULL, SkinnedTransfer, rigid_triangles, skin_gradients, skin_placement,
                                          stretch_bounded_pull, triangle_pull)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    return load_rig(rigged_cylinder_glb(tmp_path_factory.mktemp("sk") / "c.glb")).to(torch.float64)


def _clip(rig, n=3):
    p = rig.default_params().double().expand(n, -1).clone()
    p[:, rig.param_names.index("Middle.rz")] = torch.linspace(0.0, 0.9, n, dtype=torch.float64)
    return p


def _posed_clip(rig):
    """``_clip``'s parameters, its LBS meshes, the rest mesh, the skin gradients and the blend's solver."""
    p = _clip(rig)
    with torch.no_grad():
        posed = rig.forward(p).vertices.double()
        rest = rig.forward(rig.default_params()).vertices[0].double()
    return p, posed, rest, skin_gradients(rig, p, rig), SkinnedTransfer(rest, rig.faces)


def test_skin_gradients_closed_form(rig):
    p = _clip(rig)
    g = skin_gradients(rig, p, rig, polar=False)
    assert g.shape == (3, rig.faces.shape[0], 3, 3)
    # frame 0 is the rest: every gradient the identity
    assert torch.allclose(g[0], torch.eye(3, dtype=torch.float64).expand_as(g[0]), atol=1e-9)
    # a triangle skinned to one joint alone gets that joint's rotation; a mixed one the weighted mean
    w = rig._weights.double()[rig.faces].mean(1)
    with torch.no_grad():
        a = rig.skin_transforms(p)[0][..., :3] @ torch.linalg.inv(rig.skin_transforms(p[:1])[0][..., :3])
    ref = torch.einsum("tg,fgij->ftij", w, a)  # naive: per triangle, the weighted sum of the joints' matrices
    assert torch.allclose(g, ref, atol=1e-9)
    pure = (w.max(1).values > 1 - 1e-9).nonzero()[:, 0]
    assert len(pure) > 0
    t = int(pure[-1])
    assert torch.allclose(g[-1, t], a[-1, int(w[t].argmax())], atol=1e-9)
    # polar: each blend's rotation part (orthonormal, det 1, the closest rotation to the blend)
    r = skin_gradients(rig, p, rig)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(r @ r.transpose(-1, -2), eye.expand_as(r), atol=1e-9)
    assert torch.allclose(torch.det(r), torch.ones(r.shape[:2], dtype=torch.float64), atol=1e-9)
    u, _, vt = torch.linalg.svd(g[-1])
    assert torch.allclose(r[-1], u @ vt, atol=1e-9)


def test_skinned_transfer_reproduces_a_rig_onto_itself(rig):
    p, posed, rest, g, st = _posed_clip(rig)
    out = st.solve(g, posed)
    diag = float((rest.max(0).values - rest.min(0).values).norm())
    assert float((out[0] - posed[0]).norm(dim=-1).max()) < 1e-6 * diag  # the rest onto itself
    err = float((out[-1] - posed[-1]).norm(dim=-1).max()) / diag
    assert err < 0.05, err  # measured 3.3 %: LBS shrinks the bend's inside, the polar blend keeps lengths
    f = rig.faces.long()
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    stretch = lambda x: ((x[e[:, 0]] - x[e[:, 1]]).norm(dim=-1) /  # noqa: E731
                         (rest[e[:, 0]] - rest[e[:, 1]]).norm(dim=-1) - 1).abs()
    assert float(stretch(out[-1]).max()) < float(stretch(posed[-1]).max())
    # the swing is there: the tip moved as much as the rig's own
    tip = posed[-1, :, 1].argmax()
    assert float((out[-1, tip] - rest[tip]).norm()) > 0.5 * float((posed[-1, tip] - rest[tip]).norm())


def _edge_stretch(rest, poses, faces):
    f = faces.long()
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return ((poses[..., e[:, 0], :] - poses[..., e[:, 1], :]).norm(dim=-1) /
            (rest[e[:, 0]] - rest[e[:, 1]]).norm(dim=-1) - 1).abs()


def _angle(a, b):
    """Angle (rad) between the rotation part of ``a`` and rotation ``b`` (..., 3, 3)."""
    u, _, vt = torch.linalg.svd(a)
    a = u @ vt
    c = ((a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.arccos(c.clamp(-1, 1))


def test_rigid_triangles_are_the_one_joint_ones(rig):
    rigid = rigid_triangles(rig)
    w = rig._weights.double()[rig.faces.long()].mean(1)
    # naive: a triangle is one segment's when its vertices' mean weight of some joint is 1
    ref = torch.tensor([bool((w[t] >= 0.999).any()) for t in range(w.shape[0])])
    assert torch.equal(rigid, ref)
    assert 0 < int(rigid.sum()) < rigid.numel()  # the cylinder's two ends, not its bending middle


def test_arap_rounds_keep_a_rigid_motion(rig):
    # closed form: every triangle turned by one rotation is a mesh (the rest turned); the rounds keep it
    with torch.no_grad():
        rest = rig.forward(rig.default_params()).vertices[0].double()
    r = axis_angle_to_matrix(torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64))
    turned = rest @ r.T
    g = r.expand(1, rig.faces.shape[0], 3, 3).clone()
    st = SkinnedTransfer(rest, rig.faces)
    free = ~rigid_triangles(rig)
    for pull in (0.0, 0.2):
        out = st.solve(g, turned[None], free=free, pull=pull)[0]
        assert float((out - turned).norm(dim=-1).max()) < 1e-8


def test_arap_rounds_lower_the_stretch_and_keep_the_segments(rig):
    p, posed, rest, g, st = _posed_clip(rig)
    rigid = rigid_triangles(rig)
    blend = st.solve(g, posed)
    stretch = {}
    for pull in (0.0, 0.2, 1.0):
        out = st.solve(g, posed, free=~rigid, pull=pull, iterations=200)
        assert float((out[0] - rest).norm(dim=-1).max()) < 1e-8  # the rest is its own fixed point
        stretch[pull] = float(torch.quantile(_edge_stretch(rest, out[-1], rig.faces), 0.95))
        # the one-joint triangles keep their segment's rotation (up to what the least squares bends)
        q = deformation_gradients(rest, out[-1], rig.faces)
        turn = _angle(q[rigid], g[-1][rigid])
        assert float(turn.mean()) < 0.02 and float(turn.max()) < 0.1  # measured 0.009-0.013, 0.04-0.06
        # the bend is there: the tip segment turned as the source's does (0.9 rad)
        tip = (rigid & (rest[rig.faces.long()][:, :, 1].mean(1) > 2.0))
        assert abs(float(_angle(q[tip], torch.eye(3, dtype=torch.float64)).mean()) - 0.9) < 0.05
    given = float(torch.quantile(_edge_stretch(rest, blend[-1], rig.faces), 0.95))
    lbs = float(torch.quantile(_edge_stretch(rest, posed[-1], rig.faces), 0.95))
    # the pull moves the result from as rigid as possible (0) towards the blend alone (large pull)
    assert stretch[0.0] < stretch[0.2] < stretch[1.0] < given, (stretch, given)
    # measured p95: 0.044 (pull 0), 0.110 (0.2), 0.118 (1); the blend alone 0.125, the rig's LBS 0.202
    assert stretch[0.0] < 0.5 * given and stretch[0.0] < 0.5 * lbs, (stretch, given, lbs)



def test_triangle_pull_blends_a_pull_per_joint(rig):
    # closed form: no joint named: the default everywhere; a triangle's pull is its mean weights' blend
    assert torch.allclose(triangle_pull(rig, {}), torch.full((rig.faces.shape[0],), ARAP_PULL, dtype=torch.float64))
    pull = triangle_pull(rig, {"Tip": 1.0})
    w = rig._weights.double()[rig.faces.long()].mean(1)
    names = [rig.skeleton.names[int(k)] for k in rig._infl_nodes]
    tip = w[:, names.index("Tip")] / w.sum(1)
    assert torch.allclose(pull, ARAP_PULL + (1.0 - ARAP_PULL) * tip)  # naive: the blend by hand
    assert float(pull.max()) == pytest.approx(1.0) and float(pull.min()) == pytest.approx(ARAP_PULL)
    with pytest.raises(InputError, match="skin_pull_joints.*Elbow"):
        triangle_pull(rig, {"Elbow*": 1.0})
    for bad in (-0.1, float("nan"), float("inf"), "high", None, True):  # named by the key, not a late NaN
        with pytest.raises(InputError, match="skin_pull_joints: 'Tip': expected a pull >= 0"):
            triangle_pull(rig, {"Tip": bad})
    # with the blend's smoothed weights: the pull's edge follows the smoothed skin (naive blend by hand)
    from torchretarget.transfer.skinned import _smoothed_weights
    ws = _smoothed_weights(rig, 3)[rig.faces.long()].mean(1)
    tip_s = ws[:, names.index("Tip")] / ws.sum(1)
    smooth = triangle_pull(rig, {"Tip": 1.0}, smooth=3)
    assert torch.allclose(smooth, ARAP_PULL + (1.0 - ARAP_PULL) * tip_s)
    assert not torch.allclose(smooth, pull)


def test_a_pull_per_triangle_is_the_pull_where_it_is_uniform_and_pulls_where_it_is_high(rig):
    p, posed, rest, g, st = _posed_clip(rig)
    free = ~rigid_triangles(rig)
    n = rig.faces.shape[0]
    one = st.solve(g, posed, free=free, pull=0.2)
    per = st.solve(g, posed, free=free, pull=torch.full((n,), 0.2, dtype=torch.float64))
    assert torch.allclose(one, per, atol=1e-12)
    for scalar in (np.float32(0.2), torch.tensor(0.2, dtype=torch.float64)):  # a 0-d pull is a number
        assert torch.allclose(st.solve(g, posed, free=free, pull=scalar), one, atol=1e-6)
    # the pull high on the middle joint's triangles only: those keep the blend's rotation closer
    mid = triangle_pull(rig, {"Middle": 5.0})
    out = st.solve(g, posed, free=free, pull=mid, iterations=100)
    low = st.solve(g, posed, free=free, pull=0.2, iterations=100)
    sel = free & (mid > 2.0)
    turn = lambda y: float(_angle(deformation_gradients(rest, y[-1], rig.faces)[sel], g[-1][sel]).mean())  # noqa
    assert turn(out) < 0.8 * turn(low), (turn(out), turn(low))
    with pytest.raises(InputError, match="pull"):
        st.solve(g, posed, free=free, pull=torch.ones(3))


def test_stretch_bounded_pull_climbs_the_ladder_while_the_stretch_allows():
    # closed form: the "meshes" are the pulls themselves, the "stretch" the chest's pull
    joints = {"Torso": 0.4, "Leg*": 0.1}
    solve = lambda j: dict(j)  # noqa: E731
    out, scale, tried = stretch_bounded_pull(solve, lambda m: m["Torso"], joints, limit=0.85)
    assert scale == 2.0 and out == {"Torso": 0.8, "Leg*": 0.1}  # x2.5 (1.0) is over: the rung before it
    assert [a for a, _ in tried] == [1.0, 1.5, 2.0, 2.5]  # stops at the first rung over the limit
    assert [b for _, b in tried] == pytest.approx([0.4, 0.6, 0.8, 1.0])
    # the pulls below the default (those that limit the stretch) are never scaled
    out, scale, tried = stretch_bounded_pull(solve, lambda m: m["Torso"], joints, limit=10.0)
    assert scale == 3.0 and out["Leg*"] == 0.1 and out["Torso"] == pytest.approx(1.2)
    # over the limit as given: the pulls as given, one rung solved
    out, scale, tried = stretch_bounded_pull(solve, lambda m: m["Torso"], joints, limit=0.3)
    assert scale == 1.0 and out == joints and len(tried) == 1
    with pytest.raises(InputError, match="ladder"):
        stretch_bounded_pull(solve, lambda m: 0.0, joints, limit=1.0, ladder=())
    # scaled names the keys that climb: the others keep their pulls, above the default or not
    out, scale, _ = stretch_bounded_pull(solve, lambda m: m["Torso"], {**joints, "Arm": 0.5}, limit=10.0,
                                         scaled=["Torso"])
    assert scale == 3.0 and out == pytest.approx({"Torso": 1.2, "Arm": 0.5, "Leg*": 0.1})
    with pytest.raises(InputError, match="skin_pull_scaled.*Chest"):
        stretch_bounded_pull(solve, lambda m: 0.0, joints, limit=1.0, scaled=["Chest"])


def test_stretch_bounded_pull_on_the_chain_keeps_the_stretch_within_the_limit(rig):
    from torchretarget.transfer.deformation_transfer import edge_length_distortion

    p, posed, rest, g, st = _posed_clip(rig)
    free = ~rigid_triangles(rig)
    solve = lambda j: st.solve(g, posed, free=free, pull=triangle_pull(rig, j))  # noqa: E731
    p95 = lambda y: edge_length_distortion(rest, y, rig.faces, per_component=False)["p95"]  # noqa: E731
    joints = {"Middle": 1.0}
    by_scale = {s: p95(solve({"Middle": s})) for s in (1.0, 1.5, 2.0, 3.0)}
    # measured: the chain stretches more as the pull rises (p95 0.0697, 0.0706, 0.0714, 0.0722)
    assert by_scale[1.0] < by_scale[1.5] < by_scale[2.0] < by_scale[3.0]
    limit = 0.5 * (by_scale[1.5] + by_scale[2.0])  # between two rungs: the lower one, the ladder stopped above
    out, scale, tried = stretch_bounded_pull(solve, p95, joints, limit)
    assert scale == 1.5 and p95(out) <= limit
    assert dict(tried) == pytest.approx({s: by_scale[s] for s in (1.0, 1.5, 2.0)})
    assert torch.allclose(out, solve({"Middle": scale}), atol=1e-12)


@pytest.mark.slow
def test_robot_running_onto_the_woman_stretches_no_more_than_the_robot(shared_data):
    """Issue 13 item 5 on the real pair (the skin blend without the correspondence: the stretch does
    not depend on where the pieces are placed): the desired meshes' edge stretch p95 within 1.5x
    the robot's own, where the blend alone gave 2.8x (Running, whole clip)."""
    import warnings

    from torchretarget.core.errors import RetargetWarning
    from torchretarget.transfer.deformation_transfer import edge_length_distortion

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        robot = load_rig(shared_data / "rigged" / "RobotExpressive.glb")
        woman = load_rig(shared_data / "rigged" / "QuaterniusCasualFemale.glb")
    frames = list(range(0, 29, 4))
    with torch.no_grad():
        exact, _ = robot.pose_from_animation("Running")
        p = robot.params_from_animation("Running", warn=False)[frames]
        robot_rest = robot.forward(robot.default_params()).vertices[0].double()
        rest = woman.forward(woman.default_params()).vertices[0].double()
    g = skin_gradients(robot, p, woman)
    st = SkinnedTransfer(rest, woman.faces)
    placed = rest.expand(len(frames), -1, -1)

    def p95(ref, poses, faces):
        return edge_length_distortion(ref, poses, faces, per_component=False)["p95"]

    source = p95(robot_rest, exact.vertices[frames].double(), robot.faces)
    blend = p95(rest, st.solve(g, placed), woman.faces)
    arap = p95(rest, st.solve(g, placed, free=~rigid_triangles(woman)), woman.faces)
    assert blend > 2.0 * source  # measured 0.16 against 0.056: what the issue saw
    assert arap < 1.5 * source, (arap, source)


def test_rotation_part_is_the_svd_polar_factor():
    # naive reference: numpy's SVD, U V^T with the sign that makes the determinant +1
    import numpy as np

    from torchretarget.transfer.skinned import _rotation_part

    rng = np.random.default_rng(0)
    m = np.concatenate([rng.normal(size=(500, 3, 3)),                       # any (half with det < 0)
                        np.eye(3) + 0.3 * rng.normal(size=(500, 3, 3)),     # near rotations, as ARAP gives
                        np.zeros((1, 3, 3)), np.diag([1.0, 1.0, -1.0])[None]])  # singular, a reflection
    u, _, vt = np.linalg.svd(m)
    u[..., 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
    ref = u @ vt
    out = _rotation_part(m)
    assert np.abs(out[:-2] - ref[:-2]).max() < 1e-10
    assert np.abs(out @ out.transpose(0, 2, 1) - np.eye(3)).max() < 1e-12
    assert np.abs(np.linalg.det(out) - 1).max() < 1e-12
    t = _rotation_part(torch.from_numpy(m[:4]).reshape(2, 2, 3, 3))  # a tensor in, a tensor out, any batch
    assert isinstance(t, torch.Tensor) and t.shape == (2, 2, 3, 3)


def test_skin_placement_of_a_rig_onto_itself_is_its_skinning(rig):
    """With the source's own skeleton and rotation-only motion, the joints placed by their parents'
    rotations of the rest bones are the rig's, so the placement is the rig's LBS mesh."""
    p = _clip(rig, 4)
    with torch.no_grad():
        posed = rig.forward(p).vertices.double()
    out = skin_placement(rig, p, rig)
    diag = float(rig.diagonal)
    assert float((out - posed).norm(dim=-1).max()) < 1e-9 * diag
    # travel: the centroid follows the given meshes, the shape stays
    moved = posed + torch.tensor([0.3, -0.1, 0.2], dtype=torch.float64)
    out2 = skin_placement(rig, p, rig, travel=moved)
    assert float((out2 - moved).norm(dim=-1).max()) < 1e-9 * diag


def test_dance_head_pieces_move_as_one(shared_data):
    """Issue 13 (fidelity): Casual Female's head is a sphere and some twenty pieces, all skinned to
    ``Head`` alone. Placed by the transfer's centroids and glued to the neck by E3 they slid and bent
    (Dance frame 66: 3.9 % of the diagonal off one rigid motion), a shape no pose makes; placed on
    the skin and on the mesh they hang on, they move as one rigid body."""
    import warnings

    import numpy as np

    from torchretarget.core.errors import RetargetWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RetargetWarning)
        robot = load_rig(shared_data / "rigged" / "RobotExpressive.glb")
        woman = load_rig(shared_data / "rigged" / "QuaterniusCasualFemale.glb")
    frames = [0, 66]
    with torch.no_grad():
        p = robot.params_from_animation("Dance", warn=False)[frames]
        rest = woman.forward(woman.default_params()).vertices[0].double()
    placed = skin_placement(robot, p, woman, travel=rest.expand(len(frames), -1, -1))
    st = SkinnedTransfer(rest, woman.faces)
    out = st.solve(skin_gradients(robot, p, woman), placed, free=~rigid_triangles(woman)).numpy()
    w = woman._weights.double()
    head = woman.skeleton.names.index("Head")
    col = woman._infl_nodes.tolist().index(head)
    group = st.dt._group[st.dt._weld]
    body = np.bincount(group).argmax()  # the body's few head vertices bend with its neck
    m = (w[:, col] > 0.999).numpy() & (group != body)
    assert m.sum() > 5000
    a, diag = rest.numpy()[m], float(woman.diagonal)
    for f in range(len(frames)):
        b = out[f, m]
        # naive rigid fit (Kabsch) of the head's vertices
        ca, cb = a.mean(0), b.mean(0)
        u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
        d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
        r = (u @ d @ vt).T
        res = np.linalg.norm((a - ca) @ r.T + cb - b, axis=1).max() / diag
        # measured 0.24 / 0.28 % (the small pieces follow the larger ones they hang on); before: 3.9 % at 66
        assert res < 5e-3, (frames[f], res)


def test_skin_placement_refuses_travel_of_another_shape(rig):
    from torchretarget.core.errors import InputError

    p = _clip(rig, 4)
    with torch.no_grad():
        posed = rig.forward(p).vertices.double()
    with pytest.raises(InputError, match="travel"):
        skin_placement(rig, p, rig, travel=posed[:2])


def test_piece_anchors_are_the_nearest_vertices_of_the_larger_piece():
    """A small piece hangs on the larger piece's vertices nearest to it, nearest first (not the
    lowest-numbered of the candidates): its three corners sit 0.1, 0.2 and 0.3 above big vertices
    19, 10 and 5, so with k = 2 the anchors are 19 and 10."""
    import numpy as np

    n = 10
    top = [(float(i), 0.0, 0.0) for i in range(n)]
    bottom = [(float(i), 1.0, 0.0) for i in range(n)]
    big = top + bottom
    faces = []
    for i in range(n - 1):
        faces += [(i, i + 1, n + i), (i + 1, n + i + 1, n + i)]
    small = [(9.0, 1.0, 0.1), (0.0, 1.0, 0.2), (5.0, 0.0, 0.3)]
    rest = torch.tensor(big + small, dtype=torch.float64)
    faces.append((2 * n, 2 * n + 1, 2 * n + 2))
    st = SkinnedTransfer(rest, torch.tensor(faces))
    welded = st.dt._welded(rest.numpy())
    anchors = dict(st._piece_anchors(welded, k=2))
    group = st.dt._group
    small_group = group[st.dt._weld[2 * n]] if hasattr(st.dt, "_weld") else group[2 * n]
    got = anchors[small_group]
    # naive reference: every small vertex's nearest big vertex by brute force, nearest first, each once
    big_ids = np.nonzero(group != small_group)[0]
    mine = np.nonzero(group == small_group)[0]
    d = np.linalg.norm(welded[mine][:, None] - welded[big_ids][None], axis=-1)
    pairs = sorted((d[i].min(), big_ids[d[i].argmin()]) for i in range(len(mine)))
    want = []
    for _, v in pairs:
        if v not in want:
            want.append(v)
    assert list(got) == want[:2]
    assert sorted(welded[got][:, 0].tolist()) == [0.0, 9.0]  # big vertices 19 (x 9) and 10 (x 0)


def test_the_pipeline_checks_the_pulls_before_the_transfer_and_says_when_they_are_unused(rig, monkeypatch):
    # a misspelt joint or a bad pull is refused before the source is even loaded (the transfer takes minutes
    # on a real pair); pulls given where no skin blend is made are named in a warning, not silently dropped
    import torchretarget.pipelines.rig_retarget as rr
    from torchretarget.core.errors import RetargetWarning

    def no_source(*a, **k):
        raise AssertionError("the source was loaded before the pulls were checked")
    with monkeypatch.context() as m:
        m.setattr(rr, "load_source_animation", no_source)
        for bad in ({"Elbow": 0.5}, {"Tip": -1.0}):
            with pytest.raises(InputError, match="skin_pull_joints"):
                rr.retarget_rig(rig, rig, None, None, stop=3, skin_pull_joints=bad, progress=False)
    with pytest.warns(RetargetWarning, match="skin_pull_joints.*skin_blend is off"):
        rr.retarget_rig(rig, rig, None, None, stop=3, skin_blend=False, skin_pull_joints={"Tip": 0.5},
                        progress=False)
    with pytest.warns(RetargetWarning, match="skin_pull_stretch.*names none"):
        rr.retarget_rig(rig, rig, None, None, stop=3, skin_pull_stretch=1.4, progress=False)
