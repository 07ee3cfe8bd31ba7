"""Controller compilation for a :class:`~torchretarget.rig.rig.Rig`: specs to parameters and index tables.

:meth:`_ControllerCompiler._compile` turns the controller specs (parsed and checked in
:mod:`torchretarget.rig.controllers`: FK, translation, scale, aggregates, IK, morphs) into the rig's
parameter names, bounds, defaults, units and the index tables its forward pass gathers with;
:meth:`_ControllerCompiler._fixed_bones` derives from them the bones no parameter stretches. Apart
from the binding (:mod:`torchretarget.rig.binding`), which it reads, and from the evaluation
(:mod:`torchretarget.rig.rig`), which only reads the tables.
"""
from __future__ import annotations

import math
from typing import Dict, List, Tuple

import numpy as np
import torch

from ..core.errors import ConfigError
from .controllers import AggregateSpec, FKSpec, IKSpec, MorphSpec, ScaleSpec, TranslationSpec, controller_name
from .ik import build_ik


class _ControllerCompiler:
    """The part of :class:`~torchretarget.rig.rig.Rig` that compiles its controllers (a mixin: it sets the
    rig's parameter attributes from the binding's)."""

    def _compile(self, specs: list, source: str) -> None:
        names: List[str] = []
        lower: List[float] = []
        upper: List[float] = []
        default: List[float] = []
        kinds: List[Tuple[str, int]] = []
        controllers: Dict[str, List[int]] = {}
        npos = {name: k for k, name in enumerate(self.skeleton.names)}
        fk_nodes, fk_idx, tr_nodes, tr_idx, sc_nodes, sc_idx = [], [], [], [], [], []
        agg, iks, morph = [], [], []
        self.controller_specs = list(specs)

        def add(pname, lo, hi, d, kind, node) -> int:
            names.append(pname)
            lower.append(lo)
            upper.append(hi)
            default.append(d)
            kinds.append((kind, node))
            return len(names) - 1

        for spec in specs:
            cname = controller_name(spec)
            first = len(names)
            if isinstance(spec, (FKSpec, TranslationSpec, ScaleSpec)):
                node = npos[spec.joint]
                is_fk, is_sc = isinstance(spec, FKSpec), isinstance(spec, ScaleSpec)
                targets, rows = (fk_nodes, fk_idx) if is_fk else (sc_nodes, sc_idx) if is_sc else (tr_nodes, tr_idx)
                if node in targets:
                    raise ConfigError(f"{source}: joint {spec.joint!r} has two {spec.type} controllers")
                idx = [-1, -1, -1]
                lims = spec.limits_deg if is_fk else spec.limits
                prefix = spec.name or spec.joint
                for k, axis in enumerate(spec.axes):
                    a = "xyz".index(axis)
                    if is_fk:
                        lo, hi = (math.radians(lims[k][0]), math.radians(lims[k][1])) if lims else (-4 * math.pi,
                                                                                                    4 * math.pi)
                        idx[a] = add(f"{prefix}.r{axis}", lo, hi, 0.0, "rad", node)
                    elif is_sc:  # a factor 1 + p of the rest scale, kept positive
                        lo, hi = (lims[k][0], lims[k][1]) if lims else (-0.99, math.inf)
                        idx[a] = add(f"{prefix}.s{axis}", lo, hi, 0.0, "scale", node)
                    else:
                        lo, hi = (lims[k][0], lims[k][1]) if lims else (-math.inf, math.inf)
                        idx[a] = add(f"{prefix}.t{axis}", lo, hi, 0.0, "length", node)
                targets.append(node)
                rows.append(idx)
            elif isinstance(spec, AggregateSpec):
                lo, hi = math.radians(spec.limits_deg[0]), math.radians(spec.limits_deg[1])
                p = add(spec.name, lo, hi, math.radians(spec.default), "rad", -1)
                axis = np.asarray(spec.axis, dtype=np.float64)
                axis = axis / np.linalg.norm(axis)
                nodes = [npos[j] for j in spec.joints]
                gains = np.array([axis * g for g in spec.joints.values()])
                agg.append((p, torch.as_tensor(nodes, dtype=torch.long), torch.tensor(gains)))
            elif isinstance(spec, IKSpec):
                a, b, c = (npos[j] for j in spec.joints)
                lo, hi = spec.limits if spec.limits else (-math.inf, math.inf)
                eff = [add(f"{spec.name}.{ax}", lo, hi, 0.0, "length", -1) for ax in "xyz"]
                pole = [add(f"{spec.name}.pole_{ax}", lo, hi, 0.0, "length", -1) for ax in "xyz"] if spec.pole \
                    else [-1, -1, -1]
                iks.append(build_ik(cname, (a, b, c), int(self.skeleton.parents[a]), eff, pole,
                                    [self._world_bind[self._node_of[k]] for k in (a, b, c)]))
            elif isinstance(spec, MorphSpec):
                wanted = spec.targets or self.mesh_targets[spec.node]
                for t in wanted:
                    m = self.morph_names.index((spec.node, t))
                    d = min(max(self._morph_defaults[m], spec.limits[0]), spec.limits[1])
                    p = add(f"{spec.node}.morph.{t}", spec.limits[0], spec.limits[1], d, "weight", -1)
                    morph.append((p, m))
            controllers[cname] = list(range(first, len(names)))
        if not names:
            raise ConfigError(f"{source}: the rig has no parameters (no controllers)")
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"{source}: parameter names {sorted(dup)} are used twice; rename a controller")
        n_p = len(names)
        pad = lambda idx: [[i if i >= 0 else n_p for i in row] for row in idx]  # noqa: E731 (P = the zero column)
        self.param_names = names
        self.controllers = controllers
        self._param_kinds = kinds
        self.param_units = [k for k, _ in kinds]
        self.lower = torch.tensor(lower, dtype=torch.float64)
        self.upper = torch.tensor(upper, dtype=torch.float64)
        self._default = torch.tensor(default, dtype=torch.float64)
        self._fk_nodes = torch.as_tensor(fk_nodes, dtype=torch.long)
        self._fk_idx = torch.as_tensor(pad(fk_idx), dtype=torch.long).reshape(-1, 3)
        self._tr_nodes = torch.as_tensor(tr_nodes, dtype=torch.long)
        self._tr_idx = torch.as_tensor(pad(tr_idx), dtype=torch.long).reshape(-1, 3)
        self._sc_nodes = torch.as_tensor(sc_nodes, dtype=torch.long)
        self._sc_idx = torch.as_tensor(pad(sc_idx), dtype=torch.long).reshape(-1, 3)
        self._agg = agg
        self._iks = iks
        for ik in iks:
            ik.effector = torch.as_tensor([i if i >= 0 else n_p for i in ik.effector.tolist()])
            ik.pole_idx = torch.as_tensor([i if i >= 0 else n_p for i in ik.pole_idx.tolist()])
        self._morph_param = torch.as_tensor([p for p, _ in morph], dtype=torch.long)
        self._morph_row = torch.as_tensor([m for _, m in morph], dtype=torch.long)

    def _fixed_bones(self) -> torch.Tensor:
        """``(K, 2)`` joint index pairs (parent, child) whose length no parameter changes: the bones the
        recovery's Eu keeps. A bone's length changes with a translation of the child or of a node
        between the two, a rotation of a node between them, or a scale of the parent, a node
        between them, or any ancestor."""
        pos = self._pos
        parents = self.skeleton.parents.tolist()
        moved_t = set(self._tr_nodes.tolist())
        moved_r = set(self._fk_nodes.tolist()) - set(self._joint_pos.tolist())
        scaled = set(self._sc_nodes.tolist())
        keep = []
        for p, c in self._all_bones:
            kp, k = pos[p], pos[c]
            between = []
            while k != kp:
                between.append(k)
                k = parents[k]
            above, k = [], kp
            while k >= 0:
                above.append(k)
                k = parents[k]
            if not (moved_t & set(between) or moved_r & set(between[1:]) or scaled & set(between[1:] + above)):
                keep.append((self._jindex[p], self._jindex[c]))
        return torch.as_tensor(keep, dtype=torch.long).reshape(-1, 2)
