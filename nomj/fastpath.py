"""The batch-1 fast path: a DeepSets operator's forward pass in numpy, straight from a task.

At batch 1 a DeepSets operator is a handful of matrix-vector products; PyTorch spends most of
the time around them (dispatch, autograd bookkeeping, building tensors from the task), even
traced and frozen. :class:`NumpyDeepSets` holds the trained weights as contiguous float32 numpy
arrays and evaluates the same network (same ReLU MLPs, masked mean, softplus T, tanh bound,
time scaling) on the family's features computed from numpy arrays (``Problem.features`` is one
definition for both). Outputs agree with the torch module to float32 rounding (tested).

Measured side by side by ``nomj bench latency`` (batch 1, end to end from a task, same tasks):
the choice between eager torch, the frozen TorchScript trace and this path is made there, not
here; :class:`nomj.planners.OperatorPlanner` takes :func:`fast_deepsets`: :class:`OnnxDeepSets`
(onnxruntime, one thread) for the larger DeepSets operators, this numpy path for the small ones.
"""

from __future__ import annotations

import numpy as np

# torch is imported where a module is read (a planner built from a checkpoint's arrays never needs it)


def _linears(seq: torch.nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:  # noqa: F821
    import torch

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
    """:class:`nomj.operators.DeepSetsOperator` (``time_mode="grid"``) evaluated in numpy float32:
    from the module, or from a checkpoint's arrays without torch (:meth:`from_state`)."""

    #: ``DeepSetsOperator``'s defaults of the arguments read here (a checkpoint's spec may omit
    #: them; tests/test_fastcost.py holds them to the class's signature)
    DEFAULTS = {
        "enc_layers": 2,
        "time_mode": "query",
        "out_scale": 1.0,
        "free_time": False,
        "t_min": 0.05,
        "u_bound": 0.0,
        "time_scaled": False,
    }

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

    @classmethod
    def from_state(cls, spec: dict, state: dict, where: str = "checkpoint") -> NumpyDeepSets | None:
        """The network of an operator spec (``OperatorBase.spec()``) and its state dict of arrays
        (:func:`nomj.checkpoint_arrays.read_checkpoint`): the same float32 weights as from the module,
        bit for bit (tested). None for any operator but a DeepSets one in grid mode; a ``ValueError``
        naming ``where`` when the weights do not fit the spec."""
        kw = {**cls.DEFAULTS, **spec.get("kwargs", {})}
        if spec.get("class") != "DeepSetsOperator" or kw["time_mode"] != "grid":
            return None
        net = cls.__new__(cls)

        def layers(prefix):
            idx = sorted(int(k.split(".")[1]) for k in state if k.startswith(prefix + ".") and k.endswith(".weight"))
            return [
                (
                    np.asarray(state[f"{prefix}.{i}.weight"], np.float64).T.astype(np.float32).copy(),
                    np.asarray(state[f"{prefix}.{i}.bias"], np.float64).astype(np.float32),
                )
                for i in idx
            ]

        use_encoder = kw["enc_layers"] > 0 and kw["token_dim"] > 0
        net.g2 = layers("g2") if use_encoder else None
        net.g1 = layers("g1")
        net.n_steps, net.nu, net.out_scale = int(kw["n_steps"]), int(kw["nu"]), float(kw["out_scale"])
        net.free_time, net.t_min = bool(kw["free_time"]), float(kw["t_min"])
        net.u_bound, net.time_scaled = float(kw["u_bound"]), bool(kw["time_scaled"])
        pooled = net.g2[-1][0].shape[1] if net.g2 else 0
        want_out = net.nu * net.n_steps + (1 if net.free_time else 0)

        def chained(ls):  # each layer takes what the one before gives, its bias as wide as its output
            return all(a[0].shape[1] == b[0].shape[0] for a, b in zip(ls, ls[1:])) and all(
                w.shape[1:] == b.shape for w, b in ls
            )

        fits = (
            bool(net.g1)
            and chained(net.g1)
            and (not net.g2 or (len(net.g2) == kw["enc_layers"] and chained(net.g2)))
            and (not net.g2 or net.g2[0][0].shape[0] == kw["token_dim"])
            and net.g1[0][0].shape[0] == kw["global_dim"] + pooled
            and net.g1[-1][0].shape[1] == want_out
        )
        if not fits:
            raise ValueError(f"{where}: its weights do not fit its operator config ({spec.get('class')})")
        return net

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


def _layer_norm(x: np.ndarray, ln) -> np.ndarray:
    """LayerNorm over the last axis; the means as matrix products (faster than numpy's reductions here)."""
    avg = np.full((x.shape[-1], 1), 1.0 / x.shape[-1], np.float32)
    xc = x - x @ avg
    xc *= ln[0] / np.sqrt((xc * xc) @ avg + np.float32(ln[2]))
    xc += ln[1]
    return xc


def _norm(m: torch.nn.LayerNorm):  # noqa: F821
    return (m.weight.detach().numpy().astype(np.float32), m.bias.detach().numpy().astype(np.float32), float(m.eps))


def _lin(m: torch.nn.Linear):  # noqa: F821
    import torch

    return _linears(torch.nn.Sequential(m))[0]


class NumpyMazeRoute:
    """:class:`nomj.operators.MazeRouteOperator` evaluated in numpy float32 (the same attention
    blocks, written as in :class:`nomj.operators.AttentionBlock`, and the same re-timing)."""

    def __init__(self, operator):
        from .operators import MazeRouteOperator

        if not isinstance(operator, MazeRouteOperator):
            raise ValueError("operator: NumpyMazeRoute takes a MazeRouteOperator")
        op = operator
        self.knots, self.n_steps, self.horizon, self.point_dim = op.knots, op.n_steps, op.horizon, op.point_dim
        self.walls, self.points = _linears(op.walls), _linears(op.points)
        self.freqs = op.time.freqs.detach().numpy().astype(np.float32)
        self.blocks = [
            dict(
                heads=b.heads,
                q=_lin(b.q),
                kv=_lin(b.kv),
                o=_lin(b.o),
                n1=_norm(b.norm1),
                n2=_norm(b.norm2),
                ff=_linears(b.ff),
            )
            for b in op.blocks
        ]
        self.head = _lin(op.head)
        K1 = self.knots + 1
        tau = (np.arange(K1, dtype=np.float32) / self.knots)[:, None] * self.freqs
        self.gamma = np.concatenate([np.cos(tau), np.sin(tau)], -1).astype(np.float32)
        self.moves = (np.arange(K1) > 0).astype(np.float32)[None, :, None]
        self.tk = np.arange(self.n_steps + 1) * (self.knots / self.n_steps)
        self.k_grid = np.arange(self.knots + 1, dtype=np.float64)

    @staticmethod
    def _block(q, memory, pad, b):
        B, N, d = q.shape
        H = b["heads"]
        Q = (q @ b["q"][0] + b["q"][1]).reshape(B, N, H, d // H).transpose(0, 2, 1, 3)
        kv = (memory @ b["kv"][0] + b["kv"][1]).reshape(B, memory.shape[1], 2, H, d // H).transpose(2, 0, 3, 1, 4)
        logits = Q @ kv[0].transpose(0, 1, 3, 2)
        logits *= np.float32(1.0 / np.sqrt(d // H))
        logits += pad[:, None, None, :]  # 0 or -inf
        # softmax, shifted by the largest logit of all (one reduction, not one per row): every row
        # keeps an entry >= exp(-87) unless its logits trail the largest by more (then per row)
        ones = np.ones((logits.shape[-1], 1), np.float32)
        att = np.exp(logits - logits.max())
        total = att @ ones
        if not total.all():
            att = np.exp(logits - logits.max(-1, keepdims=True))
            total = att @ ones
        att /= total
        out = (att @ kv[1]).transpose(0, 2, 1, 3).reshape(B, N, d)
        q = _layer_norm(q + out @ b["o"][0] + b["o"][1], b["n1"])
        return _layer_norm(q + _mlp(q, b["ff"], final_relu=False), b["n2"])

    def __call__(self, tokens: np.ndarray, mask: np.ndarray, glob: np.ndarray):
        """``(u (B, N, 2), None)`` from features (float32 arrays)."""
        B, K1 = glob.shape[0], self.knots + 1
        r = glob[:, glob.shape[1] - K1 * self.point_dim :].reshape(B, K1, self.point_dim)
        pts = r[..., :2]
        d = pts[:, 1:] - pts[:, :-1]
        tangent = np.concatenate([d[:, :1], 0.5 * (d[:, 1:] + d[:, :-1]), d[:, -1:]], 1) * self.knots
        gamma = np.broadcast_to(self.gamma, (B, K1, self.gamma.shape[1]))
        q = _mlp(np.concatenate([r, tangent, gamma], -1).astype(np.float32), self.points, final_relu=True)
        w = _mlp(tokens.astype(np.float32), self.walls, final_relu=True)
        pad = np.concatenate([np.zeros((B, K1), np.float32), np.where(mask > 0, 0.0, -np.inf).astype(np.float32)], 1)
        for b in self.blocks:
            q = self._block(q, np.concatenate([q, w], 1), pad, b)
        out = q @ self.head[0] + self.head[1]
        moved = (pts + out[..., :2] * self.moves).astype(np.float64)
        rate = np.logaddexp(0.0, out[:, : self.knots, 2].astype(np.float64) + np.log(np.e - 1.0))
        states = self._retime(moved, rate)
        return ((states[:, 1:] - states[:, :-1]) * (self.n_steps / self.horizon)).astype(np.float32), None

    def _retime(self, p, rate):
        """:meth:`MazeRouteOperator._retime` with ``np.interp``: the arc-length fraction F(t) is the
        piecewise-linear interpolant of the cumulative shares, the points the polyline's at ``S·F``."""
        length = np.sqrt((np.diff(p, axis=1) ** 2).sum(-1) + 1e-12)
        cum = np.zeros((len(p), self.knots + 1))
        np.cumsum(length, 1, out=cum[:, 1:])
        cshare = np.zeros_like(cum)
        np.cumsum(rate, 1, out=cshare[:, 1:])
        out = np.empty((len(p), self.n_steps + 1, 2))
        for i in range(len(p)):  # one polyline per plan
            arc = cum[i, -1] * np.interp(self.tk, self.k_grid, cshare[i] / cshare[i, -1])
            out[i, :, 0] = np.interp(arc, cum[i], p[i, :, 0])
            out[i, :, 1] = np.interp(arc, cum[i], p[i, :, 1])
        return out


class OnnxDeepSets:
    """:class:`nomj.operators.DeepSetsOperator` exported to ONNX and run by onnxruntime (one thread).

    The same call as :class:`NumpyDeepSets` (features in, ``(u, T)`` out). At batch 1 a numpy
    forward pass is a dozen small matrix products, each paying numpy's dispatch; onnxruntime runs
    the whole graph in one call (fused, no Python between the layers). Measured side by side by
    ``nomj bench latency`` (the choice is made there; outputs agree with torch to float32
    rounding, tested). The graph is exported once per operator (its weights hash and architecture)
    and kept under ``$NOMJ_CACHE/onnx`` (default ``runs/cache/onnx``); where that cannot be written it
    lives in memory only.
    """

    input_names = ("tok", "mask", "glob")

    def __init__(self, operator, threads: int = 1):
        import onnxruntime as ort

        from .operators import DeepSetsOperator

        if not isinstance(operator, DeepSetsOperator) or operator.time_mode != "grid":
            raise ValueError("operator: the ONNX fast path takes a DeepSetsOperator with time_mode='grid'")
        self.free_time = operator.free_time
        model = self._export(operator)
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = threads, threads
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3
        self.session = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
        self._run = self.session.run
        # an input the graph does not use (tokens, without an encoder) is dropped by the export
        self._feeds = tuple(
            i for i, n in enumerate(self.input_names) if n in {x.name for x in self.session.get_inputs()}
        )

    @staticmethod
    def _key(operator) -> str:
        import hashlib

        from .training import weights_hash

        arch = repr(operator).encode() + repr((operator.n_steps, operator.nu, operator.free_time)).encode()
        return hashlib.sha256(weights_hash(operator.state_dict()).encode() + arch).hexdigest()[:32]

    def _export(self, operator) -> bytes:
        import io
        import warnings

        from .config import cache_dir

        path = cache_dir() / "onnx" / f"deepsets-{self._key(operator)}.onnx"
        if path.exists():
            return path.read_bytes()
        import torch

        from .operators import ControlsOnly

        module = operator if operator.free_time else ControlsOnly(operator)
        g2 = [m for m in operator.g2 if isinstance(m, torch.nn.Linear)] if operator.use_encoder else []
        d_tok = g2[0].in_features if g2 else 1
        d_glob = operator.g1[0].in_features - (g2[-1].out_features if g2 else 0)
        args = (torch.zeros(1, 2, d_tok), torch.ones(1, 2), torch.zeros(1, d_glob))
        buf = io.BytesIO()
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                module.eval(),
                args,
                buf,
                input_names=list(self.input_names),
                output_names=["u", "T"] if operator.free_time else ["u"],
                dynamic_axes={"tok": {0: "B", 1: "M"}, "mask": {0: "B", 1: "M"}, "glob": {0: "B"}},
                dynamo=False,
                opset_version=17,
            )
        model = buf.getvalue()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".tmp{id(self)}")
            tmp.write_bytes(model)
            tmp.replace(path)  # atomic: a concurrent worker reads a whole file or none
        except OSError:
            pass
        return model

    def __call__(self, tokens: np.ndarray, mask: np.ndarray, glob: np.ndarray):
        """``(u (B, N, nu), T (B,) or None)`` from features (float32 arrays)."""
        args = (tokens, mask, glob)
        out = self._run(None, {self.input_names[i]: args[i] for i in self._feeds})
        return (out[0], out[1]) if self.free_time else (out[0], None)


#: DeepSets operators with at least this many parameters run in onnxruntime, smaller ones in numpy,
#: whichever is faster at that size (docs/results.md, onnxruntime or numpy)
ONNX_MIN_PARAMETERS = 50_000


def fast_deepsets(operator):
    """The faster CPU path of a DeepSets operator (:data:`ONNX_MIN_PARAMETERS`): :class:`OnnxDeepSets`
    or :class:`NumpyDeepSets`; numpy where onnxruntime is not installed or cannot run the graph."""
    if sum(p.numel() for p in operator.parameters()) >= ONNX_MIN_PARAMETERS:
        try:
            return OnnxDeepSets(operator)
        except ImportError:
            pass
        except Exception as exc:  # noqa: BLE001 - an export or runtime failure: the numpy path still runs
            import warnings

            warnings.warn(f"onnxruntime path unavailable ({exc}); using numpy", stacklevel=2)
    return NumpyDeepSets(operator)


class NumpyNavOperator:
    """The navigation operator's forward pass (:class:`nomj.operators.NavOperator`) in float32 numpy: the
    token MLP, the self-attention blocks (as :class:`nomj.operators.AttentionBlock`: the masked softmax,
    post-norm residuals), the masked mean and max, the head, the prior's correction and the tanh bound.
    :meth:`plans` takes a batch and gives every hypothesis's plan (one batch of the navigation planner's
    task and its mirror image is 0.67 ms against 0.85 ms for two batch-1 passes, measured; the planner
    keeps batch-1 passes, whose plans are bitwise those of before); calling it, the first plan of a
    batch of one. Equal to the torch module to float32 rounding (tests/test_navigation.py)."""

    def __init__(self, operator):
        from nomj.operators import NavOperator

        if not isinstance(operator, NavOperator):
            raise ValueError(f"operator: NumpyNavOperator reproduces a NavOperator, not {type(operator).__name__}")
        self.embed = _linears(operator.embed)
        self.blocks = [
            (b.heads, _lin(b.q), _lin(b.kv), _lin(b.o), _norm(b.norm1), _norm(b.norm2), _linears(b.ff))
            for b in operator.blocks
        ]
        self.glob = _lin(operator.glob)
        self.head = _linears(operator.head)
        self.bounds = operator.bounds.detach().numpy().astype(np.float32)
        self.n_steps, self.nu, self.residual = operator.n_steps, operator.nu, operator.residual
        self.basis = operator.basis
        self.hypotheses = getattr(operator, "hypotheses", 1)
        if self.basis:  # the spline output (NavOperator's basis): B (N, K) and the prior's projection Π
            self.spline = operator.spline.detach().numpy().astype(np.float32)
            self.spline_proj = operator.spline_proj.detach().numpy().astype(np.float32)

    @staticmethod
    def _attend(h, keep, block):
        heads, (wq, bq), (wkv, bkv), (wo, bo), n1, n2, ff = block
        B, M, d = h.shape
        dh = d // heads
        q = (h @ wq + bq).reshape(B, M, heads, dh).transpose(0, 2, 1, 3)  # (B, H, M, dh)
        kv = (h @ wkv + bkv).reshape(B, M, 2, heads, dh)
        k, v = kv[:, :, 0].transpose(0, 2, 1, 3), kv[:, :, 1].transpose(0, 2, 1, 3)
        logits = q @ k.transpose(0, 1, 3, 2) / np.float32(np.sqrt(dh))
        logits = np.where(keep[:, None, None, :], logits, -np.inf)
        top = logits.max(-1, keepdims=True)
        att = np.exp(logits - np.where(np.isfinite(top), top, 0.0))
        att /= np.maximum(att.sum(-1, keepdims=True), np.float32(1e-30))
        out = (att @ v).transpose(0, 2, 1, 3).reshape(B, M, d)
        h = _layer_norm(h + out @ wo + bo, n1)
        return _layer_norm(h + _mlp(h, ff, final_relu=False), n2)

    def plans(self, tokens: np.ndarray, mask: np.ndarray, glob: np.ndarray) -> np.ndarray:
        """Controls ``(B, H, N, nu)`` of a batch's features: every hypothesis of every task (H = 1 for a
        single-plan operator)."""
        keep = mask > 0
        h = _mlp(tokens, self.embed, final_relu=False)
        for block in self.blocks:
            h = self._attend(h, keep, block)
        w = keep.astype(np.float32)
        mean = (h * w[..., None]).sum(1) / np.maximum(w.sum(1, keepdims=True), 1.0)
        top = np.where(keep[..., None], h, np.float32(-1e4)).max(1)
        g = np.maximum(glob @ self.glob[0] + self.glob[1], 0.0)
        out = _mlp(np.concatenate([mean, top, g], -1), self.head, final_relu=False)
        B, H = len(tokens), self.hypotheses
        if self.basis:
            out = self.spline @ out.reshape(B, H, self.basis, self.nu)
        else:
            out = out.reshape(B, H, self.n_steps, self.nu)
        if self.residual:
            prior = glob[:, -self.n_steps * self.nu :].reshape(B, 1, self.n_steps, self.nu) / self.bounds
            prior = np.arctanh(np.clip(prior, -0.999, 0.999))
            out = out + (self.spline_proj @ prior if self.basis else prior)
        return np.tanh(out) * self.bounds

    def __call__(self, tokens: np.ndarray, mask: np.ndarray, glob: np.ndarray) -> np.ndarray:
        """Controls ``(N, nu)`` of one task's features (batch axis 1): its first hypothesis."""
        return self.plans(tokens[:1], mask[:1], glob[:1])[0, 0]
