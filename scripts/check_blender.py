"""Play a run's ``retargeted.glb`` in Blender and compare the evaluated meshes with ``recovered.npz``
(``transfer.npz``'s ``recovered`` for rig_retarget runs).

Imports the GLB with Blender's own glTF importer (``bpy``, Blender as a Python module), assigns the
written animation (the file's last one: ``recovered`` or ``retargeted``) to every animated datablock
(the armature, shape keys), mutes the file's other clips, and for every recovered frame evaluates
each mesh object (armature modifier, shape keys, bone parenting) in world space. Blender's z-up
coordinates are turned back into glTF's y-up; vertices are matched by glTF mesh node and vertex
order (the importer keeps both when it does not merge vertices), else by nearest neighbour.

Prints one line per mesh object and the worst error relative to the bounding-box diagonal of the
recovered vertices; writes ``blender_check.json`` into ``--json`` when given. Exit status 0 when the
worst frame is within ``--tolerance`` (default 1e-4 of the diagonal), 1 when not, 2 on bad input.

Needs only numpy and bpy (``pip install "bpy==4.5.*"``, Python 3.11; bpy pins numpy < 2, so keep it
in its own environment, as ``.ci/run`` does in ``.ci/bpy``)::

    .ci/bpy/bin/python scripts/check_blender.py RUN [--tolerance 1e-4] [--json OUT.json]

Known difference: Blender places meshes that are children of bones (RobotExpressive's rigid parts,
whose file puts skinned meshes under transformed nodes too) differently from three.js and the glTF
reading this project follows, by up to 10 % of the diagonal; CesiumMan and Casual Female agree.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import re
import struct
import sys

import numpy as np


def fail(msg: str) -> None:
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(2)


def glb_json(path: pathlib.Path) -> dict:
    data = path.read_bytes()
    if len(data) < 20 or data[:4] != b"glTF":
        fail(f"{path}: not a GLB file")
    length, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON":
        fail(f"{path}: the first GLB chunk is not JSON")
    return json.loads(data[20:20 + length])


def mesh_node_ranges(doc: dict) -> list:
    """``(node name, first vertex, end vertex)`` of each mesh node of the default scene, in node-index
    order, primitives in order: the vertex order of the project's rigs and of ``recovered.npz``."""
    nodes = doc["nodes"]
    scene = doc["scenes"][doc.get("scene", 0)]
    seen, stack = set(), list(scene["nodes"])
    while stack:
        i = stack.pop()
        seen.add(i)
        stack += nodes[i].get("children", [])
    out, offset = [], 0
    for i in sorted(seen):
        if "mesh" not in nodes[i]:
            continue
        count = sum(doc["accessors"][p["attributes"]["POSITION"]]["count"]
                    for p in doc["meshes"][nodes[i]["mesh"]]["primitives"])
        out.append((nodes[i].get("name", f"node{i}"), offset, offset + count))
        offset += count
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", help="a rig_recovery, rig_retarget or refine run folder")
    ap.add_argument("--tolerance", type=float, default=1e-4, help="worst vertex error allowed, relative to the "
                                                                   "diagonal")
    ap.add_argument("--json", help="write the figures to this JSON file")
    args = ap.parse_args()
    run = pathlib.Path(args.run)
    glb, params = run / "retargeted.glb", run / "rig_params.json"
    # rig_recovery and refine runs: recovered.npz "vertices"; rig_retarget runs: transfer.npz "recovered"
    npz, key = (run / "recovered.npz", "vertices") if (run / "recovered.npz").is_file() else \
        (run / "transfer.npz", "recovered")
    for p in (glb, npz, params):
        if not p.is_file():
            fail(f"{p}: not found (expected a finished rig_recovery, rig_retarget or refine run)")
    try:
        import bpy
    except ImportError as exc:
        fail(f"bpy is not importable ({exc}); install it with pip install \"bpy==4.5.*\" (Python 3.11)")
    doc = glb_json(glb)
    if not doc.get("animations"):
        fail(f"{glb}: has no animation")
    name = doc["animations"][-1].get("name", "")
    fps = float(json.loads(params.read_text())["fps"])
    with np.load(npz) as z:
        if key not in z:
            fail(f"{npz}: has no {key!r} array")
        want = np.asarray(z[key], dtype=np.float64)
    ranges = mesh_node_ranges(doc)
    if ranges[-1][2] != want.shape[1]:
        fail(f"{npz}: vertices has {want.shape[1]} vertices per frame, {glb} meshes hold {ranges[-1][2]}")

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(glb), merge_vertices=False)
    scene = bpy.context.scene
    action = bpy.data.actions.get(name)
    if action is None:
        fail(f"{glb}: Blender imported no action named {name!r} (it has {', '.join(bpy.data.actions.keys())})")
    slots = {s.identifier: s for s in getattr(action, "slots", [])}
    ids = list(bpy.data.objects) + list(bpy.data.shape_keys)
    for idb in ids:
        ad = idb.animation_data
        if ad is None:
            continue
        for track in ad.nla_tracks:
            track.mute = True
        ident = ("OB" if isinstance(idb, bpy.types.Object) else "KE") + idb.name
        if slots and ident not in slots:
            ad.action = None
            continue
        ad.action = action
        if slots:
            ad.action_slot = slots[ident]
    custom_shapes = {pb.custom_shape.name for o in bpy.data.objects if o.type == "ARMATURE"
                     for pb in o.pose.bones if pb.custom_shape is not None}
    objects = {o.name: o for o in bpy.data.objects if o.type == "MESH" and o.name not in custom_shapes}
    diag = float(np.linalg.norm(want.reshape(-1, 3).max(0) - want.reshape(-1, 3).min(0)))
    per_object, worst_frame = {}, np.zeros(len(want))
    matched_by = {}
    for f in range(len(want)):
        x = f / fps * scene.render.fps / scene.render.fps_base  # the importer keys time t at frame t * fps
        scene.frame_set(int(math.floor(x)), subframe=x - math.floor(x))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for node_name, a, b in ranges:
            obj = objects.get(re.sub(r"#\d+$", "", node_name))
            if obj is None:
                fail(f"{glb}: Blender made no mesh object for node {node_name!r}")
            ev = obj.evaluated_get(depsgraph)
            mesh = ev.to_mesh()
            co = np.empty(len(mesh.vertices) * 3)
            mesh.vertices.foreach_get("co", co)
            ev.to_mesh_clear()
            m = np.array(ev.matrix_world)
            co = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
            got = np.stack([co[:, 0], co[:, 2], -co[:, 1]], 1)  # Blender z-up back to glTF y-up
            ref = want[f, a:b]
            if len(got) == len(ref):
                err = np.linalg.norm(got - ref, axis=1)
                matched_by[node_name] = "order"
            else:  # the importer dropped or merged vertices: nearest neighbour both ways
                d = np.linalg.norm(got[:, None] - ref[None], axis=-1)
                err = np.concatenate([d.min(0), d.min(1)])
                matched_by[node_name] = f"nearest ({len(got)} vs {len(ref)} vertices)"
            e = float(err.max()) / diag
            per_object[node_name] = max(per_object.get(node_name, 0.0), e)
            worst_frame[f] = max(worst_frame[f], e)
    for node_name, e in per_object.items():
        print(f"{node_name}: worst {e:.3g} of the diagonal ({matched_by[node_name]})")
    worst = float(worst_frame.max())
    print(f"{glb}: action {name!r}, {len(want)} frames at {fps:g} fps, Blender {bpy.app.version_string}: "
          f"worst vertex error {worst:.3g} of the diagonal (mean of the frames' worst {worst_frame.mean():.3g}); "
          f"tolerance {args.tolerance:g}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps({
            "action": name, "frames": len(want), "blender": bpy.app.version_string, "worst_relative": worst,
            "per_frame_worst_relative": worst_frame.tolist(), "per_object_worst_relative": per_object}, indent=1))
    sys.exit(0 if worst <= args.tolerance else 1)


if __name__ == "__main__":
    main()
