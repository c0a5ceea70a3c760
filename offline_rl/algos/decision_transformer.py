"""The Decision Transformer (Chen et al., 2021): offline RL as conditional sequence modelling.

A trajectory is written as a sequence of tokens, three per step,
    R_1, s_1, a_1, R_2, s_2, a_2, ...,   R_t = sum_{t' >= t} r_t'   (return-to-go, undiscounted, to the
                                                                      end of the *episode*),
and a GPT-style model with *causal* self-attention is trained by plain supervised learning to predict a_t
from the token of s_t, i.e. from (R_<=t, s_<=t, a_<t):
    L = E_window [ mean_t  CE(pi(. | R_<=t, s_<=t, a_<t), a_t) ]        (discrete actions)
    L = E_window [ mean_t  || tanh-head(...) - a_t ||^2 ]                 (continuous actions)
There is no Bellman backup and no value function. At evaluation time the model is *told* the return we
want: R_1 = target, and after each reward R_{t+1} = R_t - r_t, so the conditioning keeps saying "this
much is still to come". The model can only imitate what the data shows, so asking for more than the best
return in the data does not buy more (the "ceiling" that lesson 4 and exercise 3 measure).

Pieces of this file, top to bottom:
- `DTConfig`: every hyper-parameter (paper/CORL defaults; the RTG scale and target resolved from the data).
- `causal_mask` and `DecisionTransformer`: embeddings, interleaved tokens, causal attention blocks, the action head.
- `TrajectorySampler`: windows of K steps from any episode, left-padded, built on the device in one go.
- `action_loss`: the masked cross-entropy (or squared error) of the prediction read at s_t against a_t.
- `DecisionTransformerAgent`: AdamW + warm-up + gradient clipping; the training-loop protocol
  (`loss(batch) -> (loss, metrics)`, `train_step`, `policy`, state dicts).
- `next_return_to_go` and `DTPolicy`: acting in several environments at once, the target decremented by
  each reward.
- `make_agent` / `make_sampler`: what `offline-rl train dt` calls.

    agent = DecisionTransformerAgent(obs_dim=4, n_actions=2, target_return=500)      # CartPole, plain sizes
    agent = DecisionTransformerAgent(obs_dim=45, action_dim=24, embed_dim=64)        # continuous actions
    agent = DecisionTransformerAgent.from_spec(spec)       # sizes, statistics, RTG scale and target from data
    sampler = make_sampler(dataset, agent)

Pitfalls this file avoids (each has a test in tests/test_decision_transformer.py): future tokens must not
leak into the prediction (a causal mask, not a decoder's unmasked memory); the prediction read at s_t is
compared with a_t (not a_{t+1}); returns-to-go run to the end of the episode, not of the sampled window;
episodes shorter than the context are kept (left-padding + attention mask); the target is decremented;
a batch larger than the number of episodes is fine (windows are drawn per step, not per episode).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from offline_rl.algos.config import make_config
from offline_rl.algos.protocol import action_bound, agent_state, load_agent_state, total_loss
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.networks import ObsNormalizer, make_adam
from offline_rl.utils import get_device, native_bf16_matmul


@dataclass
class DTConfig:
    """Every hyper-parameter of the Decision Transformer (defaults: the paper's / CORL's, context 20)."""

    embed_dim: int = 128
    n_layers: int = 3
    n_heads: int = 4
    context: int = 20  # K: steps per window (3K tokens)
    dropout: float = 0.1
    max_timestep: int | None = None  # size of the timestep embedding; None: the data's episode length (1000
    #                                  when built from plain sizes without data)
    batch_size: int = 64
    lr: float = 1e-4
    weight_decay: float = 1e-4  # AdamW, on the linear maps' weights only (not biases, norms, embeddings)
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 1000  # linear learning-rate warm-up: lr * min(1, (step + 1) / warmup)
    grad_clip: float = 0.25  # max global gradient norm
    # Returns-to-go are divided by this before embedding. None: the power of ten just below the best
    # return in the data (CartPole, best <= 500: 100; Adroit pen, best ~3500: 1000), so R/scale is O(1-10);
    # without data, the power of ten below target_return (or 1).
    rtg_scale: float | None = None
    # The return asked for at evaluation. None: the best episode return in the data (without data, pass
    # one to policy(target_return=...)).
    target_return: float | None = None
    normalize_obs: bool = True  # states (s - mean) / std with the data's statistics, in training and acting
    fused_adam: bool = True  # one fused AdamW kernel instead of a loop over parameters
    # Discrete actions at evaluation: sample from the predicted distribution (as the original DT does on
    # Atari) or take the argmax. Sampling is what makes the return dial work on mixed data: where the data
    # at "20 to go" acted almost at random, the model predicts ~50/50 and must act so to get 20; argmax
    # turns every 51/49 into a fixed choice (here: the heuristic's) and every target into the same policy.
    sample_actions: bool = True
    action_seed: int = 0  # seeds the action sampling at every policy.reset(), so evaluation repeats
    # Matmul precision in training: "fp32", "bf16" (autocast; weights and optimizer stay fp32) or "auto"
    # (bf16 where the hardware does it natively: a CUDA GPU with bf16, a CPU with AMX; else fp32).
    # Acting always runs in fp32.
    precision: str = "auto"


def resolve_precision(precision: str, device: torch.device) -> str:
    """"auto" -> "bf16" on hardware with native bf16 matmuls (several times faster there), else "fp32"."""
    if precision not in ("auto", "fp32", "bf16"):
        raise ValueError(f"precision must be 'auto', 'fp32' or 'bf16', got '{precision}'")
    if precision != "auto":
        return precision
    return "bf16" if native_bf16_matmul(device) else "fp32"


# ---------------------------------------------------------------------- the model
def causal_mask(n_tokens: int, device: str | torch.device | None = None) -> torch.Tensor:
    """(n_tokens, n_tokens) bool, True at [i, j] where the output at token i (query) may use token j (key):
    j <= i, the token itself and those before it, never a later one (lower triangle, diagonal included)."""
    return torch.ones(n_tokens, n_tokens, dtype=torch.bool, device=device).tril()


class CausalSelfAttention(nn.Module):
    """Multi-head self-attention where token i sees tokens j <= i only (and no padding)."""

    def __init__(self, d: int, n_heads: int, dropout: float):
        super().__init__()
        assert d % n_heads == 0, f"embed_dim {d} must be divisible by n_heads {n_heads}"
        self.n_heads = n_heads
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.attn_drop, self.resid_drop = nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor, queries: slice | None = None) -> torch.Tensor:
        """x (B, L, d); attn_mask (B or 1, 1, L, L) additive: 0 where query i may see key j, -inf elsewhere.

        `queries`: compute the outputs of these positions only (all keys are still attended to).
        """
        B, L, d = x.shape
        hd = d // self.n_heads
        if queries is None:
            q, k, v = self.qkv(x).view(B, L, 3, self.n_heads, hd).permute(2, 0, 3, 1, 4)
        else:  # q from the selected tokens only, k and v from all of them
            xq = x[:, queries]
            q = F.linear(xq, self.qkv.weight[:d], self.qkv.bias[:d]).view(B, -1, self.n_heads, hd).transpose(1, 2)
            k, v = F.linear(x, self.qkv.weight[d:], self.qkv.bias[d:]).view(B, L, 2, self.n_heads, hd).permute(
                2, 0, 3, 1, 4)
            attn_mask = attn_mask[:, :, queries]
        # softmax(q k^T / sqrt(d_head) + mask) v, written out: at L = 3K = 60 tokens this is faster on the
        # CPU than the fused kernels (whose backward with a mask is slow for short sequences).
        att = (q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(hd)) + attn_mask
        att = self.attn_drop(torch.softmax(att, dim=-1))
        y = (att @ v).transpose(1, 2).reshape(B, q.shape[2], d)
        return self.resid_drop(self.proj(y))


class Block(nn.Module):
    """Pre-LN transformer block: x + Attn(LN(x)), then x + MLP(LN(x)) with a 4x GELU MLP."""

    def __init__(self, d: int, n_heads: int, dropout: float):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = CausalSelfAttention(d, n_heads, dropout)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor, queries: slice | None = None) -> torch.Tensor:
        """`queries`: return only these positions (the last block computes just the state tokens)."""
        h = self.attn(self.ln1(x), attn_mask, queries)
        x = (x if queries is None else x[:, queries]) + h
        return x + self.mlp(self.ln2(x))


class DecisionTransformer(nn.Module):
    """GPT over (R_t, s_t, a_t) tokens; returns the action prediction read at each state token.

    forward(returns_to_go (B,K), states (B,K,obs_dim), actions (B,K) long | (B,K,act_dim), timesteps (B,K)
    long, mask (B,K) bool or None) -> (B, K, n_actions) logits or (B, K, act_dim) actions in
    [-max_action, max_action], read at the state tokens. `mask[b, t]` is False at left-padding; None means
    no padding. `all_tokens=True` returns the head's output at every token instead, (B, 3K, ...) in the
    order R_1, s_1, a_1, R_2, ... (exercise 3 asks the learner to pick the right ones).
    """

    def __init__(self, obs_dim: int, act_dim: int, discrete: bool, n_actions: int | None = None,
                 embed_dim: int = 128, n_layers: int = 3, n_heads: int = 4, context: int = 20,
                 dropout: float = 0.1, max_timestep: int = 1000, max_action: float = 1.0):
        super().__init__()
        self.discrete, self.context, self.max_timestep = discrete, context, max_timestep
        self.max_action = max_action
        d = embed_dim
        self.embed_return = nn.Linear(1, d)
        self.embed_state = nn.Linear(obs_dim, d)
        # Discrete actions are symbols (an embedding); continuous ones are vectors (a linear map).
        self.embed_action = nn.Embedding(n_actions, d) if discrete else nn.Linear(act_dim, d)
        self.embed_timestep = nn.Embedding(max_timestep, d)  # the position in the *episode*, added to all 3
        self.embed_ln = nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList(Block(d, n_heads, dropout) for _ in range(n_layers))
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Linear(d, n_actions if discrete else act_dim)
        self.causal_mask = causal_mask  # (n_tokens, device) -> (L, L) bool; exercise 3 puts the learner's here
        self.apply(self._init)

    @staticmethod
    def _init(m: nn.Module) -> None:
        # GPT-2 initialisation: N(0, 0.02) weights, zero biases.
        if isinstance(m, (nn.Linear, nn.Embedding)):
            nn.init.normal_(m.weight, mean=0.0, std=0.02)
            if isinstance(m, nn.Linear) and m.bias is not None:
                nn.init.zeros_(m.bias)

    def forward(self, returns_to_go: torch.Tensor, states: torch.Tensor, actions: torch.Tensor,
                timesteps: torch.Tensor, mask: torch.Tensor | None = None, all_tokens: bool = False) -> torch.Tensor:
        B, K = returns_to_go.shape
        t_emb = self.embed_timestep(timesteps.clamp(0, self.max_timestep - 1))
        r_tok = self.embed_return(returns_to_go.unsqueeze(-1)) + t_emb
        s_tok = self.embed_state(states) + t_emb
        a_tok = self.embed_action(actions) + t_emb
        # Interleave to R_1, s_1, a_1, R_2, ...: (B, K, 3, d) -> (B, 3K, d).
        x = torch.stack((r_tok, s_tok, a_tok), dim=2).reshape(B, 3 * K, -1)
        x = self.drop(self.embed_ln(x))
        L = 3 * K
        allowed = self.causal_mask(L, device=x.device)[None]  # causal: key j <= query i
        if mask is not None:
            key_ok = mask.repeat_interleave(3, dim=1)  # (B, 3K): the 3 tokens of a step share its mask
            # Query i may attend key j iff j <= i and j is not padding; a padding query attends to itself
            # only (its output is never read, but an all-masked row would give NaN).
            allowed = (allowed & key_ok[:, None, :]) | torch.eye(L, dtype=torch.bool, device=x.device)
        attn_mask = torch.zeros(allowed.shape, dtype=x.dtype, device=x.device).masked_fill_(~allowed, -math.inf)
        attn_mask = attn_mask.unsqueeze(1)  # (B or 1, 1, L, L), broadcast over heads
        for block in self.blocks[:-1]:
            x = block(x, attn_mask)
        # Only the state tokens s_t (positions 1, 4, 7, ...) are read: they have seen R_<=t, s_<=t, a_<t.
        # (The token of a_t has seen a_t itself; the token of R_t has not seen s_t yet.) The last block
        # computes just those outputs (a third of its queries, MLP and dropout).
        x = self.blocks[-1](x, attn_mask, queries=None if all_tokens else slice(1, None, 3))
        h = self.ln_f(x)
        out = self.head(h)
        return out if self.discrete else self.max_action * torch.tanh(out)


# ---------------------------------------------------------------------- windows of trajectories
@dataclass
class TrajectoryBatch:
    """B windows of K steps (left-padded): what the model reads, scaled as it reads them."""

    returns_to_go: torch.Tensor  # (B, K) float, R_t / rtg_scale, to the end of the episode
    states: torch.Tensor  # (B, K, obs_dim) float, as in the data (the agent normalizes them)
    actions: torch.Tensor  # (B, K) long | (B, K, act_dim) float
    timesteps: torch.Tensor  # (B, K) long, step within the episode (clamped to the embedding)
    mask: torch.Tensor  # (B, K) bool, False at padding

    def __len__(self) -> int:
        return self.returns_to_go.shape[0]


class TrajectorySampler:
    """Windows of K consecutive steps of one episode, all built on the dataset's device, no loop over B.

    The window's *last* step is drawn uniformly from all N transitions, so every step is a window's end
    equally often; steps before the episode's start become left-padding (mask False, zeros). Episodes
    shorter than K are therefore kept, as padded windows. With fewer episodes than `batch_size` the batch
    simply holds several windows of the same episode (windows are drawn per step, not per episode).
    States come out as they are in the data: the agent's normalizer (the one its policy acts with)
    normalizes them in `loss`.
    """

    def __init__(self, dataset: OfflineDataset, context: int, batch_size: int, rtg_scale: float,
                 max_timestep: int, seed: int = 0, returns_to_go: torch.Tensor | None = None):
        """`returns_to_go` (N,), unscaled: the R_t each row's token holds instead of the data's suffix sums (the
        returns-to-go a policy conditioned on a target would have had along the log: `conditioned_returns_to_go`)."""
        if len(dataset) == 0:
            raise ValueError("TrajectorySampler: the dataset has no transitions")
        self.dataset, self.context, self.batch_size = dataset, int(context), int(batch_size)
        self.rtg_scale, self.max_timestep = float(rtg_scale), int(max_timestep)
        dev = dataset.device
        self.generator = torch.Generator(device=dev).manual_seed(seed)
        # Scaled once, up front: returns-to-go are suffix sums to the end of each row's *episode*
        # (OfflineDataset.returns_to_go), R_t = r_t + r_{t+1} + ... + r_T, whatever window is cut later.
        self.states = dataset.observations
        self.rtg = (dataset.returns_to_go if returns_to_go is None else returns_to_go) / self.rtg_scale
        self.timesteps = dataset.timesteps.clamp(max=self.max_timestep - 1)
        self.start_of = dataset.episode_starts[dataset.episode_ids]  # (N,) first index of each row's episode
        self.offsets = torch.arange(-context + 1, 1, device=dev)  # (K,): -K+1 .. 0

    def window(self, end: torch.Tensor) -> TrajectoryBatch:
        """The windows ending at transition indices `end` (B,)."""
        idx = end[:, None] + self.offsets  # (B, K)
        valid = idx >= self.start_of[end][:, None]  # before the episode's start: padding
        idx = torch.where(valid, idx, end[:, None])  # any in-range index; zeroed below
        ds = self.dataset
        states = self.states[idx] * valid[..., None]
        actions = ds.actions[idx]
        actions = actions * valid if ds.discrete else actions * valid[..., None]
        return TrajectoryBatch(returns_to_go=self.rtg[idx] * valid, states=states, actions=actions,
                               timesteps=self.timesteps[idx] * valid, mask=valid)

    def sample(self) -> TrajectoryBatch:
        end = torch.randint(len(self.dataset), (self.batch_size,), generator=self.generator,
                            device=self.dataset.device)
        return self.window(end)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])


# ---------------------------------------------------------------------- the agent
def action_loss(pred: torch.Tensor, batch: TrajectoryBatch, discrete: bool) -> torch.Tensor:
    """Masked supervised loss: the prediction read at s_t against a_t (same index t, no shift).

    pred: (B, K, n_actions) logits or (B, K, act_dim) actions, as DecisionTransformer.forward reads them at
    the state tokens. Padded steps (mask False) count for nothing; the mean is over the real steps.
    """
    w = batch.mask.float()
    if discrete:
        per_step = F.cross_entropy(pred.flatten(0, 1), batch.actions.flatten(), reduction="none").view_as(w)
    else:
        per_step = (pred - batch.actions).pow(2).mean(-1)
    return (per_step * w).sum() / w.sum().clamp(min=1.0)


@torch.no_grad()
def dataset_loss(agent: "DecisionTransformerAgent", dataset: OfflineDataset, batch_size: int = 256) -> float:
    """The action loss over every window of `dataset` (each transition ends one window, as training draws
    them), with the model in eval mode (no dropout): the number to compare between the training data and
    fresh episodes of the same behaviour (a held-out loss far above the training loss is memorisation)."""
    c = agent.config
    sampler = TrajectorySampler(dataset.to(agent.device), c.context, batch_size, c.rtg_scale, c.max_timestep)
    was_training = agent.model.training
    agent.model.eval()
    total, steps = 0.0, 0.0
    for start in range(0, len(dataset), batch_size):  # over batches of windows; each batch is one forward
        batch = sampler.window(torch.arange(start, min(start + batch_size, len(dataset)), device=agent.device))
        real = float(batch.mask.sum())
        total += float(action_loss(agent.predict(batch), batch, agent.discrete)) * real
        steps += real
    agent.model.train(was_training)
    return total / steps


def default_rtg_scale(best_return: float) -> float:
    """The power of ten just below the best return (at least 1): 500 -> 100, 3500 -> 1000."""
    return float(10 ** math.floor(math.log10(max(best_return, 1.0)))) if best_return >= 10 else 1.0


class DecisionTransformerAgent:
    """The training-loop protocol (see offline_rl.training) around a DecisionTransformer.

    Plain sizes and hyper-parameters (keyword arguments replace single fields of `config`):
        agent = DecisionTransformerAgent(obs_dim=4, n_actions=2, target_return=500, context=10)
        agent = DecisionTransformerAgent(obs_dim=45, action_dim=24)   # continuous actions in [-1, 1]
    or everything a dataset knows (sizes, observation statistics, RTG scale, target, episode length):
        agent = DecisionTransformerAgent.from_spec(spec)
    `obs_mean` / `obs_std` are the data's observation statistics; without them states go in as they are.
    Unset data-dependent fields are resolved here and stored in `config` (rtg_scale: the power of ten below
    target_return, or 1; max_timestep: 1000), so `dataclasses.asdict(agent.config)` rebuilds the same agent.
    """

    Config = DTConfig

    def __init__(self, obs_dim: int, n_actions: int | None = None, action_dim: int | None = None,
                 config: DTConfig | None = None, device: str | torch.device = "cpu",
                 obs_mean: Sequence[float] | torch.Tensor | None = None,
                 obs_std: Sequence[float] | torch.Tensor | None = None, action_low: Sequence[float] | None = None,
                 action_high: Sequence[float] | None = None, **hyperparameters: Any):
        if (n_actions is None) == (action_dim is None):
            raise ValueError("DecisionTransformerAgent needs exactly one of n_actions (discrete actions, e.g. "
                             "n_actions=2 for CartPole) or action_dim (continuous actions in the box [action_low, "
                             "action_high], default [-1, 1])")
        config = config or self.Config()
        c = dataclasses.replace(config, **hyperparameters) if hyperparameters else dataclasses.replace(config)
        if c.rtg_scale is None:
            c.rtg_scale = default_rtg_scale(c.target_return) if c.target_return else 1.0
        if c.max_timestep is None:
            c.max_timestep = 1000
        c.betas = tuple(c.betas)
        self.config = c
        self.device = get_device(str(device))
        self.discrete = n_actions is not None
        self.obs_dim, self.n_actions = int(obs_dim), (int(n_actions) if self.discrete else None)
        self.action_dim = 1 if self.discrete else int(action_dim)
        self.max_action = action_bound(action_low, action_high)  # the model outputs max_action * tanh(.)
        self.normalizer = ObsNormalizer.for_data(self.obs_dim, obs_mean, obs_std, c.normalize_obs).to(self.device)
        self.model = DecisionTransformer(
            self.obs_dim, self.action_dim, self.discrete, self.n_actions, embed_dim=c.embed_dim,
            n_layers=c.n_layers, n_heads=c.n_heads, context=c.context, dropout=c.dropout,
            max_timestep=c.max_timestep, max_action=self.max_action).to(self.device)
        # Weight decay on the linear maps' weights only (minGPT's rule): not biases, layer norms, embeddings.
        decay = [m.weight for m in self.model.modules() if isinstance(m, nn.Linear)]
        decay_ids = {id(p) for p in decay}
        no_decay = [p for p in self.model.parameters() if id(p) not in decay_ids]
        self.optimizer = make_adam([{"params": decay, "weight_decay": c.weight_decay},
                                    {"params": no_decay, "weight_decay": 0.0}], lr=c.lr, betas=c.betas,
                                   decoupled=True, fused=c.fused_adam)
        self.precision = resolve_precision(c.precision, self.device)
        warmup = max(1, c.warmup_steps)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda s: min(1.0, (s + 1) / warmup))
        self.step = 0

    @classmethod
    def from_spec(cls, spec: DatasetSpec, config: DTConfig | None = None, device: str | torch.device = "cpu",
                  **hyperparameters: Any) -> "DecisionTransformerAgent":
        """The agent for a dataset: its sizes and observation statistics; unset, the RTG scale (the power of
        ten below the best return), the target (the best return) and the timestep embedding's size (the
        longest episode or the env's limit) come from the data."""
        c = config or cls.Config()
        c = dataclasses.replace(c, **hyperparameters) if hyperparameters else dataclasses.replace(c)
        if c.rtg_scale is None:
            c.rtg_scale = default_rtg_scale(spec.return_max)
        if c.target_return is None:
            c.target_return = float(spec.return_max)
        if c.max_timestep is None:
            c.max_timestep = int(max(spec.max_episode_steps or 0, spec.episode_length_max))
        if spec.discrete:
            return cls(spec.obs_dim, n_actions=spec.n_actions, config=c, device=device, obs_mean=spec.obs_mean,
                       obs_std=spec.obs_std)
        return cls(spec.obs_dim, action_dim=spec.action_dim, config=c, device=device, obs_mean=spec.obs_mean,
                   obs_std=spec.obs_std, action_low=spec.action_low, action_high=spec.action_high)

    def predict(self, batch: TrajectoryBatch, all_tokens: bool = False) -> torch.Tensor:
        """The model's output on a batch of windows (states normalized here, with the policy's normalizer)."""
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            pred = self.model(batch.returns_to_go, self.normalizer(batch.states), batch.actions, batch.timesteps,
                              batch.mask, all_tokens=all_tokens)
        return pred.float()

    def losses(self, batch: TrajectoryBatch) -> dict[str, torch.Tensor]:
        """The action loss (prediction at s_t against a_t, padding masked; with its graph) and metrics."""
        pred = self.predict(batch)
        out = {"loss_action": action_loss(pred, batch, self.discrete)}
        if self.discrete:
            w = batch.mask.float()
            out["action_accuracy"] = ((pred.detach().argmax(-1) == batch.actions).float() * w).sum() / w.sum()
        return out

    def loss(self, batch: TrajectoryBatch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The action loss and the detached metrics."""
        return total_loss(self.losses(batch))

    def train_step(self, batch: TrajectoryBatch) -> dict[str, torch.Tensor]:
        self.model.train()
        loss, metrics = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        return {**metrics, "grad_norm": grad_norm.detach()}

    def heldout_metrics(self, dataset: OfflineDataset) -> dict[str, float]:
        """The action loss on every window of `dataset` (dropout off; `dataset_loss`): with episodes held out of
        training (`offline-rl train dt --holdout 0.2`), the number that says when more steps only memorise."""
        return {"heldout_loss_action": dataset_loss(self, dataset)}

    def policy(self, target_return: float | None = None) -> "DTPolicy":
        """The acting policy, conditioned on `target_return` (default: config.target_return)."""
        target = self.config.target_return if target_return is None else target_return
        if target is None:
            raise ValueError("no target return: pass policy(target_return=...) or build the agent with "
                             "target_return=... (from_spec uses the best return in the data)")
        return DTPolicy(self, target)

    _NETS = ("model", "normalizer")

    def state_dict(self) -> dict[str, Any]:
        return agent_state(self, self._NETS, scheduler=self.scheduler.state_dict())

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_agent_state(self, state, self._NETS)
        self.scheduler.load_state_dict(state["scheduler"])


# ---------------------------------------------------------------------- acting
def next_return_to_go(returns_to_go: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor,
                      target_return: float) -> torch.Tensor:
    """R_{t+1} = R_t - r_t: what is still to come after reward r_t; a finished episode restarts at the target.

    All (n,) tensors, one entry per environment; unscaled returns (the policy divides by rtg_scale).
    """
    return torch.where(dones, torch.full_like(returns_to_go, float(target_return)), returns_to_go - rewards)


class DTPolicy:
    """Acts in n environments at once, each with its own history of the last K steps.

    R_1 = target; after reward r_t, R_{t+1} = R_t - r_t (`observe`, through `self.rtg_update`, which is
    `next_return_to_go`). An env whose episode ended gets its history cleared and its target reset; with
    SAME_STEP autoreset the next observation it is shown is already the new episode's first one.
    """

    def __init__(self, agent: DecisionTransformerAgent, target_return: float):
        self.agent, self.model, self.target_return = agent, agent.model, float(target_return)
        self.K, self.device = agent.config.context, agent.device
        self.scale = float(agent.config.rtg_scale)
        self.rtg_update = next_return_to_go
        self.reset(1)

    def reset(self, n_envs: int) -> None:
        K, dev, agent = self.K, self.device, self.agent
        self.n = n_envs
        self.states = torch.zeros(n_envs, K, agent.obs_dim, device=dev)  # normalized, as the model reads them
        self.actions = (torch.zeros(n_envs, K, dtype=torch.long, device=dev) if agent.discrete
                        else torch.zeros(n_envs, K, agent.action_dim, device=dev))
        self.returns_to_go = torch.zeros(n_envs, K, device=dev)  # unscaled R_t, for reading
        self.timesteps = torch.zeros(n_envs, K, dtype=torch.long, device=dev)
        self.mask = torch.zeros(n_envs, K, dtype=torch.bool, device=dev)
        self.target = torch.full((n_envs,), self.target_return, device=dev)  # R_t of the coming step
        self.t = torch.zeros(n_envs, dtype=torch.long, device=dev)
        self.generator = torch.Generator(device=dev).manual_seed(agent.config.action_seed)

    @staticmethod
    def _push(buf: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
        """Drop the oldest step, append `new` as the latest: (n, K, ...) -> (n, K, ...)."""
        return torch.cat([buf[:, 1:], new.unsqueeze(1)], dim=1)

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            self.model.eval()
            s = torch.as_tensor(obs, dtype=torch.float32, device=self.device).view(self.n, -1)
            self.states = self._push(self.states, self.agent.normalizer(s))
            self.actions = self._push(self.actions, torch.zeros_like(self.actions[:, 0]))  # a_t: unknown yet
            self.returns_to_go = self._push(self.returns_to_go, self.target)
            self.timesteps = self._push(self.timesteps, self.t)
            self.mask = self._push(self.mask, torch.ones_like(self.mask[:, 0]))
            pred = self.model(self.returns_to_go / self.scale, self.states, self.actions, self.timesteps,
                              self.mask)[:, -1]
            if not self.agent.discrete:
                a = pred
            elif self.agent.config.sample_actions:  # a_t ~ softmax(logits)
                a = torch.multinomial(torch.softmax(pred.float(), -1), 1, generator=self.generator).squeeze(-1)
            else:
                a = pred.argmax(-1)
            self.actions[:, -1] = a  # causal: the prediction at s_t never saw this token
            return a.cpu().numpy()

    def observe(self, rewards: np.ndarray, dones: np.ndarray) -> None:
        r = torch.as_tensor(np.asarray(rewards, dtype=np.float32), device=self.device)
        d = torch.as_tensor(np.asarray(dones, dtype=bool), device=self.device)
        self.target = self.rtg_update(self.target, r, d, self.target_return)
        self.t = torch.where(d, torch.zeros_like(self.t), self.t + 1)
        self.mask = self.mask & ~d[:, None]  # a finished episode's history is forgotten


# ---------------------------------------------------------------------- acting along a log
def conditioned_returns_to_go(dataset: OfflineDataset, target_return: float) -> torch.Tensor:
    """(N,) R_t = target - sum_{k < t} r_k along each logged episode: the returns-to-go `DTPolicy` would hold at
    every row, had it taken the logged actions and received the logged rewards (R_0 = target, R_{t+1} = R_t - r_t).
    Summed in float64 (the policy subtracts step by step in float32: equal for whole-number rewards, to
    round-off otherwise)."""
    rewards = dataset.rewards.double()
    through = torch.cumsum(rewards, 0)  # sum_{k <= t} over the whole log
    start = dataset.episode_starts[dataset.episode_ids]
    before = through - rewards - (through[start] - rewards[start])  # sum_{k < t} within the row's episode
    return (float(target_return) - before).float()


@torch.no_grad()
def greedy_actions_on_log(agent: DecisionTransformerAgent, dataset: OfflineDataset,
                          target_return: float | None = None, batch_size: int = 1024
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """(at_rows, at_next): the action the DT's greedy rule takes (the argmax of its logits, or its continuous
    action) given the log's own context window, at every row's state s_t and at every row's next state s'_t.

    The windows are the training windows (`TrajectorySampler.window`, every row ending one) with the
    returns-to-go of `policy(target_return)` along the log (`conditioned_returns_to_go`; default target:
    config.target_return, the one the DT is evaluated with). The window at s'_t is the one at s_t moved on by one
    step: its oldest step dropped, (R_t - r_t, s'_t, timestep t + 1) appended. The action token of the last step
    is the logged one, which the prediction at its state never sees (causal attention), as the policy's
    placeholder is not. In fp32 with dropout off, as `DTPolicy.act` acts: a rollout that replays the logged
    actions takes these actions at every step (tests/test_decision_transformer.py). Batches of `batch_size`
    windows; (N,) long actions (discrete) or (N, act_dim).
    """
    c = agent.config
    target = c.target_return if target_return is None else target_return
    if target is None:
        raise ValueError("greedy_actions_on_log: no target return; pass target_return=... (the DT's policy needs one)")
    if len(dataset) == 0:
        raise ValueError("greedy_actions_on_log: the log has no transitions")
    data = dataset.to(agent.device)
    rtg = conditioned_returns_to_go(data, target)
    sampler = TrajectorySampler(data, c.context, batch_size, c.rtg_scale, c.max_timestep, returns_to_go=rtg)
    next_rtg = (rtg - data.rewards.float()) / sampler.rtg_scale  # R_{t+1} = R_t - r_t, scaled as the window's
    next_t = (data.timesteps + 1).clamp(max=sampler.max_timestep - 1)
    was_training = agent.model.training
    agent.model.eval()

    def act(batch: TrajectoryBatch) -> torch.Tensor:
        pred = agent.model(batch.returns_to_go, agent.normalizer(batch.states), batch.actions, batch.timesteps,
                           batch.mask)[:, -1]
        return pred.argmax(-1) if agent.discrete else pred

    step = DTPolicy._push  # drop the oldest step, append the new one
    at_rows, at_next = [], []
    try:
        for end in torch.arange(len(data), device=data.device).split(batch_size):  # batches of windows, not rows
            now = sampler.window(end)
            at_rows.append(act(now))
            placeholder = torch.zeros_like(now.actions[:, -1])
            at_next.append(act(TrajectoryBatch(
                returns_to_go=step(now.returns_to_go, next_rtg[end]),
                states=step(now.states, data.next_observations[end]), actions=step(now.actions, placeholder),
                timesteps=step(now.timesteps, next_t[end]), mask=step(now.mask, torch.ones_like(now.mask[:, -1])))))
    finally:
        agent.model.train(was_training)
    return torch.cat(at_rows), torch.cat(at_next)


# ---------------------------------------------------------------------- construction
PRESETS: dict[str, dict] = {
    # CORL's DT for the D4RL locomotion/Adroit tasks uses these (plus context 20 as the default).
    "corl": {"lr": 1e-4, "warmup_steps": 10_000, "batch_size": 64},
    # CartPole-sized (lesson 4, exercise 3): a quarter of the default width, a third of its cost per step.
    "small": {"embed_dim": 64, "n_layers": 2, "n_heads": 4, "lr": 6e-4, "warmup_steps": 100},
    # Small and quick, for tests and --quick lessons.
    "tiny": {"embed_dim": 32, "n_layers": 1, "n_heads": 2, "context": 10, "dropout": 0.0, "lr": 1e-3,
             "warmup_steps": 10},
    # Lesson 6's DT: the small model with a context of 10 steps, acting by the most likely action (argmax) as
    # every method there does, where the default samples (lesson 4's return dial).
    "course": {"embed_dim": 64, "n_layers": 2, "n_heads": 4, "lr": 6e-4, "warmup_steps": 100, "context": 10,
               "sample_actions": False},
}


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset: OfflineDataset | None = None, **overrides) -> DecisionTransformerAgent:
    """A Decision Transformer for `spec` (`offline-rl train dt`); `preset` then `overrides` replace config fields.

    The fields learned from the data (rtg_scale, target_return, max_timestep) are resolved by `from_spec`
    and stored in the config, so `offline-rl evaluate` (make_agent(spec, **saved_config)) rebuilds the same
    agent without the dataset. States are normalized with spec.obs_mean / obs_std.
    """
    return DecisionTransformerAgent.from_spec(spec, make_config(DTConfig, preset, PRESETS, overrides, "dt"), device)


def make_sampler(dataset: OfflineDataset, agent: DecisionTransformerAgent, seed: int = 0) -> TrajectorySampler:
    """Windows of the agent's context and batch size, RTG scaled by its rtg_scale."""
    c = agent.config
    return TrajectorySampler(dataset.to(agent.device), c.context, c.batch_size, c.rtg_scale, c.max_timestep,
                             seed=seed)
