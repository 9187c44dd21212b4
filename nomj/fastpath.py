"""The batch-1 fast path: a DeepSets operator's forward pass in numpy, straight from a task.

At batch 1 a DeepSets operator is a handful of matrix-vector products; PyTorch spends most of
the time around them (dispatch, autograd bookkeeping, building tensors from the task), even
traced and frozen. :class:`NumpyDeepSets` holds the trained weights as contiguous float32 numpy
arrays and evaluates the same network (same ReLU MLPs, masked mean, softplus T, tanh bound,
time scaling) on the family's features computed from numpy arrays (``Problem.features`` is one
definition for both). Outputs agree with the torch module to float32 rounding (tested).

Measured side by side by ``nomj bench latency`` (batch 1, end to end from a task, same tasks):
the choice between eager torch, the frozen TorchScript trace and this path is made there, not
here; :class:`nomj.planners.OperatorPlanner` uses this path for DeepSets operators in grid mode.
"""

from __future__ import annotations

import numpy as np
import torch


def _linears(seq: torch.nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    return [
        (
            m.weight.detach().double().numpy().T.astype(np.float32).copy(),
            m.bias.detach().double().numpy().astype(np.float32),
        )
        for m in seq
        if isinstance(m, torch.nn.Linear)
    ]


def _mlp(x: np.ndarray, layers, final_relu: bool) -> np.ndarray:
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = x @ w
        x += b
        if i < last or final_relu:
            np.maximum(x, 0.0, out=x)
    return x


class NumpyDeepSets:
    """:class:`nomj.operators.DeepSetsOperator` (``time_mode="grid"``) evaluated in numpy float32."""

    def __init__(self, operator):
        from .operators import DeepSetsOperator

        if not isinstance(operator, DeepSetsOperator) or operator.time_mode != "grid":
            raise ValueError("operator: the numpy fast path takes a DeepSetsOperator with time_mode='grid'")
        op = operator
        self.g2 = _linears(op.g2) if op.use_encoder else None
        self.g1 = _linears(op.g1)
        self.n_steps, self.nu, self.out_scale = op.n_steps, op.nu, float(op.out_scale)
        self.free_time, self.t_min = op.free_time, float(op.t_min)
        self.u_bound, self.time_scaled = float(op.u_bound), op.time_scaled

    def __call__(self, tokens: np.ndarray, mask: np.ndarray, glob: np.ndarray):
        """``(u (B, N, nu), T (B,) or None)`` from features (float32 arrays)."""
        parts = [glob]
        if self.g2 is not None:
            h = _mlp(tokens, self.g2, final_relu=True)
            m = mask[..., None]
            parts.append((h * m).sum(1) / np.maximum(m.sum(1), 1.0))
        out = _mlp(np.concatenate(parts, -1), self.g1, final_relu=False)
        T = None
        if self.free_time:
            z = out[:, -1] + 1.0
            T = np.logaddexp(0.0, z) + self.t_min  # softplus
            out = out[:, :-1]
        u = self.out_scale * out.reshape(-1, self.n_steps, self.nu)
        if self.u_bound:
            u = self.u_bound * np.tanh(u / self.u_bound)
        if self.time_scaled:
            Tc = T[:, None]
            u = np.stack([u[..., 0] / Tc, u[..., 1] / Tc**2], -1)
        return u, T


def numpy_features(problem, task=None, arrays: dict | None = None):
    """The family's operator features of one task (or of its ``problem.arrays``), float32 numpy."""
    arrays = problem.arrays([task]) if arrays is None else arrays
    return problem.features({k: v.astype(np.float32) for k, v in arrays.items()})
