"""Any rig evaluator as a rig: a Python callable, with finite-difference gradients.

This is how the thesis drove Maya: the rig is a black box ``params -> mesh``. Wrap a Maya or
Blender evaluator, a subprocess, or a numpy function, and :func:`torchretarget.recover_rig_params`
works with it unchanged. Gradients come from central (or forward) differences evaluated in the
backward pass, only for the parameters being solved for; with ``batched=True`` the whole stencil
goes to the callable in one call.

Convention: whatever the callable uses; the recovery assumes file units and radians like :class:`Rig`.
"""
from __future__ import annotations

import math
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import torch

from ..core.checks import as_tensor, check_finite
from ..core.errors import InputError
from .rig import RigBase, RigOutput


class BlackBoxRig(RigBase):
    """A rig given by a callable, differentiable through finite differences.

    Args:
        fn: ``params (P,) -> (vertices (V, 3), joints (J, 3))`` (arrays or tensors); with
            ``batched=True``, ``(B, P) -> ((B, V, 3), (B, J, 3))``.
        param_names: ``P`` names.
        default_params: ``(P,)`` rest values (default zeros).
        lower, upper: ``(P,)`` bounds (default unbounded).
        batched: whether ``fn`` takes a batch.
        step: finite-difference step in units of ``param_scale``.
        scheme: ``"central"`` (2 evaluations per parameter, O(h^2)) or ``"forward"`` (1, O(h)).
        param_scale: ``(P,)`` typical size of each parameter (default ones).
        bone_pairs: ``(K, 2)`` joint pairs for bone lengths (default none).
        controllers: controller name -> parameter indices, for ``solve`` by controller name.
        max_batch: largest batch handed to a batched ``fn``.
        dtype: float type of the returned tensors.

    Raises:
        InputError: mismatched sizes, or the callable returns wrong shapes or non-finite values.
    """

    def __init__(self, fn: Callable, param_names: Sequence[str], default_params=None, lower=None, upper=None, *,
                 batched: bool = False, step: float = 1e-4, scheme: str = "central", param_scale=None,
                 bone_pairs=None, controllers: Optional[Dict[str, List[int]]] = None, max_batch: int = 256,
                 dtype: torch.dtype = torch.float64):
        if not callable(fn):
            raise InputError(f"fn: expected a callable, got {type(fn).__name__}")
        self.param_names = list(param_names)
        p = len(self.param_names)
        if p == 0:
            raise InputError("param_names: expected at least one parameter")
        if scheme not in ("central", "forward"):
            raise InputError(f"scheme: expected 'central' or 'forward', got {scheme!r}")
        if not (isinstance(step, (int, float)) and step > 0 and math.isfinite(step)):
            raise InputError(f"step: expected a positive number, got {step!r}")

        def vec(x, name, fill):
            if x is None:
                return torch.full((p,), fill, dtype=dtype)
            t = as_tensor(x, name, dtype=dtype).reshape(-1)
            if t.shape != (p,):
                raise InputError(f"{name}: expected {p} values (one per parameter), got {tuple(t.shape)}")
            return t

        self._default = vec(default_params, "default_params", 0.0)
        check_finite(self._default, "default_params")
        self.lower = vec(lower, "lower", -math.inf)
        self.upper = vec(upper, "upper", math.inf)
        if bool((self.lower > self.upper).any()):
            raise InputError("lower, upper: expected lower <= upper for every parameter")
        self.param_scale = vec(param_scale, "param_scale", 1.0)
        self.fn, self.batched, self.step, self.scheme, self.max_batch = fn, batched, float(step), scheme, max_batch
        self.controllers = dict(controllers or {})
        self.evaluations = 0  # calls' parameter vectors evaluated so far (for benchmarks)
        self._dtype = dtype
        out = self._evaluate(self._default[None])
        self.n_vertices, self.n_joints = out[0].shape[1], out[1].shape[1]
        v0 = out[0][0]
        self.diagonal = float((v0.max(0).values - v0.min(0).values).norm()) if self.n_vertices else 0.0
        if not self.diagonal > 0:
            raise InputError("fn: the default parameters give a mesh with a zero-size bounding box")
        self.bone_pairs = torch.zeros((0, 2), dtype=torch.long) if bone_pairs is None else \
            torch.as_tensor(bone_pairs, dtype=torch.long).reshape(-1, 2)
        if len(self.bone_pairs) and (self.bone_pairs.min() < 0 or self.bone_pairs.max() >= self.n_joints):
            raise InputError(f"bone_pairs: expected joint indices in 0..{self.n_joints - 1}")

    @property
    def dtype(self) -> torch.dtype:
        return self._dtype

    def _evaluate(self, p: torch.Tensor):
        """Call ``fn`` on a ``(B, P)`` batch; returns ``(B, V, 3)`` and ``(B, J, 3)`` tensors."""
        arr = p.detach().cpu().numpy().astype(np.float64)
        self.evaluations += arr.shape[0]
        if self.batched:
            vs, js = [], []
            for i in range(0, arr.shape[0], self.max_batch):
                v, j = self.fn(arr[i:i + self.max_batch])
                vs.append(as_tensor(v, "fn vertices", dtype=self._dtype))
                js.append(as_tensor(j, "fn joints", dtype=self._dtype))
            v, j = torch.cat(vs), torch.cat(js)
        else:
            outs = [self.fn(row) for row in arr]
            v = torch.stack([as_tensor(o[0], "fn vertices", dtype=self._dtype) for o in outs])
            j = torch.stack([as_tensor(o[1], "fn joints", dtype=self._dtype) for o in outs])
        if v.dim() != 3 or v.shape[0] != arr.shape[0] or v.shape[2] != 3 or j.dim() != 3 or j.shape[2] != 3:
            raise InputError(f"fn: expected vertices (B, V, 3) and joints (B, J, 3) for {arr.shape[0]} parameter "
                             f"vectors, got {tuple(v.shape)} and {tuple(j.shape)}")
        if hasattr(self, "n_vertices") and (v.shape[1] != self.n_vertices or j.shape[1] != self.n_joints):
            raise InputError(f"fn: returned {v.shape[1]} vertices and {j.shape[1]} joints, earlier calls returned "
                             f"{self.n_vertices} and {self.n_joints}")
        check_finite(v, "fn vertices")
        check_finite(j, "fn joints")
        return v, j

    def forward(self, params, active=None) -> RigOutput:
        """Evaluate the callable; differentiable by finite differences.

        Args:
            params: ``(P,)`` or ``(B, P)``.
            active: indices of the parameters whose derivatives are needed (default all); the
                others get zero gradient, which saves their stencil evaluations.

        Returns:
            :class:`RigOutput` ``vertices (B, V, 3)``, ``joints (B, J, 3)``.
        """
        p, _ = self.check_params(params)
        idx = (torch.arange(self.n_params, device=p.device) if active is None
               else torch.as_tensor(active, dtype=torch.long, device=p.device).reshape(-1))
        v, j = _FiniteDifference.apply(p, self, idx)
        return RigOutput(v, j)

    def jacobian(self, params: torch.Tensor, active: torch.Tensor, base=None):
        """Finite-difference Jacobians ``(B, A, V, 3)`` and ``(B, A, J, 3)`` for the ``A`` active parameters."""
        b, a = params.shape[0], len(active)
        h = (self.step * self.param_scale[active]).to(params.dtype)
        stencil = params[:, None, :].repeat(1, a, 1)
        ar = torch.arange(a, device=params.device)
        plus = stencil.clone()
        plus[:, ar, active] += h
        if self.scheme == "central":
            minus = stencil.clone()
            minus[:, ar, active] -= h
            v, j = self._evaluate(torch.cat([plus.reshape(-1, self.n_params), minus.reshape(-1, self.n_params)]))
            n = b * a
            dv = (v[:n] - v[n:]).reshape(b, a, -1, 3) / (2 * h)[None, :, None, None]
            dj = (j[:n] - j[n:]).reshape(b, a, -1, 3) / (2 * h)[None, :, None, None]
        else:
            v, j = self._evaluate(plus.reshape(-1, self.n_params))
            bv, bj = base if base is not None else self._evaluate(params)
            dv = (v.reshape(b, a, -1, 3) - bv[:, None]) / h[None, :, None, None]
            dj = (j.reshape(b, a, -1, 3) - bj[:, None]) / h[None, :, None, None]
        return dv, dj


class _FiniteDifference(torch.autograd.Function):
    @staticmethod
    def forward(ctx, params, rig, active):
        v, j = rig._evaluate(params)
        ctx.rig, ctx.active = rig, active
        ctx.save_for_backward(params, v, j)
        return v.to(params.dtype), j.to(params.dtype)

    @staticmethod
    def backward(ctx, gv, gj):
        params, v, j = ctx.saved_tensors
        rig, active = ctx.rig, ctx.active
        grad = torch.zeros_like(params)
        if len(active):
            dv, dj = rig.jacobian(params, active, base=(v, j))
            g = (dv * gv[:, None].to(dv.dtype)).sum((2, 3)) + (dj * gj[:, None].to(dj.dtype)).sum((2, 3))
            grad[:, active] = g.to(params.dtype)
        return grad, None, None
