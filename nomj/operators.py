"""Neural solution operators G_θ: a batch of tasks -> controls on the time grid (and T).

Every operator consumes the same *featurized* batch: per-obstacle tokens ``(B, M, F)`` with a mask
``(B, M)`` and a global vector ``(B, G)`` (start/target or problem coefficients), built from a
problem's environment batch by :func:`featurize`. Outputs are controls ``(B, N, nu)`` on the Euler
grid ``t_k = kT/N`` and, for free-terminal-time problems, ``T`` ``(B,)``.

Operators are rebuilt from JSON constructor arguments (:meth:`OperatorBase.spec`), which is what
checkpoints store; see :mod:`nomj.training`.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .problems import T_MIN, Problem


# --------------------------------------------------------------------------------------------
# Features
# --------------------------------------------------------------------------------------------
def featurize(problem: Problem, env: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Tokens, mask and global features of an environment batch: what the family says it gives
    its operators (:meth:`nomj.problems.Problem.features`)."""
    return problem.features(env)


def feature_dims(problem: Problem) -> tuple[int, int]:
    """``(token_dim, global_dim)`` of :func:`featurize` for a problem."""
    env = problem.tensors(problem.sample_tasks(1, seed=0))
    tok, _, glob = featurize(problem, env)
    return (tok.shape[-1] if problem.has_tokens else 0), glob.shape[-1]


def mlp(sizes: list[int], final_activation: bool = False) -> nn.Sequential:
    """ReLU network (paper eq. ``relu_def``): Linear-ReLU-...-Linear."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or final_activation:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the item axis of ``x`` ``(B, M, F)`` where ``mask`` ``(B, M)`` is 1; 0 if none."""
    m = mask.unsqueeze(-1).to(x.dtype)
    return (x * m).sum(1) / m.sum(1).clamp_min(1.0)


class FourierTime(nn.Module):
    """Random Fourier time features ``γ(t) = [cos(Bt), sin(Bt)]``, ``B ~ N(0, σ'²)`` fixed at init."""

    def __init__(self, n_features: int, scale: float, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("freqs", torch.randn(n_features // 2, generator=g) * scale)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        z = t.unsqueeze(-1) * self.freqs
        return torch.cat([torch.cos(z), torch.sin(z)], -1)


class OperatorBase(nn.Module):
    """Common interface: ``forward(tokens, mask, glob) -> (u, T or None)``; JSON-rebuildable."""

    free_time = False

    def __init__(self, **kwargs):
        super().__init__()
        self._spec = dict(kwargs)

    def spec(self) -> dict:
        return {"class": type(self).__name__, "kwargs": dict(self._spec)}

    def plan(self, problem: Problem, env: dict):
        """Controls ``(B, N, nu)`` and T ``(B,)`` (None for fixed-time problems) for an env batch."""
        tok, mask, glob = featurize(problem, env)
        return self(tok, mask, glob)


# --------------------------------------------------------------------------------------------
# DeepSets ReLU operator (paper eq. relu_net)
# --------------------------------------------------------------------------------------------
class DeepSetsOperator(OperatorBase):
    """``G(B, x0)(t) = g1(x0, t, (1/N_b) Σ_k g2(B̂_k))`` (paper eq. ``relu_net``).

    g2 embeds each obstacle token (shared weights), a masked mean pools them (permutation
    invariant, any number of obstacles), and g1 maps (global features, pooled) to controls.

    ``time_mode`` chooses how t enters g1:

    * ``"query"`` — the paper's form: t (normalized to [0, 1]) is an input of g1, evaluated once per
      grid point (N rows per task);
    * ``"grid"`` — g1 outputs all N controls of the grid at once (one row per task). It represents
      the same piecewise-constant controls the Euler rollout consumes, at 1/N of the cost per plan;
      nomj ships this form where latency matters (measured in ``nomj bench solve``).

    Args:
        token_dim, global_dim: feature sizes (:func:`feature_dims`).
        nu, n_steps: control dimension and grid size N.
        enc_width, enc_layers: g2 (hidden width, number of linear layers); ``enc_layers = 0``
            disables the encoder (no obstacles, e.g. LQR).
        head_width, head_layers: g1.
        time_mode: ``"query"`` or ``"grid"``.
        out_scale: controls are ``out_scale · g1(...)`` (keeps initial outputs O(1)).
        free_time: also predict the terminal time (grid mode): one more output of g1,
            ``T = softplus(·) + t_min`` — the free-time form nomj ships for the delivery task
            (see :func:`default_operator`).
        u_bound: bound the controls as ``u_bound · tanh(·)`` (0 = unbounded).
        time_scaled: free-time unicycle controls in time-normalized units: the network's outputs
            ``(ω̃, ã)`` are applied as ``(ω̃/T, ã/T²)``. For a robot starting at rest the path's
            geometry then no longer depends on T (T only re-times it), so the gradient on T
            trades time against energy instead of moving the path (see :func:`default_operator`).
    """

    def __init__(
        self,
        token_dim: int,
        global_dim: int,
        nu: int,
        n_steps: int,
        enc_width: int = 200,
        enc_layers: int = 2,
        head_width: int = 200,
        head_layers: int = 2,
        time_mode: str = "query",
        out_scale: float = 1.0,
        free_time: bool = False,
        t_min: float = T_MIN,
        u_bound: float = 0.0,
        time_scaled: bool = False,
    ):
        super().__init__(
            token_dim=token_dim,
            global_dim=global_dim,
            nu=nu,
            n_steps=n_steps,
            enc_width=enc_width,
            enc_layers=enc_layers,
            head_width=head_width,
            head_layers=head_layers,
            time_mode=time_mode,
            out_scale=out_scale,
            free_time=free_time,
            t_min=t_min,
            u_bound=u_bound,
            time_scaled=time_scaled,
        )
        if time_mode not in ("query", "grid"):
            raise ValueError(f"time_mode: must be 'query' or 'grid', got {time_mode!r}")
        if free_time and time_mode != "grid":
            raise ValueError("free_time: needs time_mode='grid' (T is one output per task)")
        if time_scaled and not (free_time and nu == 2):
            raise ValueError("time_scaled: needs free_time=True and nu=2 (unicycle controls (omega, a))")
        self.free_time, self.t_min, self.u_bound, self.time_scaled = free_time, t_min, u_bound, time_scaled
        self.nu, self.n_steps, self.time_mode, self.out_scale = nu, n_steps, time_mode, out_scale
        self.use_encoder = enc_layers > 0 and token_dim > 0
        pooled = enc_width if self.use_encoder else 0
        if self.use_encoder:
            self.g2 = mlp([token_dim] + [enc_width] * enc_layers, final_activation=True)
        head_in = global_dim + pooled + (1 if time_mode == "query" else 0)
        head_out = nu if time_mode == "query" else nu * n_steps + (1 if free_time else 0)
        self.g1 = mlp([head_in] + [head_width] * (head_layers - 1) + [head_out])
        self.register_buffer("t_grid", torch.arange(n_steps, dtype=torch.float32) / n_steps)

    def forward(self, tokens, mask, glob):
        B = glob.shape[0]
        parts = [glob]
        if self.use_encoder:
            parts.append(masked_mean(self.g2(tokens), mask))
        cond = torch.cat(parts, -1)
        T = None
        if self.time_mode == "grid":
            out = self.g1(cond)
            if self.free_time:
                out, T = out[:, :-1], nn.functional.softplus(out[:, -1] + 1.0) + self.t_min
            u = out.reshape(B, self.n_steps, self.nu)
        else:
            t = self.t_grid.to(cond.dtype).view(1, -1, 1).expand(B, -1, 1)
            u = self.g1(torch.cat([cond.unsqueeze(1).expand(-1, self.n_steps, -1), t], -1))
        u = self.out_scale * u
        if self.u_bound:
            u = self.u_bound * torch.tanh(u / self.u_bound)
        if self.time_scaled:
            Tc = T.reshape(-1, 1)
            u = torch.stack([u[..., 0] / Tc, u[..., 1] / Tc**2], -1)
        return u, T


# --------------------------------------------------------------------------------------------
# Maze operator (paper Appendix C)
# --------------------------------------------------------------------------------------------
class MazeOperator(OperatorBase):
    """Wall MLP -> self-attention (no positional encoding) -> attention pooling; Fourier time.

    Each wall rectangle passes a ReLU MLP (``enc_layers`` layers of ``width``), then
    ``n_attn`` self-attention blocks with ``heads`` heads and no positional encoding, then
    ``heads``-head attention pooling with a learned query gives a permutation-invariant maze
    embedding. Time enters as random Fourier features ``γ(t)``, ``B ~ N(0, σ' = 1.5π)``
    (Appendix C). ``[embedding, γ(t)]`` goes through a ReLU MLP (``head_layers``) to ``u(t)``.
    Padding walls are masked out of attention and pooling.
    """

    def __init__(
        self,
        token_dim: int = 4,
        global_dim: int = 0,
        nu: int = 2,
        n_steps: int = 500,
        width: int = 300,
        enc_layers: int = 4,
        head_layers: int = 4,
        heads: int = 2,
        n_attn: int = 1,
        fourier_features: int = 64,
        fourier_scale: float = 1.5 * math.pi,
        seed: int = 0,
    ):
        super().__init__(
            token_dim=token_dim,
            global_dim=global_dim,
            nu=nu,
            n_steps=n_steps,
            width=width,
            enc_layers=enc_layers,
            head_layers=head_layers,
            heads=heads,
            n_attn=n_attn,
            fourier_features=fourier_features,
            fourier_scale=fourier_scale,
            seed=seed,
        )
        self.nu, self.n_steps = nu, n_steps
        self.encoder = mlp([token_dim] + [width] * enc_layers, final_activation=True)
        self.attn = nn.ModuleList(nn.MultiheadAttention(width, heads, batch_first=True) for _ in range(n_attn))
        self.norms = nn.ModuleList(nn.LayerNorm(width) for _ in range(n_attn))
        self.pool_query = nn.Parameter(torch.randn(1, 1, width) / math.sqrt(width))
        self.pool = nn.MultiheadAttention(width, heads, batch_first=True)
        self.time = FourierTime(fourier_features, fourier_scale, seed)
        self.head = mlp([width + fourier_features + global_dim] + [width] * (head_layers - 1) + [nu])
        self.register_buffer("t_grid", torch.arange(n_steps, dtype=torch.float32) / n_steps)

    def forward(self, tokens, mask, glob):
        B = tokens.shape[0]
        pad = mask <= 0
        h = self.encoder(tokens)
        for attn, norm in zip(self.attn, self.norms):
            a, _ = attn(h, h, h, key_padding_mask=pad, need_weights=False)
            h = norm(h + a)
        emb, _ = self.pool(self.pool_query.expand(B, -1, -1), h, h, key_padding_mask=pad, need_weights=False)
        emb = emb.squeeze(1)
        gamma = self.time(self.t_grid.to(emb.dtype)).unsqueeze(0).expand(B, -1, -1)
        cond = torch.cat([emb, glob], -1).unsqueeze(1).expand(-1, self.n_steps, -1)
        return self.head(torch.cat([cond, gamma], -1)), None


class MazeRouteOperator(OperatorBase):
    """nomj's maze operator: App. C's walls and Fourier time features, conditioned on the maze's
    fewest-cells route, which it bends (``maze*-v3``).

    Why a departure: which corridors to take is a discrete choice the cost's gradient cannot make
    (a path that crosses a wall sits where the sigmoid is flat), and App. C's operator, trained
    ~1.5 h on one core, crossed a wall in a quarter of held-out 5x5 mazes. A breadth-first search
    on the maze's cells (microseconds; :func:`nomj.problems.maze.grid_route`) makes that choice;
    the network does the continuous part, trained as the paper's on the cost alone (no solver data).

    Input: the route at ``knots + 1`` points equally spaced in arc length, each with its 3x3 cells
    (the family's ``route`` features), and the wall rectangles. Each route point is a token
    ``[point, 3x3 cells, tangent, γ(τ)]`` (τ its arc-length fraction, γ App. C's Fourier features);
    ``layers`` attention blocks let the points attend to each other and to the encoded walls; a
    linear head (zero at init: the untrained operator follows the route at constant speed) moves
    every point but the first (x0) and gives each of K equal time intervals its share of the arc
    length (:meth:`_retime`); the controls are the Euler differences of the re-timed points.

    Size: width 64 and 2 blocks (78k parameters at 5x5): on 50 selection mazes (seed 777) it matched
    width 128 with 3 blocks (435k) after 3-4k steps (mean J 1.036 vs 1.032 x multi-start IPOPT's)
    at 0.34 against 0.79 ms per traced call.
    """

    def __init__(
        self,
        token_dim: int = 4,
        global_dim: int = 2,
        nu: int = 2,
        n_steps: int = 500,
        knots: int = 40,
        horizon: float = 1.0,
        width: int = 64,
        layers: int = 2,
        heads: int = 4,
        fourier_features: int = 16,
        fourier_scale: float = 1.5 * math.pi,
        seed: int = 0,
    ):
        super().__init__(
            token_dim=token_dim,
            global_dim=global_dim,
            nu=nu,
            n_steps=n_steps,
            knots=knots,
            horizon=horizon,
            width=width,
            layers=layers,
            heads=heads,
            fourier_features=fourier_features,
            fourier_scale=fourier_scale,
            seed=seed,
        )
        if nu != 2:
            raise ValueError(f"nu: the maze route operator plans planar single-integrator paths, got nu={nu}")
        self.knots, self.n_steps, self.horizon = knots, n_steps, horizon
        self.point_dim = 11  # position + 3x3 cells (nomj.problems.maze.route_features)
        if global_dim < (knots + 1) * self.point_dim:
            raise ValueError(f"global_dim: {global_dim} cannot hold {knots + 1} route points of {self.point_dim}")
        self.walls = mlp([token_dim, width, width], final_activation=True)
        self.time = FourierTime(fourier_features, fourier_scale, seed)
        self.points = mlp([self.point_dim + 2 + fourier_features, width, width], final_activation=True)
        self.blocks = nn.ModuleList(AttentionBlock(width, heads, 2 * width) for _ in range(layers))
        self.head = nn.Linear(width, 3)  # the point's move (2) and its interval's share of the arc (1)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, tokens, mask, glob):
        B, K1 = glob.shape[0], self.knots + 1
        r = glob[:, glob.shape[1] - K1 * self.point_dim :].reshape(B, K1, self.point_dim)
        pts = r[..., :2]
        d = pts[:, 1:] - pts[:, :-1]
        tangent = torch.cat([d[:, :1], 0.5 * (d[:, 1:] + d[:, :-1]), d[:, -1:]], 1) * self.knots
        tau = torch.arange(K1, dtype=glob.dtype, device=glob.device) / self.knots
        gamma = self.time(tau).unsqueeze(0).expand(B, -1, -1)
        q = self.points(torch.cat([r, tangent, gamma], -1))
        w = self.walls(tokens)
        pad = torch.cat([torch.zeros(B, K1, dtype=torch.bool, device=glob.device), mask <= 0], 1)
        for block in self.blocks:
            q = block(q, torch.cat([q, w], 1), pad)
        out = self.head(q)
        moved = pts + out[..., :2] * (tau > 0).to(glob.dtype)[None, :, None]
        # softplus(x + log(e - 1)) = 1 at x = 0: at init every time interval covers an equal arc
        rate = nn.functional.softplus(out[:, : self.knots, 2] + math.log(math.e - 1.0))
        states = self._retime(moved, rate)
        return (states[:, 1:] - states[:, :-1]) * (self.n_steps / self.horizon), None

    def _retime(self, p, rate):
        """``n_steps + 1`` points along the polyline ``p`` ``(B, K+1, 2)``, the i-th at the arc length
        ``S·F(i/N)``: ``F`` rises linearly over each of K equal time intervals, by the interval's
        share of ``rate`` ``(B, K)`` (all equal: constant speed). Differentiable in both.

        Why a speed profile: where the walls dominate the cost (7x7, 9x9: the barrier at a corridor's
        centre costs more than the kinetic energy), the optimum does not move at constant speed: it
        hurries through narrow corridors and waits where the walls are far (multi-start IPOPT on a
        7x7 maze, seed 777 #6: median speed 0, J 0.67 against 1.43 for a constant-speed operator)."""
        seg = p[:, 1:] - p[:, :-1]
        length = torch.sqrt((seg**2).sum(-1) + 1e-12)
        cum = torch.cat([torch.zeros_like(length[:, :1]), torch.cumsum(length, 1)], 1)
        share = rate / rate.sum(1, keepdim=True)
        start = torch.cat([torch.zeros_like(share[:, :1]), torch.cumsum(share, 1)[:, :-1]], 1)
        tk = torch.arange(self.n_steps + 1, dtype=p.dtype, device=p.device) * (self.knots / self.n_steps)
        j = tk.floor().long().clamp(0, self.knots - 1)
        frac_t = (tk - j.to(p.dtype))[None]
        F = (start[:, j] + frac_t * share[:, j]).clamp(0.0, 1.0)
        arc = cum[:, -1:] * F
        idx = (torch.searchsorted(cum.detach().contiguous(), arc.detach().contiguous(), right=True) - 1).clamp(
            0, self.knots - 1
        )
        frac = ((arc - cum.gather(1, idx)) / length.gather(1, idx)).clamp(0.0, 1.0).unsqueeze(-1)
        i2 = idx.unsqueeze(-1).expand(-1, -1, 2)
        return p.gather(1, i2) + frac * seg.gather(1, i2)


# --------------------------------------------------------------------------------------------
# Delivery operator (paper Appendix D): ControlNet + TerminalTimeNet
# --------------------------------------------------------------------------------------------
class AttentionBlock(nn.Module):
    """Multi-head attention of queries over a memory, then an FFN (post-norm residuals).

    Used for the obstacle self-attention (queries = memory = obstacles) and for the time queries'
    cross-attention (no attention among the queries, which ``nn.TransformerDecoderLayer`` would
    add at O(N²) cost). Attention is written out with matmuls: for these tiny key sets (≤ 5
    obstacles) torch's fused CPU kernel spent 3.5 ms per call at batch 256, the matmuls well
    under 1 ms.
    """

    def __init__(self, d_model: int, heads: int, ff: int):
        super().__init__()
        if d_model % heads:
            raise ValueError(f"heads: d_model {d_model} is not divisible by {heads} heads")
        self.heads = heads
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_model, 2 * d_model)
        self.o = nn.Linear(d_model, d_model)
        self.norm1, self.norm2 = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, ff), nn.ReLU(), nn.Linear(ff, d_model))

    def forward(self, q, memory, pad):
        B, N, d = q.shape
        M, H = memory.shape[1], self.heads
        Q = self.q(q).view(B, N, H, d // H).transpose(1, 2)
        K, V = self.kv(memory).view(B, M, 2, H, d // H).permute(2, 0, 3, 1, 4)
        logits = Q @ K.transpose(-1, -2) / math.sqrt(d // H)
        logits = logits.masked_fill(pad[:, None, None, :], float("-inf"))
        att = torch.softmax(logits, -1).nan_to_num(0.0)  # a task without any obstacle attends to nothing
        out = (att @ V).transpose(1, 2).reshape(B, N, d)
        q = self.norm1(q + self.o(out))
        return self.norm2(q + self.ff(q))


class TerminalTimeNet(nn.Module):
    """Per-obstacle 2×32 ReLU MLP -> scalar, mean over obstacles, softplus (Appendix D).

    ``t_min`` is added after the softplus so that T stays bounded away from 0.
    """

    def __init__(self, token_dim: int = 12, width: int = 32, t_min: float = T_MIN):
        super().__init__()
        self.net = mlp([token_dim, width, width, 1])
        self.t_min = t_min

    def forward(self, tokens, mask):
        per = self.net(tokens).squeeze(-1)
        m = mask.to(per.dtype)
        mean = (per * m).sum(1) / m.sum(1).clamp_min(1.0)
        return nn.functional.softplus(mean + 1.0) + self.t_min


class DeliveryOperator(OperatorBase):
    """ControlNet + TerminalTimeNet for the free-terminal-time delivery task (Appendix D).

    ControlNet: 12-d obstacle tokens embedded to ``d_model = 32``; time as 64 Fourier features
    projected to a 32-d query token; a 2-layer Transformer encoder with 4 heads; the transformed
    query concatenated with the mean-pooled obstacle features goes through a small MLP, and tanh
    bounds the outputs to ``(±u_max, ±a_max)``. Time is normalized, ``s = t/T ∈ [0, 1)``.

    ``attention`` selects the form:

    * ``"paper"`` — for each of the N time queries, the encoder runs over ``[query, obstacles]``
      (N sequences of length 1 + M per task): the paper's form;
    * ``"cross"`` — the efficient variant: the obstacle tokens are encoded once per task by the
      2-layer attention encoder, and all N time queries cross-attend to them in one batched call
      (``layers`` :class:`AttentionBlock`, no attention among the queries). Obstacle
      features no longer depend on t, which is what makes them reusable; this is a different
      (not an equivalent) network, trained on its own.
    """

    free_time = True

    def __init__(
        self,
        token_dim: int = 12,
        global_dim: int = 8,
        nu: int = 2,
        n_steps: int = 80,
        d_model: int = 32,
        heads: int = 4,
        layers: int = 2,
        fourier_features: int = 64,
        fourier_scale: float = 1.5 * math.pi,
        mlp_width: int = 64,
        u_max: float = 10.0,
        a_max: float = 10.0,
        attention: str = "cross",
        t_min: float = T_MIN,
        seed: int = 0,
    ):
        super().__init__(
            token_dim=token_dim,
            global_dim=global_dim,
            nu=nu,
            n_steps=n_steps,
            d_model=d_model,
            heads=heads,
            layers=layers,
            fourier_features=fourier_features,
            fourier_scale=fourier_scale,
            mlp_width=mlp_width,
            u_max=u_max,
            a_max=a_max,
            attention=attention,
            t_min=t_min,
            seed=seed,
        )
        if attention not in ("paper", "cross"):
            raise ValueError(f"attention: must be 'paper' or 'cross', got {attention!r}")
        self.n_steps, self.attention = n_steps, attention
        self.embed = nn.Linear(token_dim, d_model)
        self.time = FourierTime(fourier_features, fourier_scale, seed)
        self.query = nn.Linear(fourier_features, d_model)
        if attention == "paper":
            enc_layer = nn.TransformerEncoderLayer(
                d_model, heads, dim_feedforward=2 * d_model, dropout=0.0, batch_first=True
            )
            self.encoder = nn.TransformerEncoder(enc_layer, layers, enable_nested_tensor=False)
        else:
            self.obstacle_blocks = nn.ModuleList(AttentionBlock(d_model, heads, 2 * d_model) for _ in range(layers))
            self.cross = nn.ModuleList(AttentionBlock(d_model, heads, 2 * d_model) for _ in range(layers))
        self.out = mlp([2 * d_model, mlp_width, mlp_width, nu])
        self.register_buffer("bounds", torch.tensor([u_max, a_max][:nu], dtype=torch.float32))
        self.terminal_time = TerminalTimeNet(token_dim, 32, t_min)
        self.register_buffer("s_grid", torch.arange(n_steps, dtype=torch.float32) / n_steps)

    def forward(self, tokens, mask, glob):
        B, M, _ = tokens.shape
        pad = mask <= 0
        obs = self.embed(tokens)
        q = self.query(self.time(self.s_grid.to(obs.dtype)))  # (N, d)
        N = q.shape[0]
        if self.attention == "paper":
            seq = torch.cat(
                [q.view(1, N, 1, -1).expand(B, -1, -1, -1), obs.unsqueeze(1).expand(-1, N, -1, -1)], 2
            ).reshape(B * N, 1 + M, -1)
            seq_pad = torch.cat([torch.zeros(B, 1, dtype=torch.bool, device=pad.device), pad], 1)
            seq_pad = seq_pad.unsqueeze(1).expand(-1, N, -1).reshape(B * N, 1 + M)
            h = self.encoder(seq, src_key_padding_mask=seq_pad)
            q_out = h[:, 0].reshape(B, N, -1)
            pooled = masked_mean(h[:, 1:], (~seq_pad[:, 1:]).float()).reshape(B, N, -1)
        else:
            enc = obs
            for block in self.obstacle_blocks:
                enc = block(enc, enc, pad)
            q_out = q.unsqueeze(0).expand(B, -1, -1)
            for block in self.cross:
                q_out = block(q_out, enc, pad)
            pooled = masked_mean(enc, mask).unsqueeze(1).expand(-1, N, -1)
        u = torch.tanh(self.out(torch.cat([q_out, pooled], -1))) * self.bounds.to(obs.dtype)
        T = self.terminal_time(tokens, mask)
        return u, T


class NavOperator(OperatorBase):
    """The navigation family's operator (:mod:`nomj.problems.navigation`): a local instance -> the
    horizon's controls.

    Tokens (route points, walls, pedestrians; :meth:`~nomj.problems.navigation.NavigationProblem.features`)
    are embedded by a 2-layer MLP, mixed by ``layers`` self-attention blocks (a pedestrian's token sees
    the route and the walls beside it: which way round is a question about all three), pooled by a
    masked mean and max, joined with the global features (speed, speed reference, last control) and
    mapped by an MLP to all ``N`` controls at once (the grid form), bounded by ``tanh`` to
    ``(±omega_max, ±accel_max)``. Fixed horizon: no terminal time.

    ``basis`` (``K > 0``): the head outputs ``K`` coefficients per control of a clamped cubic B-spline
    basis over the horizon (:func:`spline_basis`, ``B``: ``N × K``) instead of all ``N`` controls, and
    the prior enters through its projection on that basis (``Π = B B⁺``): the plan's pre-``tanh``
    controls lie in the spline space, smooth by construction. The per-step head's plans were rough
    where the NLP's are not: on 500 views recorded from episodes their smoothness cost was 0.92
    (median) against the NLP's 0.05, the largest share of their excess J (docs/results.md).

    ``residual``: the output corrects a prior, the pure pursuit of the route the global features end
    with (``u = b·tanh(atanh(u_prior/b) + head)``): the network learns what the pursuit misses (the
    pedestrians, the walls, the pace) instead of the pursuit itself. Trained from a direct output
    (the same network, no prior) for 4,500 steps it reached a median J(operator)/J(NLP) of 4.8 on
    held-out instances (docs/results.md, The navigation operator).

    ``hypotheses`` (``H > 1``): the head ends in ``H`` plans of one trunk (multiple-choice learning,
    Guzman-Rivera et al. 2012; the multiple-hypothesis heads of trajectory prediction), each its own
    correction of the one prior. :meth:`forward_all` gives all ``H``, ``(B, H, N, nu)``; ``forward`` the
    first (the parent's, for callers that take one plan); the planner follows the cheapest under J
    (:class:`nomj.controllers.nav.NavOperatorPlanner`) and training charges each task its cheapest
    (:func:`nomj.training.hypotheses_costs`). It is the amortized form of the NLP's starts on either
    side of a walker: one network whose single plan averages two ways round a walker ahead drives
    into it, or, costlier to touch than to circle, loops back (docs/results.md, The NLP on 90
    episodes a suite). :func:`with_hypotheses` grows one from a trained single-plan operator.
    """

    def __init__(
        self,
        token_dim: int = 11,
        global_dim: int = 66,
        nu: int = 2,
        n_steps: int = 30,
        d_model: int = 64,
        heads: int = 4,
        layers: int = 2,
        head_width: int = 256,
        omega_max: float = 2.0,
        accel_max: float = 2.0,
        residual: bool = True,
        basis: int = 0,
        hypotheses: int = 1,
    ):
        if basis < 0 or basis == 1 or basis > n_steps:
            raise ValueError(f"basis: 0 (per-step controls) or 2..{n_steps} spline coefficients, got {basis}")
        if isinstance(hypotheses, bool) or not isinstance(hypotheses, int) or not 1 <= hypotheses <= 16:
            raise ValueError(f"hypotheses: the plans a forward pass gives, an integer in 1..16, got {hypotheses!r}")
        super().__init__(
            token_dim=token_dim,
            global_dim=global_dim,
            nu=nu,
            n_steps=n_steps,
            d_model=d_model,
            heads=heads,
            layers=layers,
            head_width=head_width,
            omega_max=omega_max,
            accel_max=accel_max,
            residual=residual,
            basis=basis,
            **({"hypotheses": hypotheses} if hypotheses > 1 else {}),  # a single-plan spec stays as it was
        )
        self.n_steps, self.nu, self.residual, self.basis = n_steps, nu, bool(residual), int(basis)
        self.hypotheses = int(hypotheses)
        self.embed = mlp([token_dim, d_model, d_model])
        self.blocks = nn.ModuleList(AttentionBlock(d_model, heads, 2 * d_model) for _ in range(layers))
        self.glob = nn.Linear(global_dim, d_model)
        self.head = mlp([3 * d_model, head_width, head_width, hypotheses * (basis or n_steps) * nu])
        self.register_buffer("bounds", torch.tensor([omega_max, accel_max][:nu], dtype=torch.float32))
        if basis:
            B = torch.from_numpy(spline_basis(n_steps, basis))
            self.register_buffer("spline", B.float())  # (N, K)
            self.register_buffer("spline_proj", (B @ torch.linalg.pinv(B)).float())  # (N, N): Π = B B⁺

    def forward(self, tokens, mask, glob):
        """``(u, None)``: the first hypothesis's controls ``(B, N, nu)`` (all of them: :meth:`forward_all`)."""
        u = self.forward_all(tokens, mask, glob)
        return (u[:, 0] if self.hypotheses > 1 else u), None

    def forward_all(self, tokens, mask, glob):
        """The controls of every hypothesis, ``(B, H, N, nu)`` (``(B, N, nu)`` for a single-plan operator)."""
        pad = mask <= 0
        h = self.embed(tokens)
        for block in self.blocks:
            h = block(h, h, pad)
        mean = masked_mean(h, mask)
        top = h.masked_fill(pad.unsqueeze(-1), -1e4).amax(1)
        z = torch.cat([mean, top, torch.relu(self.glob(glob))], -1)
        bounds = self.bounds.to(h.dtype)
        H = self.hypotheses
        if self.basis:
            out = self.spline.to(h.dtype) @ self.head(z).view(-1, H, self.basis, self.nu)
        else:
            out = self.head(z).view(-1, H, self.n_steps, self.nu)
        if self.residual:  # a correction of the route's pursuit, the global features' last N x nu numbers
            prior = glob[:, -self.n_steps * self.nu :].view(-1, self.n_steps, self.nu) / bounds
            prior = torch.atanh(prior.clamp(-0.999, 0.999))
            out = out + (self.spline_proj.to(h.dtype) @ prior if self.basis else prior).unsqueeze(1)
        u = torch.tanh(out) * bounds
        return u if H > 1 else u[:, 0]


def spline_basis(n: int, k: int, degree: int = 3) -> np.ndarray:
    """``(n, k)``: the ``k`` clamped uniform B-splines of ``degree`` (lower where ``k`` is too small for it)
    at ``n`` evenly spaced points of ``[0, 1]`` (the horizon's steps); the rows sum to one, the first and
    last rows are the first and last unit vectors (Cox–de Boor)."""
    p = min(degree, k - 1)
    knots = np.concatenate([np.zeros(p), np.linspace(0.0, 1.0, k - p + 1), np.ones(p)])
    x = np.linspace(0.0, 1.0, n)
    # degree 0: the half-open spans, the last closed
    B = np.zeros((n, len(knots) - 1))
    for i in range(len(knots) - 1):
        B[:, i] = (knots[i] <= x) & (x < knots[i + 1])
    B[x >= 1.0, np.nonzero(knots[:-1] < 1.0)[0][-1]] = 1.0
    for d in range(1, p + 1):
        nxt = np.zeros((n, len(knots) - 1 - d))
        for i in range(len(knots) - 1 - d):
            a = knots[i + d] - knots[i]
            b = knots[i + d + 1] - knots[i + 1]
            left = (x - knots[i]) / a * B[:, i] if a > 0 else 0.0
            right = (knots[i + d + 1] - x) / b * B[:, i + 1] if b > 0 else 0.0
            nxt[:, i] = left + right
        B = nxt
    return B


def with_basis(operator: NavOperator, basis: int) -> NavOperator:
    """``operator`` re-headed onto a ``basis``-coefficient spline output (:class:`NavOperator`'s
    ``basis``): the same trunk, its last head layer the least-squares fit ``B⁺ W`` of the per-step
    one, so the new operator starts from the projection of the old one's plans (``Π``, before the
    ``tanh``) and fine-tuning goes on from there."""
    spec = operator.spec()
    if not isinstance(operator, NavOperator) or operator.basis or operator.hypotheses != 1:
        raise ValueError(
            f"operator: a basis is fitted to a single-plan per-step NavOperator, not {spec['class']} {spec['kwargs']}"
        )
    new = build_operator({**spec, "kwargs": {**spec["kwargs"], "basis": int(basis)}})
    state = operator.state_dict()
    last = max(int(k.split(".")[1]) for k in state if k.startswith("head."))
    w, b = state[f"head.{last}.weight"], state[f"head.{last}.bias"]  # (N·nu, H), (N·nu,)
    N, nu = operator.n_steps, operator.nu
    pinv = torch.linalg.pinv(new.spline.double()).float()  # (K, N)
    state[f"head.{last}.weight"] = torch.einsum("kn,njh->kjh", pinv, w.view(N, nu, -1)).reshape(basis * nu, -1)
    state[f"head.{last}.bias"] = (pinv @ b.view(N, nu)).reshape(-1)
    state["spline"], state["spline_proj"] = new.spline, new.spline_proj
    new.load_state_dict(state)
    return new


def with_hypotheses(operator: NavOperator, hypotheses: int, spread: float = 0.5) -> NavOperator:
    """``operator`` with ``hypotheses`` plans a pass (:class:`NavOperator`'s ``hypotheses``): the same
    trunk, its last head layer copied once a hypothesis. The first keeps the parent's plan; the others
    start turned off it, alternately left and right: their turn-rate outputs before the ``tanh``
    shifted by ``+spread``, ``-spread``, ``+2 spread``, ... over the first half of the horizon's steps
    (or of a spline operator's coefficients, whose support reaches a little past it): the side of a
    walker ahead is chosen there. Copies alike would stay alike under the min-loss, each
    winning where the first does; started on either side, each becomes the plan of its side."""
    spec = operator.spec()
    if not isinstance(operator, NavOperator) or operator.hypotheses != 1:
        raise ValueError(
            f"operator: hypotheses are grown from a single-plan NavOperator, not {spec['class']} {spec['kwargs']}"
        )
    if isinstance(hypotheses, bool) or not isinstance(hypotheses, int) or hypotheses < 2:
        raise ValueError(f"hypotheses: an integer of at least 2 to grow, got {hypotheses!r}")
    # 0: copies alike, which stay alike
    if isinstance(spread, bool) or not isinstance(spread, (int, float)) or not math.isfinite(spread) or spread <= 0:
        raise ValueError(
            f"operator: spread must be a number > 0 (a shift of the turn rate before the tanh), got {spread!r}"
        )
    new = build_operator({**spec, "kwargs": {**spec["kwargs"], "hypotheses": int(hypotheses)}})
    state = operator.state_dict()
    last = max(int(k.split(".")[1]) for k in state if k.startswith("head."))
    w, b = state[f"head.{last}.weight"], state[f"head.{last}.bias"]  # (K·nu, width), (K·nu,)
    K, nu = (operator.basis or operator.n_steps), operator.nu
    shift = torch.zeros(hypotheses, K, nu)
    early = max(1, K // 2)  # steps, or spline coefficients (rows of B sum to 1: a shift of theirs shifts the steps')
    for h in range(1, hypotheses):  # +1, -1, +2, -2, ... spreads
        shift[h, :early, 0] = spread * ((h + 1) // 2) * (1 if h % 2 else -1)
    state[f"head.{last}.weight"] = w.repeat(hypotheses, 1)
    state[f"head.{last}.bias"] = (b.view(1, K, nu) + shift).reshape(-1)
    new.load_state_dict(state)
    return new


OPERATORS = {
    cls.__name__: cls for cls in (DeepSetsOperator, MazeOperator, MazeRouteOperator, DeliveryOperator, NavOperator)
}


def build_operator(spec: dict) -> OperatorBase:
    """Rebuild an operator from :meth:`OperatorBase.spec` output."""
    name = spec.get("class")
    if name not in OPERATORS:
        raise ValueError(f"operator.class: unknown operator {name!r}; valid: {sorted(OPERATORS)}")
    return OPERATORS[name](**spec.get("kwargs", {}))


def widen_tokens(operator: OperatorBase, token_dim: int, at: int) -> OperatorBase:
    """The operator with ``token_dim - old`` more token features inserted at index ``at``, their
    input weights zero: it computes exactly what it did, and fine-tuning learns to use the new
    features (delivery-robot-crowd-v1 from delivery-robot-v4: the pedestrians' velocities)."""
    spec = operator.spec()
    old = spec["kwargs"]["token_dim"]
    if not isinstance(operator, DeepSetsOperator) or not operator.use_encoder:
        raise ValueError(
            f"init: only a DeepSets operator with an encoder can take more token features, not {spec['class']}"
        )
    if token_dim <= old:
        raise ValueError(f"init: token_dim must grow, {old} -> {token_dim}")
    wide = build_operator({**spec, "kwargs": {**spec["kwargs"], "token_dim": token_dim}})
    state = operator.state_dict()
    w = state["g2.0.weight"]
    extra = torch.zeros(w.shape[0], token_dim - old, dtype=w.dtype)
    state["g2.0.weight"] = torch.cat([w[:, :at], extra, w[:, at:]], 1)
    wide.load_state_dict(state)
    return wide


def default_operator(problem: Problem, **overrides) -> OperatorBase:
    """The operator nomj uses for a family: the class and size the family names
    (:meth:`nomj.problems.Problem.operator_recipe`; ``architecture=`` picks among a family's
    forms), sized to its features; ``overrides`` replace constructor arguments."""
    name, kw = problem.operator_recipe(overrides.pop("architecture", None))
    tok_dim, glob_dim = feature_dims(problem)
    kw = {"token_dim": tok_dim, "global_dim": glob_dim, "nu": problem.nu, "n_steps": problem.n_steps, **kw}
    import inspect

    accepted = set(inspect.signature(OPERATORS[name]).parameters) - {"self"}
    for key, value in overrides.items():
        if key not in accepted:
            raise ValueError(f"operator: {name} has no argument {key!r}; valid: {', '.join(sorted(accepted))}")
        default = kw.get(key, inspect.signature(OPERATORS[name]).parameters[key].default)
        if isinstance(default, int) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"operator: {key} must be a positive integer, got {value!r}")
    kw.update(overrides)
    return OPERATORS[name](**kw)


class ControlsOnly(torch.nn.Module):
    """A fixed-time operator's controls alone (its ``T`` is None, which TorchScript and the ONNX
    export cannot return)."""

    def __init__(self, operator):
        super().__init__()
        self.operator = operator

    def forward(self, tok, mask, glob):
        return self.operator(tok, mask, glob)[0]
