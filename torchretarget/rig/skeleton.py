"""A node hierarchy with rest transforms and batched forward kinematics.

Nodes are stored parents-before-children; forward kinematics runs one batched matrix product per
depth level (not per node), so a 20-joint humanoid costs about ten small ``bmm`` calls.

Convention: local transforms map a node's frame to its parent's, ``T @ R @ S`` as in glTF; world
transforms are ``(B, N, 3, 3)`` linear parts (rotation times scale) and ``(B, N, 3)`` translations,
in file units, right-handed, y up.
"""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import torch

from ..core.errors import InputError


class Skeleton:
    """Node hierarchy for forward kinematics.

    Args:
        names: ``N`` unique node names.
        parents: ``N`` parent indices (-1 for roots), each parent before its children.
        rest_translation: ``(N, 3)`` local rest translations.
        rest_rotation: ``(N, 3, 3)`` local rest rotations.
        rest_scale: ``(N, 3)`` local rest scales (an animated scale rides in the local "rotation" as a
            factor of these: see ``Rig._pose``).
    """

    def __init__(self, names: Sequence[str], parents: Sequence[int], rest_translation: torch.Tensor,
                 rest_rotation: torch.Tensor, rest_scale: torch.Tensor):
        n = len(names)
        if len(parents) != n or rest_translation.shape != (n, 3) or rest_rotation.shape != (n, 3, 3) \
                or rest_scale.shape != (n, 3):
            raise InputError(f"skeleton: expected {n} parents, (N,3) translations, (N,3,3) rotations and (N,3) "
                             f"scales, got {len(parents)}, {tuple(rest_translation.shape)}, "
                             f"{tuple(rest_rotation.shape)}, {tuple(rest_scale.shape)}")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise InputError(f"skeleton: node {names[i]!r} has parent index {p}; parents must come first")
        self.names: List[str] = list(names)
        self.parents = torch.as_tensor(list(parents), dtype=torch.long)
        self.rest_translation = rest_translation
        self.rest_rotation = rest_rotation
        self.rest_scale = rest_scale
        depth = [0] * n
        for i, p in enumerate(parents):
            depth[i] = 0 if p < 0 else depth[p] + 1
        self.depth = depth
        levels: List[List[int]] = [[] for _ in range(max(depth) + 1 if n else 0)]
        for i, d in enumerate(depth):
            levels[d].append(i)
        # per level: the node indices, and the position of each node's parent within the previous level
        self._levels: List[Tuple[torch.Tensor, torch.Tensor]] = []
        for d, nodes in enumerate(levels):
            prev = {node: k for k, node in enumerate(levels[d - 1])} if d else {}
            pos = [prev[parents[i]] for i in nodes] if d else []
            self._levels.append((torch.as_tensor(nodes, dtype=torch.long), torch.as_tensor(pos, dtype=torch.long)))
        order = [i for nodes in levels for i in nodes]
        self._inverse = torch.empty(n, dtype=torch.long)
        self._inverse[torch.as_tensor(order, dtype=torch.long)] = torch.arange(n)
        # pointer jumping: after step k every node holds the product of its 2^k nearest ancestors'
        # transforms, so ceil(log2(depth + 1)) batched products give all world transforms (index n is
        # the identity that roots point to)
        ptr = [p if p >= 0 else n for p in parents] + [n]
        self._jumps: List[torch.Tensor] = []
        while any(q != n for q in ptr[:n]):
            self._jumps.append(torch.as_tensor(ptr, dtype=torch.long))
            ptr = [ptr[q] for q in ptr]

    def __len__(self) -> int:
        return len(self.names)

    def nearest_in(self, name: str, names) -> Optional[str]:
        """``name`` or its nearest ancestor whose name is in ``names``; None when none is."""
        parents = self.parents.tolist()
        k = self.names.index(name)
        while k >= 0:
            if self.names[k] in names:
                return self.names[k]
            k = parents[k]
        return None

    def to(self, dtype=None, device=None) -> "Skeleton":
        for k in ("rest_translation", "rest_rotation", "rest_scale"):
            setattr(self, k, getattr(self, k).to(dtype=dtype or getattr(self, k).dtype, device=device))
        return self

    def forward_kinematics(self, local_rotation: torch.Tensor, local_translation: torch.Tensor
                           ) -> Tuple[torch.Tensor, torch.Tensor]:
        """World transforms from local linear parts (times the rest scales) and translations.

        Args:
            local_rotation: ``(B, N, 3, 3)`` local rotations.
            local_translation: ``(B, N, 3)`` local translations.

        Returns:
            ``(linear (B, N, 3, 3), translation (B, N, 3))`` world transforms.

        Convention: ``world = parent_world @ [R S | t]``, column vectors.
        """
        b, n = local_rotation.shape[:2]
        lin_local = local_rotation * self.rest_scale[None, :, None, :]
        m = torch.cat([lin_local, local_translation[..., None]], -1)  # (B, N, 3, 4)
        bottom = m.new_zeros(b, n + 1, 1, 4)
        bottom[..., 3] = 1.0
        eye = torch.eye(3, 4, dtype=m.dtype, device=m.device).expand(b, 1, 3, 4)
        w = torch.cat([torch.cat([m, eye], 1), bottom], 2)  # (B, N + 1, 4, 4), last = identity
        for ptr in self._jumps:
            w = w[:, ptr] @ w
        return w[:, :n, :3, :3], w[:, :n, :3, 3]

    def forward_kinematics_levels(self, local_rotation: torch.Tensor, local_translation: torch.Tensor
                                  ) -> Tuple[torch.Tensor, torch.Tensor]:
        """The same as :meth:`forward_kinematics`, one product per depth level (a reference)."""
        lin_local = local_rotation * self.rest_scale[None, :, None, :]
        lins, trs = [], []
        for d, (nodes, pos) in enumerate(self._levels):
            ll, lt = lin_local[:, nodes], local_translation[:, nodes]
            if d == 0:
                lin, tr = ll, lt
            else:
                plin, ptr = lins[-1][:, pos], trs[-1][:, pos]
                lin = plin @ ll
                tr = (plin @ lt[..., None])[..., 0] + ptr
            lins.append(lin)
            trs.append(tr)
        lin = torch.cat(lins, 1)[:, self._inverse]
        tr = torch.cat(trs, 1)[:, self._inverse]
        return lin, tr
