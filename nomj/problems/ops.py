"""Array backends that let one definition of dynamics, barriers and costs serve torch and casadi.

Every formula in :mod:`nomj.problems` is written once against the small interface below and
evaluated either on batched torch tensors (training, operators, the MuJoCo tracker) or on casadi
symbols (the NLP baselines). Two layout conventions make that possible:

* **states and controls** are vectors whose last axis is the component axis. ``split`` turns
  one into a list of components and ``stack`` does the reverse. In torch a component has shape
  ``(batch, time)``; in casadi it is a scalar symbol.
* **obstacle items** (bumps, walls) live on a trailing *item axis*. ``points`` lifts state
  components so that they broadcast against item parameters, and ``sum_items`` reduces over
  items. In torch item parameters have shape ``(batch, 1, n_items)`` and points
  ``(batch, time, 1)``; in casadi item parameters are ``(n_items, 1)`` columns and points are
  scalars.
"""

from __future__ import annotations

import math
import sys

import casadi as ca
import numpy as np


def is_tensor(x) -> bool:
    """``isinstance(x, torch.Tensor)`` without importing torch: a process that never imported it
    has no tensors (the problems, the sampler and the numpy fast paths run without torch, so a
    CLI command or a sweep's main process that needs no network never pays its ~2 s import)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def _torch():
    import torch

    return torch


class TorchOps:
    """Batched, differentiable evaluation on torch tensors (torch imported at the first call: a
    tensor exists only once it has been)."""

    name = "torch"
    pi = math.pi

    @staticmethod
    def sin(x):
        return _torch().sin(x)

    @staticmethod
    def cos(x):
        return _torch().cos(x)

    @staticmethod
    def exp(x):
        return _torch().exp(x)

    @staticmethod
    def tanh(x):
        return _torch().tanh(x)

    @staticmethod
    def sqrt(x):
        return _torch().sqrt(x)

    @staticmethod
    def abs(x):
        return _torch().abs(x)

    @staticmethod
    def split(x):
        return list(x.unbind(-1))

    @staticmethod
    def stack(components):
        return _torch().stack(list(components), dim=-1)

    @staticmethod
    def points(x):
        """State components lifted to broadcast against items: each ``(..., time, 1)``."""
        return [c.unsqueeze(-1) for c in x.unbind(-1)]

    @staticmethod
    def item(param, component=None):
        """Item parameter ``(batch, n_items[, dim])`` -> ``(batch, 1, n_items)``."""
        p = param if component is None else param[..., component]
        return p.unsqueeze(-2)

    @staticmethod
    def sum_items(e):
        return e.sum(-1)

    @staticmethod
    def time_point(t):
        return t.unsqueeze(-1)

    @staticmethod
    def cat(tensors, dim=0):
        return _torch().cat(tensors, dim)

    @staticmethod
    def cumsum(x, dim):
        return _torch().cumsum(x, dim)

    @staticmethod
    def relu(x):
        return _torch().clamp_min(x, 0.0)

    @staticmethod
    def logsumexp_items(z):
        return _torch().logsumexp(z, -1)

    @staticmethod
    def lift(x):
        """A per-point value lifted to broadcast against items (``(..., time)`` -> ``(..., time, 1)``)."""
        return x.unsqueeze(-1)


# TorchOps, NumpyOps and CasadiOps are intentional twins: the same interface, method for method,
# on torch tensors, numpy arrays and casadi symbols; their repeated shape is the price of one
# definition of every dynamics and cost (numpy: the batch-1 fast path of nomj.fastpath).
class NumpyOps:
    """Batched evaluation on numpy arrays (same layout as :class:`TorchOps`, no autograd)."""

    name = "numpy"
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    exp = staticmethod(np.exp)
    tanh = staticmethod(np.tanh)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    pi = math.pi

    @staticmethod
    def split(x):
        return [x[..., i] for i in range(x.shape[-1])]

    @staticmethod
    def stack(components):
        return np.stack(list(components), axis=-1)

    @staticmethod
    def points(x):
        return [x[..., i, None] for i in range(x.shape[-1])]

    @staticmethod
    def item(param, component=None):
        p = param if component is None else param[..., component]
        return p[..., None, :]

    @staticmethod
    def sum_items(e):
        return e.sum(-1)

    @staticmethod
    def time_point(t):
        return t[..., None]

    @staticmethod
    def cat(parts, dim):
        return np.concatenate(parts, axis=dim)

    @staticmethod
    def cumsum(x, dim):
        return np.cumsum(x, axis=dim)

    @staticmethod
    def relu(x):
        return np.maximum(x, 0.0)

    @staticmethod
    def logsumexp_items(z):
        m = z.max(-1, keepdims=True)
        return (m + np.log(np.exp(z - m).sum(-1, keepdims=True)))[..., 0]

    @staticmethod
    def lift(x):
        return x[..., None]


class CasadiOps:
    """Symbolic evaluation on casadi SX/MX expressions (one task, one time point)."""

    name = "casadi"
    sin = staticmethod(ca.sin)
    cos = staticmethod(ca.cos)
    exp = staticmethod(ca.exp)
    tanh = staticmethod(ca.tanh)
    sqrt = staticmethod(ca.sqrt)
    abs = staticmethod(ca.fabs)
    pi = math.pi

    @staticmethod
    def split(x):
        return [x[i] for i in range(x.shape[0])]

    @staticmethod
    def stack(components):
        return ca.vertcat(*components)

    @staticmethod
    def points(x):
        return [x[i] for i in range(x.shape[0])]

    @staticmethod
    def item(param, component=None):
        """Item parameter ``(n_items, dim)`` or ``(n_items, 1)`` -> ``(n_items, 1)`` column."""
        return param if component is None else param[:, component]

    @staticmethod
    def sum_items(e):
        return ca.sum1(e)

    @staticmethod
    def time_point(t):
        return t

    @staticmethod
    def relu(x):
        return ca.fmax(x, 0.0)

    @staticmethod
    def logsumexp_items(z):
        return ca.logsumexp(z)

    @staticmethod
    def lift(x):
        return x


def ops_for(x):
    """The backend matching an array or symbol."""
    if is_tensor(x):
        return TorchOps
    if isinstance(x, np.ndarray):
        return NumpyOps
    if isinstance(x, (ca.SX, ca.MX, ca.DM)):
        return CasadiOps
    raise TypeError(f"no nomj backend for {type(x).__name__}; expected torch.Tensor, numpy.ndarray or casadi SX/MX")
