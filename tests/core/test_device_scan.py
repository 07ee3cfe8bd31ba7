"""No tensor allocation without ``device=`` in the torch modules (issue 14 item 5).

An AST walk over the parts whose torch code runs on the input's device (matching, TPS, ARAP's torch
lines, the rig, the recovery, tracking, 2D motion mapping, the rotations): every call
``torch.zeros/ones/eye/empty/full/arange/tensor/linspace(...)`` names a ``device``, or its function is in
:data:`ALLOWED` with the reason why it allocates on the CPU on purpose. ``*_like`` and ``new_*``
calls follow their tensor and are not listed.

Not scanned, and why: ``transfer/`` (deformation transfer assembles and factors scipy sparse systems,
numpy inside: the CPU by design, docs/rigs.md "Devices"), ``pipelines/``, ``io/``, ``render/``,
``report/``, ``synthetic/``, ``cli`` and ``config/`` (files, numpy rendering and generated data on the
CPU), ``contour/`` and ``image/`` (contours are traced by scikit-image from numpy masks).
"""
from __future__ import annotations

import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parents[2] / "torchretarget"
SCANNED = ("match", "warp", "rig", "recover", "track", "mesh2d", "core")
ALLOC = {"zeros", "ones", "eye", "empty", "full", "arange", "tensor", "linspace"}

# (file below torchretarget/, function) -> why it allocates without device= on purpose
ALLOWED = {
    ("match/shape_context.py", "_chi2_counts"): "the compiled sparse chi-square: numpy in and out, used only for "
                                                "CPU tensors (shape_match's sparse_chi2 test)",
    ("warp/arap.py", "ARAPDeformer.__init__"): "the deformer's data lives on the CPU (scipy factors it)",
    ("warp/arap.py", "ARAPDeformer.solve_report"): "the report's counters are on the CPU where the solve ran "
                                                   "(vertices go back to the input's device)",
    ("rig/binding.py", "_Binding._bind"): "the bind pose from the glTF's numpy arrays; Rig.to moves it",
    ("rig/animation.py", "_AnimationIO.pose_from_animation"): "glTF clips sampled in numpy, on the CPU",
    ("rig/animation.py", "_AnimationIO.params_from_animation"): "glTF clips sampled in numpy, on the CPU",
    ("rig/compiler.py", "_ControllerCompiler._compile"): "controller tables from the specs, at build time; "
                                                          "Rig.to moves them",
    ("rig/ik.py", "build_ik"): "the IK chain from the glTF's numpy bind matrices, at build time; Rig.to moves it",
    ("rig/rig.py", "Rig.__init__"): "built from the glTF on the CPU; Rig.to moves the rig",
    ("rig/skeleton.py", "Skeleton.__init__"): "index tables from the parents list, at build time; Rig.to moves "
                                              "them",
    ("rig/blackbox.py", "BlackBoxRig.__init__"): "the rig's defaults and bounds from the user's Python values",
    ("rig/blackbox.py", "BlackBoxRig.__init__.vec"): "the rig's defaults and bounds from the user's Python values",
    ("recover/chooser.py", "ParameterChoice.prior_weights"): "weights from Python values; recover_rig_params "
                                                             "moves them to the rig's device",
    ("recover/chooser.py", "redundant_parameters"): "a mask over the skeleton's nodes read back with .tolist()",
    ("recover/chooser.py", "_in_target_axes"): "the chooser reads the two glTF rigs' bind frames in float64 "
                                               "on the CPU",
    ("recover/refine.py", "_solve_span"): "an empty default read with .tolist()",
    ("mesh2d/motion.py", "chain_reach"): "a point from Python values, read back as floats",
    ("mesh2d/motion.py", "bone_report"): "flags from Python values for the report",
    ("mesh2d/motion.py", "skeleton_layers"): "render depths from the skeleton's levels (render/ is numpy)",
}


def _allocations_without_device(path: pathlib.Path):
    """``(function qualname, line, call text)`` of each allocation in ``path`` that names no device."""
    found, stack = [], []

    class Visitor(ast.NodeVisitor):
        def _scope(self, node):
            stack.append(node.name)
            self.generic_visit(node)
            stack.pop()

        visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _scope

        def visit_Call(self, node):
            f = node.func
            if (isinstance(f, ast.Attribute) and f.attr in ALLOC and isinstance(f.value, ast.Name)
                    and f.value.id == "torch"
                    and not any(k.arg == "device" or k.arg is None for k in node.keywords)):  # **like names one
                found.append((".".join(stack) or "<module>", node.lineno, ast.unparse(node)[:80]))
            self.generic_visit(node)

    Visitor().visit(ast.parse(path.read_text(encoding="utf-8"), str(path)))
    return found


def test_scan_finds_a_device_less_allocation(tmp_path):
    # the walk itself: one allocation without device, one with, one through **kwargs, in a method
    src = tmp_path / "m.py"
    src.write_text("import torch\nclass A:\n    def f(self, x):\n        a = torch.zeros(3)\n"
                   "        b = torch.eye(3, device=x.device)\n        c = torch.ones(2, **kw)\n")
    assert _allocations_without_device(src) == [("A.f", 4, "torch.zeros(3)")]


def test_torch_modules_allocate_on_a_device():
    bad, used = [], set()
    for part in SCANNED:
        for path in sorted((PACKAGE / part).rglob("*.py")):
            rel = path.relative_to(PACKAGE).as_posix()
            for func, line, text in _allocations_without_device(path):
                if (rel, func) in ALLOWED:
                    used.add((rel, func))
                else:
                    bad.append(f"{rel}:{line} in {func}: {text}")
    assert not bad, "allocations without device= (add device=, or an ALLOWED entry with its reason):\n" + \
        "\n".join(bad)
    stale = sorted(set(ALLOWED) - used)
    assert not stale, f"ALLOWED entries that allocate nothing any more (remove them): {stale}"
