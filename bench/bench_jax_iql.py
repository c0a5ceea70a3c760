"""The fastest peer: the same continuous IQL update in JAX + optax, checked equal to our `train_step` to
round-off, then timed against it on one pinned core (issue 18, "Speed through the one loop").

The JAX update is offline_rl/algos/iql_continuous.py's `tutorial` preset written in jax.numpy, the same
networks, losses and optimizer (the official IQL is JAX):
    V(s): MLP [128, 128] ReLU;  Q_1, Q_2(s, a): the twin critics as one batched matmul (like EnsembleQ);
    pi(a | s): tanh-Normal, loc and scale = 0.1 + softplus(raw) from one MLP, log-prob of the data's actions
    with the tanh Jacobian (TanhNormalActor.log_prob), so the losses draw no noise;
    L_V = expectile(min_i Q_target_i(s, a) - V(s), 0.7),  L_Q = sum_i mean (r + g (1 - d) V(s') - Q_i)^2,
    L_pi = -mean(min(exp(3 (min_i Q_target_i - V)), 100) log pi(a | s));
    one Adam (optax, 3e-4) over V, Q and the actor on L_V + L_Q + L_pi (the three touch disjoint parameters,
    so one gradient of the sum is the three gradients), then Q_target <- Q_target + 0.005 (Q - Q_target).

1. Equality: the JAX parameters are copied from a fresh agent's torch tensors, both take one update on the
   same pen batch, and the losses, the metrics, the gradients and every updated parameter (Q_target included)
   must agree to float32 round-off (tests/roundoff.py's bound for one step; tests/test_bench_jax.py runs the
   same check on a tiny random batch).
2. Timing, in one process pinned to one core, every variant in alternating blocks of about `--block-seconds`
   (rounds of one block each; a block's rate is divided by the JAX jitted block of the same round, medians
   over rounds), per CPU-second (`time.process_time`, all of the process's threads) and per wall-second:
   - `jax_jit`: one jitted update per call (the batch gathered inside the jitted function from the dataset's
     device arrays by pre-generated indices; the state buffers donated), `block_until_ready` at the block's end;
   - `jax_scan10`: 10 updates per call with `lax.scan` over 10 rows of pre-generated indices;
   - `eager`: our `agent.train_step(sampler.sample())`, the sampler `offline-rl train iql` uses (a gather of the
     five fields by an epoch permutation, a new `randperm` every epoch), one metric read at the block's end;
   - `compiled`: the same after `offline_rl.updaters.compile_agent(agent, whole_step=False)`: the loss compiled
     (forward and backward), the fused Adam and Polyak eager (what `train --compile` applied before issue 30);
   - `functional`: after `compile_agent(agent)` (what `train --compile` applies): `offline_rl.functional_step.
     FunctionalStep`, the whole update (the agent's own loss, torch.func.grad, Adam and Polyak in `_foreach` ops)
     as one pure function under torch.compile(fullgraph=True);
   - `functional_4` (bench only, the analogue of `lax.scan`): 4 of `FunctionalStep`'s updates in one compiled call
     (`steps_per_call`: a function of 4 batches and the 4 steps' learning rates, under torch.compile(fullgraph=True)),
     checked equal to 8 single updates before timing; it stays here unless it pays;
   - `matmul_floor`: the eager step's matrix products alone (bench/bench_speed.py's `MatmulReplay`, shapes and
     strides recorded with torch.profiler), the fp32 floor of a step on this core;
   - `xla_matmul_floor`: the same products (shapes) in one jitted JAX function: whether XLA's kernels are faster;
   - `sampler`: our `sampler.sample()` alone, so the sampling inside the torch rows can be read off.
   The JAX indices come from the same EpochSampler (the first `--index-pool` batches, cycled): generating
   them is timed for neither JAX row, gathering by them is timed in both JAX rows as in ours.

   The cold compile of each form (its first call, wall seconds: Inductor's FX graph cache warm or not, as the
   record's `inductor_cache` says) is recorded beside the steady rates.
3. `--mkl-shim` (a measured ceiling, never a default): the same run with oneMKL's CPU-vendor check answered
   "Intel" by a one-function shared library, `int mkl_serv_intel_cpu_true(void) { return 1; }`, compiled with
   gcc into a temporary folder at run time and loaded with LD_PRELOAD, so oneMKL runs its AVX-512 sgemm on an
   AMD CPU that has AVX-512 (issue 30). Written to bench/results/jax_iql_mkl_shim.json.

    python bench/bench_jax_iql.py                  # about 10 minutes idle (3 rounds of 5 s at load 7: 18 min)
    python bench/bench_jax_iql.py --mkl-shim       # the same with oneMKL's AVX-512 sgemm forced on
Writes bench/results/jax_iql.json; `--update-readme` rewrites the section between the jax-iql markers of
bench/README.md from it (`--table-only` does that from an existing JSON, running nothing).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
START = "<!-- jax-iql:start (bench/bench_jax_iql.py --update-readme writes this) -->"
END = "<!-- jax-iql:end -->"
# issues 18 and 30: per CPU-second on one core, x JAX's jitted update
TARGETS = {"functional": 1.0, "eager": 0.8}
XLA_SINGLE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
NAMES = {"jax_jit": "JAX, one jitted update per call", "jax_scan10": "JAX, 10 updates per call (`lax.scan`)",
         "eager": "offline-rl `train_step`, eager",
         "compiled": "offline-rl, the loss compiled (`compile_agent(agent, whole_step=False)`)",
         "functional": "offline-rl, the whole update compiled (`compile_agent`, `--compile`: `FunctionalStep`)",
         "functional_4": "offline-rl, 4 whole updates per compiled call (bench only, `steps_per_call`)",
         "matmul_floor": "the eager step's matmuls alone (the floor)",
         "xla_matmul_floor": "the same matmuls in one jitted JAX call (XLA's floor)",
         "sampler": "our sampler alone (batches)"}


def pin_to_one_core(core: int) -> dict[str, str]:
    """Pin the process to `core` and make torch (OpenMP, MKL) and XLA single-threaded; returns what was set.

    Call it before torch or jax is imported: their thread pools are sized when created, and threads started
    later inherit this thread's affinity, so everything the process runs shares the one core.
    """
    if "torch" in sys.modules or "jax" in sys.modules:
        raise RuntimeError("pin_to_one_core must run before torch or jax is imported")
    os.sched_setaffinity(0, {core})
    env = {"OFFLINE_RL_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {XLA_SINGLE_THREAD}".strip()}
    os.environ.update(env)
    return {**env, "sched_setaffinity": str(sorted(os.sched_getaffinity(0)))}


def relaunch_with_mkl_shim(argv: list[str]) -> None:
    """Run this script again with bench/bench_matmul_path.py's one-function shim in LD_PRELOAD (built with gcc
    into a temporary folder; oneMKL then takes its AVX-512 sgemm on an AMD CPU). A measured ceiling for bench/
    only: it replaces a function of the vendor's library, which no package default may do."""
    import tempfile

    sys.path.insert(0, str(HERE))
    from bench_matmul_path import build_shim

    shim = build_shim(Path(tempfile.mkdtemp(prefix="mkl_shim_")))
    env = {**os.environ, "LD_PRELOAD": f"{shim} {os.environ.get('LD_PRELOAD', '')}".strip(), "OFFLINE_RL_MKL_SHIM": "1"}
    os.execve(sys.executable, [sys.executable, str(Path(__file__).resolve()), *argv], env)


def use_fresh_inductor_cache() -> str:
    """Point Inductor's caches (FX graph, AOTAutograd) at an empty temporary folder, so the recorded compile
    times are cold ones (call before torch is imported). Returns the folder's name (not its path)."""
    import tempfile

    folder = tempfile.mkdtemp(prefix="inductor_cold_")
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = folder
    return Path(folder).name


def inductor_cache_state() -> str:
    """How the compile times were measured: with a fresh (cold) Inductor cache, or the user's (maybe warm)."""
    name = Path(os.environ.get("TORCHINDUCTOR_CACHE_DIR", "")).name
    return "cold (a fresh cache folder)" if name.startswith("inductor_cold_") else "the user's cache (maybe warm)"


def compile_times(r: dict[str, Any]) -> str:
    """The cold compiles of the record, in words (older records have fewer of them)."""
    if "functional_compile_seconds" in r:
        parts = [f"the loss-only compile {r['torch_compile_seconds']:.0f} s ({r['torch_compile_cpu_seconds']:.0f} "
                 f"CPU-s)", f"the whole update (`FunctionalStep`) {r['functional_compile_seconds']:.0f} s "
                 f"({r['functional_compile_cpu_seconds']:.0f} CPU-s)"]
        if "functional_4_compile_seconds" in r:
            parts.append(f"{STEPS_PER_CALL} whole updates per call {r['functional_4_compile_seconds']:.0f} s "
                         f"({r['functional_4_compile_cpu_seconds']:.0f} CPU-s)")
    else:
        parts = [f"`compile_agent` {r['torch_compile_seconds']:.0f} s"]
    if "jax_jit_compile_seconds" in r:
        parts.append(f"JAX's jit {r['jax_jit_compile_seconds']:.1f} s and its `lax.scan` of 10 "
                     f"{r['jax_scan10_compile_seconds']:.1f} s")
    else:
        parts.append(f"the two JAX jits {r['jax_compile_seconds']:.1f} s")
    return (f"First-call compile times (wall seconds, not in the rates; CPU-s: this process only, without "
            f"Inductor's compile workers; Inductor cache: {r.get('inductor_cache', 'not recorded')}): "
            f"{', '.join(parts)}.")


# ---------------------------------------------------------------------------------------------------- the JAX IQL
def _layers(module) -> list:
    """The affine layers of an MLP (nn.Linear, in order) or of EnsembleQ (its EnsembleLinear layers, then out)."""
    import torch.nn as nn

    return [*module.layers, module.out] if hasattr(module, "layers") else \
        [m for m in module.modules() if isinstance(m, nn.Linear)]


def _jax_layout(layer, tensor) -> Any:
    """A weight, bias or gradient as a NumPy array in the JAX layout y = x @ W + b (nn.Linear's weight is
    (out, in): transposed; EnsembleLinear's (n, in, out) and every bias kept)."""
    import torch.nn as nn

    a = tensor.detach().numpy()
    return (a.T if isinstance(layer, nn.Linear) and a.ndim == 2 else a).copy()


def agent_params(agent, what: str = "data") -> dict[str, Any]:
    """The agent's weights (`what="grad"`: their gradients) as NumPy arrays in the JAX layout:
    {"v", "q", "q_target", "actor"}, each a list of (W, b)."""
    nets = {"v": agent.v, "q": agent.q, "q_target": agent.q_target, "actor": agent.actor.net}
    if what == "grad":
        del nets["q_target"]  # no gradient: Polyak only
    return {name: [(_jax_layout(m, getattr(m.weight, what)), _jax_layout(m, getattr(m.bias, what)))
                   for m in _layers(net)] for name, net in nets.items()}


def hyperparameters(agent) -> dict[str, Any]:
    """What the JAX update needs from the agent; refuses what it does not implement."""
    c = agent.config
    if c.actor_dropout or c.actor_schedule != "constant" or c.lr != c.actor_lr:
        raise ValueError("the JAX baseline implements the tutorial preset: no actor dropout, a constant actor "
                         f"learning rate equal to the critics' (got dropout {c.actor_dropout}, schedule "
                         f"{c.actor_schedule}, lr {c.lr} / {c.actor_lr})")
    norm = agent.normalizer
    return {"expectile": c.expectile, "beta": c.beta, "max_weight": c.max_weight, "gamma": c.gamma,
            "target_tau": c.target_tau, "lr": c.lr, "scale_lb": agent.actor.scale_lb,
            "max_action": agent.actor.max_action, "normalize": norm.enabled,
            "obs_mean": norm.mean.numpy(), "obs_std": norm.std.numpy(),
            "action_loc": agent.action_loc.numpy(), "action_scale": agent.action_scale.numpy()}


def _mlp(layers, x):
    import jax

    for w, b in layers[:-1]:
        x = jax.nn.relu(x @ w + b)
    w, b = layers[-1]
    return x @ w + b


def iql_losses(params, q_target, batch: dict, hp: dict) -> tuple[Any, dict]:
    """L_V + L_Q + L_pi and the metrics of IQLContinuousAgent.losses, for params {"v", "q", "actor"}."""
    import math

    import jax
    import jax.numpy as jnp

    sg = jax.lax.stop_gradient
    obs, next_obs = batch["observations"], batch["next_observations"]
    if hp["normalize"]:
        obs, next_obs = [(o - hp["obs_mean"]) / hp["obs_std"] for o in (obs, next_obs)]
    actions = (batch["actions"] - hp["action_loc"]) / hp["action_scale"]
    sa = jnp.concatenate([obs, actions], -1)  # (B, in) @ (n, in, out) -> (n, B, out): both critics at once
    q_t = sg(_mlp(q_target, sa)[..., 0].min(0))
    next_v = sg(_mlp(params["v"], next_obs)[:, 0])
    v = _mlp(params["v"], obs)[:, 0]
    diff = q_t - v
    loss_v = (jnp.where(diff < 0, 1.0 - hp["expectile"], hp["expectile"]) * diff ** 2).mean()
    td_target = batch["rewards"] + hp["gamma"] * (1.0 - batch["terminations"]) * next_v
    q = _mlp(params["q"], sa)[..., 0]
    loss_q = ((q - td_target) ** 2).mean(1).sum()
    adv = q_t - sg(v)
    weights = jnp.minimum(jnp.exp(hp["beta"] * adv), hp["max_weight"])
    # TanhNormalActor.log_prob: u = atanh(a) (clamped), Normal log-density minus log(1 - tanh(u)^2)
    loc, raw_scale = jnp.split(_mlp(params["actor"], obs), 2, axis=-1)
    scale = hp["scale_lb"] + jax.nn.softplus(raw_scale)
    a = jnp.clip(actions / hp["max_action"], -1 + 1e-6, 1 - 1e-6)
    u = 0.5 * (jnp.log1p(a) - jnp.log1p(-a))
    normal_lp = -0.5 * ((u - loc) / scale) ** 2 - jnp.log(scale) - 0.5 * math.log(2 * math.pi)
    log_det = 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    log_prob = (normal_lp - log_det).sum(-1) - actions.shape[-1] * math.log(hp["max_action"])
    loss_pi = -(weights * log_prob).mean()
    metrics = {"loss_v": loss_v, "loss_q": loss_q, "loss_pi": loss_pi, "q_mean": sg(q).mean(),
               "q_data_max": sg(q).max(), "v_mean": sg(v).mean(), "adv_mean": adv.mean(), "weight_mean": weights.mean()}
    return loss_v + loss_q + loss_pi, metrics


def init_state(agent) -> tuple:
    """(params, q_target, optax Adam state) from the agent's current weights."""
    import jax
    import jax.numpy as jnp
    import optax

    p = jax.tree_util.tree_map(jnp.asarray, agent_params(agent))
    params = {"v": p["v"], "q": p["q"], "actor": p["actor"]}
    return params, p["q_target"], optax.adam(agent.config.lr).init(params)


STEPS_PER_CALL = 4


def steps_per_call(step: Any, n: int = STEPS_PER_CALL, compile: bool = True) -> Callable:
    """`n` of a FunctionalStep's updates in one compiled call, the analogue of `lax.scan` (bench only: it reaches
    into FunctionalStep's tensors). Returns call(batches) -> the last update's metrics, doing what `n` calls of
    `step` do: the agent's learning rates of each of the n steps, its step counter advanced by n (`compile=False`:
    the same function eagerly, for the equality check)."""
    import dataclasses

    import torch

    from offline_rl.algos import protocol

    def updates(params, fixed, exp_avgs, exp_avg_sqs, steps, lrs_rows, batches):
        metrics = None
        for lrs, fields in zip(lrs_rows, batches):
            metrics = step.update(params, fixed, exp_avgs, exp_avg_sqs, steps, lrs, fields)
        return metrics

    compiled = torch.compile(updates, fullgraph=True, dynamic=False) if compile else updates
    agent = step.agent

    def call(batches: list) -> dict:
        first, rows = agent.step, []
        for k in range(n):  # the schedule's rates of steps first .. first + n - 1, as n single calls would set them
            agent.step = first + k
            rates = protocol.learning_rates(agent)
            rows.append(torch.tensor(rates, dtype=torch.float32) if rates is not None else step.lrs.clone())
        agent.step = first
        step._nets.train()
        fields = [tuple(getattr(b, f.name) for f in dataclasses.fields(b)) for b in batches]
        exp_avgs, exp_avg_sqs, counts = step._adam_state()
        metrics = compiled(step.params, step.fixed_tensors, exp_avgs, exp_avg_sqs, counts, rows, fields)
        agent.step = first + n
        if rows:  # the optimizer's groups left at the last step's rates, as the agent's own train_step leaves them
            for group, lr in zip(agent.optimizer.param_groups, rows[-1].tolist()):
                group["lr"] = lr
        return metrics
    return call


def steps_per_call_check(make_agent_and_sampler: Callable, n: int = STEPS_PER_CALL) -> dict[str, Any]:
    """2 calls of `steps_per_call` against 2n single FunctionalStep updates (both eager) from the same weights on
    the same batches: the largest parameter difference relative to 1 + |p|, against tests/roundoff.py's bound."""
    import torch

    from offline_rl.functional_step import FunctionalStep

    sys.path.insert(0, str(ROOT / "tests"))
    from roundoff import roundoff_tolerance

    (a, sampler_a), (b, sampler_b) = make_agent_and_sampler(), make_agent_and_sampler()
    single, one_call = FunctionalStep(a, compile=False), FunctionalStep(b, compile=False)
    multi = steps_per_call(one_call, n, compile=False)
    for _ in range(2 * n):
        single(sampler_a.sample())
    for _ in range(2):
        multi([sampler_b.sample() for _ in range(n)])
    worst = max(float(((x - y).abs() / (1 + y.abs())).max()) for x, y in zip(single.params, one_call.params))
    bound = roundoff_tolerance(torch.float32, 2 * n)
    same_lr = all(abs(g["lr"] - h["lr"]) <= 1e-9 * max(1.0, abs(g["lr"]))
                  for g, h in zip(a.optimizer.param_groups, b.optimizer.param_groups))
    return {"max_param_diff": worst, "bound": bound, "updates": 2 * n, "same_step": a.step == b.step,
            "same_learning_rates": same_lr, "ok": worst <= bound and a.step == b.step and same_lr}


def make_update(hp: dict) -> Callable:
    """update(state, batch) -> (state, metrics): one Adam step on the summed losses, then Polyak."""
    import jax
    import optax

    adam = optax.adam(hp["lr"], b1=0.9, b2=0.999, eps=1e-8)  # torch.optim.Adam's defaults
    tau = hp["target_tau"]

    def update(state, batch):
        params, q_target, opt_state = state
        grads, metrics = jax.grad(iql_losses, has_aux=True)(params, q_target, batch, hp)
        steps, opt_state = adam.update(grads, opt_state, params)
        params = optax.apply_updates(params, steps)
        # torch._foreach_lerp_(target, source, tau) = target + tau * (source - target)
        q_target = jax.tree_util.tree_map(lambda t, s: t + tau * (s - t), q_target, params["q"])
        return (params, q_target, opt_state), metrics

    return update


def gather(data: dict, idx) -> dict:
    """The batch of rows `idx` of every field (OfflineDataset.batch, in JAX)."""
    return {k: v[idx] for k, v in data.items()}


def jitted_updates(update: Callable) -> tuple[Callable, Callable]:
    """(one, scan): one update per call, and len(idx_rows) updates per call with lax.scan; both gather their
    batches inside the jitted function and donate the state's buffers."""
    import jax

    def one(state, data, idx):
        return update(state, gather(data, idx))

    def scan(state, data, idx_rows):
        state, metrics = jax.lax.scan(lambda s, idx: update(s, gather(data, idx)), state, idx_rows)
        return state, jax.tree_util.tree_map(lambda m: m[-1], metrics)

    return jax.jit(one, donate_argnums=0), jax.jit(scan, donate_argnums=0)


# ---------------------------------------------------------------------------------------------------- equality
def equality_check(agent, batch, tolerance: float) -> dict[str, Any]:
    """One update of `agent` (torch, in place) and of a JAX copy of its weights on the same `batch`.

    Returns the largest differences: of the losses and metrics and of every updated parameter, as
    |a - b| / (1 + |b|) (atol = rtol, like torch.testing.assert_close), within `tolerance`; and of the
    gradients, relative to each tensor's largest entry, within `tolerance` x sqrt(B): a gradient entry is a sum
    over the B rows of the batch, and summing in another order moves it by about sqrt(B) units of round-off of
    its terms (random-sign errors), while a wrong gradient is off by its own size. (The parameters alone would
    not do: Adam's first step is lr * g / (|g| + eps), about lr * sign(g), whatever the gradient's size.)
    `ok` is whether all three are within their bounds.
    """
    import jax
    import numpy as np

    hp = hyperparameters(agent)
    state = init_state(agent)
    jbatch = {k: jax.numpy.asarray(getattr(batch, k).numpy()) for k in
              ("observations", "actions", "rewards", "next_observations", "terminations")}
    grads = jax.grad(lambda p: iql_losses(p, state[1], jbatch, hp)[0])(state[0])
    (params, q_target, _), jax_metrics = jax.jit(make_update(hp))(state, jbatch)
    torch_metrics = agent.train_step(batch)  # loss before the update, like the JAX metrics

    def rel(a, b) -> float:
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        return float((np.abs(a - b) / (1.0 + np.abs(b))).max())

    metrics = {k: rel(jax_metrics[k], torch_metrics[k].item()) for k in torch_metrics}
    updated = agent_params(agent)
    jax_params = {**params, "q_target": q_target}
    param_diffs, grad_diffs = {}, {}
    for net, layers in updated.items():
        for i, pair in enumerate(layers):
            for name, t, j in zip("Wb", pair, jax_params[net][i]):
                param_diffs[f"{net}.{i}.{name}"] = rel(j, t)
    torch_grads = agent_params(agent, "grad")  # left by train_step's backward
    for net, layers in torch_grads.items():
        for i, pair in enumerate(layers):
            for name, g, j in zip("Wb", pair, grads[net][i]):
                scale = max(float(np.abs(g).max()), 1e-30)
                grad_diffs[f"{net}.{i}.{name}"] = float(np.abs(np.asarray(j, np.float64) - g).max()) / scale
    worst = {"metrics": max(metrics.values()), "params": max(param_diffs.values()),
             "grads": max(grad_diffs.values())}
    bounds = {"metrics": tolerance, "params": tolerance, "grads": tolerance * len(batch) ** 0.5}
    largest_step = max(float(np.abs(np.asarray(params[n][i][k]) - np.asarray(state[0][n][i][k])).max())
                       for n in params for i in range(len(params[n])) for k in (0, 1))
    return {"tolerance": tolerance, "bounds": bounds, "max_metric_diff": metrics, "max_param_diff": param_diffs,
            "max_grad_diff_over_max_grad": grad_diffs, "worst": worst, "largest_parameter_step": largest_step,
            "ok": all(worst[k] <= bounds[k] for k in worst)}


def roundoff_tolerance_one_step() -> float:
    """tests/roundoff.py's float32 bound for one step (8 units of eps): the same operations in another order."""
    import torch

    sys.path.insert(0, str(ROOT / "tests"))
    from roundoff import roundoff_tolerance

    return roundoff_tolerance(torch.float32, 1)


# ---------------------------------------------------------------------------------------------------- timing
def op_kind(op: str) -> str:
    """Which part of a training step a profiler event belongs to."""
    from bench_speed import MATMULS

    if op in MATMULS:
        return "matmuls"
    if op.startswith("Optimizer") or any(k in op for k in ("adam", "_foreach", "lerp", "zero_grad")):
        return "Adam, zero_grad and Polyak"
    if op == "aten::index":
        return "the batch gather (sampler)"
    if op.startswith("autograd::") or op.endswith("Backward0") or op == "CompiledFunctionBackward":
        return "autograd bookkeeping (backward nodes)"
    if "Compiled" in op or "Dynamo" in op or "Inductor" in op:
        return "Inductor graphs and their wrappers"
    return "other ATen ops (element-wise, views, copies)" if op.startswith("aten::") else "other"


def top_ops(step: Callable, n: int, k: int = 12, windows: int = 3) -> dict[str, Any]:
    """torch.profiler over `windows` windows of `n // windows` calls of `step`: the `k` ops with the most self
    time, as shares of the profiled self time and in CPU ms per step (share x the CPU time the profiled calls
    took). Each op's self time is its median over the windows: the profiler's clock is the wall clock, and a
    window in which another job took the core inflates whichever op was running."""
    from torch.profiler import ProfilerActivity, profile

    for _ in range(3):
        step()
    per_window, cpu_ms, counts = [], [], {}
    for _ in range(windows):
        c0 = time.process_time()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(n // windows):
                step()
        cpu_ms.append((time.process_time() - c0) / (n // windows) * 1000.0)
        averages = prof.key_averages()
        per_window.append({e.key: e.self_cpu_time_total for e in averages})
        counts.update({e.key: e.count / (n // windows) for e in averages})
    self_time = {op: statistics.median(w.get(op, 0.0) for w in per_window) for op in counts}
    total, cpu = sum(self_time.values()), statistics.median(cpu_ms)
    kinds: dict[str, float] = {}
    for op, t in self_time.items():
        kinds[op_kind(op)] = kinds.get(op_kind(op), 0.0) + t / total
    top = sorted(self_time, key=lambda op: -self_time[op])[:k]
    return {"profiled_cpu_ms_per_step": cpu, "profiled_cpu_ms_windows": cpu_ms, "n_ops": len(self_time),
            "share_by_kind": kinds,
            "top": [{"op": op, "share": self_time[op] / total, "calls_per_step": counts[op],
                     "cpu_ms_per_step": cpu * self_time[op] / total} for op in top]}


def xla_matmul_replay(calls: list) -> Callable[[int], float]:
    """The same matrix products as `MatmulReplay(calls)` (shapes only; XLA picks its layouts), in one jitted
    JAX function: XLA's matmul floor of our step. Returns cpu_seconds_per_step(n)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    operands = [[jnp.asarray(rng.standard_normal(t.shape, dtype=np.float32)) for t in ts] for _, ts in calls]

    @jax.jit
    def products(operands):  # addmm / baddbmm carry their bias first: bias + a @ b
        return [ops[0] + ops[1] @ ops[2] if len(ops) == 3 else ops[0] @ ops[1] for ops in operands]

    def cpu_seconds_per_step(n: int) -> float:
        jax.block_until_ready(products(operands))
        c0 = time.process_time()
        for _ in range(n):
            out = products(operands)
        jax.block_until_ready(out)
        return (time.process_time() - c0) / n

    return cpu_seconds_per_step


def cpu_model() -> dict[str, Any]:
    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), "?")
    flags = next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), [])
    return {"model": model, "logical_cpus": os.cpu_count(), "avx2": "avx2" in flags, "avx512f": "avx512f" in flags}


def run(args, thread_settings: dict[str, str]) -> dict[str, Any]:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import torch

    sys.path.insert(0, str(HERE))
    from bench_speed import MatmulReplay, matmul_calls

    from offline_rl.data import OfflineDataset
    from offline_rl.functional_step import FunctionalStep
    from offline_rl.runs import build
    from offline_rl.updaters import compile_agent
    from offline_rl.utils import configure_threads, versions

    configure_threads(1)
    torch.set_num_interop_threads(1)
    from importlib import metadata

    result: dict[str, Any] = {
        "command": "python bench/bench_jax_iql.py " + " ".join(sys.argv[1:]), "dataset": args.dataset,
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "cpu": cpu_model(), "threads": thread_settings,
        "torch_threads": torch.get_num_threads(), "jax_devices": [str(d) for d in jax.devices()],
        "versions": {**versions(), **{m: metadata.version(m) for m in ("jax", "jaxlib", "optax")}},
        "matmul_path": "mkl_shim" if args.mkl_shim else "native", "inductor_cache": inductor_cache_state(),
        "load_average_start": os.getloadavg()}
    ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path)

    def agent_and_sampler():
        return build("iql", ds, seed=0)  # seed_everything(0), the tutorial preset, its sampler

    # ---- 1. equality on one pen batch
    agent, sampler = agent_and_sampler()
    result["equality"] = equality_check(agent, sampler.sample(), roundoff_tolerance_one_step())
    eq = result["equality"]
    print(f"equality: worst metric {eq['worst']['metrics']:.2e}, parameter {eq['worst']['params']:.2e}, "
          f"gradient {eq['worst']['grads']:.2e} (bounds {eq['bounds']}; largest step "
          f"{eq['largest_parameter_step']:.1e})", flush=True)
    if not eq["ok"]:
        raise SystemExit(f"the JAX update differs from train_step beyond round-off: {eq['worst']}")

    # ---- 2. the variants: block(n) runs n updates (or batches) and waits for their results
    eager, eager_sampler = agent_and_sampler()
    comp, comp_sampler = agent_and_sampler()
    compile_agent(comp, whole_step=False)
    t0, c0 = time.perf_counter(), time.process_time()
    comp.train_step(comp_sampler.sample())
    result["torch_compile_seconds"], result["torch_compile_cpu_seconds"] = time.perf_counter() - t0, \
        time.process_time() - c0
    functional_agent, functional_sampler = agent_and_sampler()
    functional = compile_agent(functional_agent).train_step
    if not isinstance(functional, FunctionalStep):
        raise SystemExit("compile_agent no longer compiles IQL's whole update (FunctionalStep): fix the bench")
    t0, c0 = time.perf_counter(), time.process_time()
    functional(functional_sampler.sample())
    result["functional_compile_seconds"], result["functional_compile_cpu_seconds"] = time.perf_counter() - t0, \
        time.process_time() - c0

    result["steps_per_call_equality"] = steps_per_call_check(agent_and_sampler)
    if not result["steps_per_call_equality"]["ok"]:
        raise SystemExit(f"steps_per_call differs from single updates: {result['steps_per_call_equality']}")
    multi_agent, multi_sampler = agent_and_sampler()
    multi = steps_per_call(FunctionalStep(multi_agent))
    t0, c0 = time.perf_counter(), time.process_time()
    multi([multi_sampler.sample() for _ in range(STEPS_PER_CALL)])
    result["functional_4_compile_seconds"], result["functional_4_compile_cpu_seconds"] = \
        time.perf_counter() - t0, time.process_time() - c0

    fields = ("observations", "actions", "rewards", "next_observations", "terminations")
    data = {k: jnp.asarray(getattr(ds, k).numpy()) for k in fields}
    _, idx_sampler = agent_and_sampler()
    pool = np.stack([idx_sampler.sample_indices().numpy() for _ in range(args.index_pool)]).astype(np.int32)
    idx_one = [jnp.asarray(row) for row in pool]  # device arrays, made before any timing
    idx_ten = [jnp.asarray(pool[i:i + 10]) for i in range(0, len(pool) - 9, 10)]
    one, scan = jitted_updates(make_update(hyperparameters(eager)))
    jax_state = {"jit": init_state(eager), "scan": init_state(eager)}
    t0 = time.perf_counter()
    jax.block_until_ready(one(init_state(eager), data, idx_one[0]))
    t1 = time.perf_counter()
    jax.block_until_ready(scan(init_state(eager), data, idx_ten[0]))
    result["jax_compile_seconds"] = time.perf_counter() - t0
    result["jax_jit_compile_seconds"], result["jax_scan10_compile_seconds"] = t1 - t0, time.perf_counter() - t1
    counter = {"jit": 0, "scan": 0}

    def jax_block(kind: str, fn, rows: list, per_call: int) -> Callable[[int], None]:
        def block(n: int) -> None:
            state, metrics = jax_state[kind], None
            for _ in range(max(1, n // per_call)):
                state, metrics = fn(state, data, rows[counter[kind] % len(rows)])
                counter[kind] += 1
            jax_state[kind] = state
            jax.block_until_ready(metrics)
        return block

    def torch_block(train_step: Callable, sampler) -> Callable[[int], None]:
        def block(n: int) -> None:
            metrics = None
            for _ in range(n):
                metrics = train_step(sampler.sample())
            metrics["loss_q"].item()  # metrics stay on the device until read, as in the loop's log window
        return block

    replay = MatmulReplay(matmul_calls(lambda: eager.train_step(eager_sampler.sample())))
    _, sampler_alone = build("iql", ds, seed=1)  # another seed's batches, to time the sampler alone

    def multi_block(n: int) -> None:
        metrics = None
        for _ in range(max(1, n // STEPS_PER_CALL)):
            metrics = multi([multi_sampler.sample() for _ in range(STEPS_PER_CALL)])
        metrics["loss_q"].item()

    def sampler_block(n: int) -> None:
        for _ in range(n):
            sampler_alone.sample()
    blocks: dict[str, Callable[[int], None]] = {
        "jax_jit": jax_block("jit", one, idx_one, 1), "jax_scan10": jax_block("scan", scan, idx_ten, 10),
        "eager": torch_block(eager.train_step, eager_sampler), "compiled": torch_block(comp.train_step, comp_sampler),
        "functional": torch_block(functional, functional_sampler), "functional_4": multi_block,
        "matmul_floor": replay.cpu_seconds_per_step,  # (2 untimed warm-up replays, then n timed)
        "xla_matmul_floor": xla_matmul_replay(replay.calls),
        "sampler": sampler_block}
    # of --block-seconds: the short rows, which are not updates
    per_block = {"matmul_floor": 0.25, "xla_matmul_floor": 0.25, "sampler": 0.1}

    def timed(block, n: int) -> tuple[float | None, float]:
        c0, t0 = time.process_time(), time.perf_counter()
        cpu_per_step = block(n)  # the floors' replays time themselves (CPU only); every other block returns None
        wall, cpu = n / (time.perf_counter() - t0), n / (time.process_time() - c0)
        return (None, 1.0 / cpu_per_step) if cpu_per_step is not None else (wall, cpu)

    n_steps = {}
    for name, block in blocks.items():  # warm-up, then a block length of about --block-seconds of CPU
        block(20)
        _, rate = timed(block, 50 if name != "sampler" else 500)
        n_steps[name] = max(10, int(rate * args.block_seconds * per_block.get(name, 1.0)) // 10 * 10)
    result["steps_per_block"] = n_steps
    wall = {k: [] for k in blocks}
    cpu = {k: [] for k in blocks}
    loads = []
    for r in range(args.rounds):
        for name, block in blocks.items():
            w, c = timed(block, n_steps[name])
            wall[name].append(w)
            cpu[name].append(c)
        loads.append(os.getloadavg())
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{k} {cpu[k][-1]:.0f}" for k in blocks) +
              f" per CPU-second (load {loads[-1][0]:.1f})", flush=True)

    def ratio(rates: dict, k: str) -> list[float]:
        return [a / b for a, b in zip(rates[k], rates["jax_jit"]) if a is not None]

    timed_wall = [k for k in blocks if not k.endswith("matmul_floor")]

    result.update({
        "rounds": args.rounds, "block_seconds": args.block_seconds, "profile_steps": args.profile_steps,
        "load_average_per_round": loads,
        "steps_per_cpu_s": cpu, "steps_per_s": wall,
        "median_steps_per_cpu_s": {k: statistics.median(v) for k, v in cpu.items()},
        "median_steps_per_s": {k: statistics.median(wall[k]) for k in timed_wall},
        "ratio_to_jax_jit_cpu": {k: statistics.median(ratio(cpu, k)) for k in blocks},
        "ratio_to_jax_jit_cpu_rounds": {k: ratio(cpu, k) for k in blocks},
        "ratio_to_jax_jit_wall": {k: statistics.median(ratio(wall, k)) for k in timed_wall},
        # floor time per step / a variant's time per step = its rate / the floor's rate, in the same round
        "fraction_of_matmul_floor_cpu": {k: statistics.median(a / f for a, f in zip(cpu[k], cpu["matmul_floor"]))
                                         for k in ("jax_jit", "jax_scan10", "eager", "compiled", "functional",
                                                   "functional_4")},
        "matmul_calls_per_step": len(replay.calls)})
    # ---- where the torch step's time goes (the issue asks for it when a target is not met)
    result["profile"] = {
        "eager": top_ops(lambda: eager.train_step(eager_sampler.sample()), args.profile_steps),
        "compiled": top_ops(lambda: comp.train_step(comp_sampler.sample()), args.profile_steps)}
    result["load_average_end"] = os.getloadavg()
    return result


# ---------------------------------------------------------------------------------------------------- the README
ROOT_README = ROOT / "docs" / "benchmarks.md"  # the speed page the README links
ROOT_START = "<!-- jax-iql-readme:start (bench/bench_jax_iql.py --update-readme writes this) -->"
ROOT_END = "<!-- jax-iql-readme:end -->"


def readme_rows(r: dict[str, Any]) -> str:
    """docs/benchmarks.md's JAX comparison (its own table, after the speed table), every number from the record `r`."""
    med, ratio, floor = r["median_steps_per_cpu_s"], r["ratio_to_jax_jit_cpu"], r["fraction_of_matmul_floor_cpu"]
    load = [x[0] for x in r["load_average_per_round"]]
    cpu = r["cpu"]
    machine = (f"{cpu['model']}, {cpu['logical_cpus']} logical CPUs, "
               f"{'AVX-512' if cpu.get('avx512f') else 'AVX2, no AVX-512'}")
    rows = ["| pen IQL update per CPU-second on one pinned core | ours | JAX + optax, jitted | ratio | target |",
            "|---|---|---|---|---|"]
    variants = (("eager", "eager `train_step`", 0.8), ("compiled", "the loss compiled (before issue 30)", 1.0),
                ("functional", "the whole update compiled (`--compile`)", 1.0))
    for key, label, target in [v for v in variants if v[0] in ratio]:
        met = "met" if ratio[key] >= target else "not met"
        rows.append(f"| {label} | {med[key]:.0f} | {med['jax_jit']:.0f} | {ratio[key]:.2f}x | {target:.1f}x ({met}) |")
    return "\n".join(rows + [
        "", f"From `bench/results/jax_iql.json` (`{r['command']}`, {r['started'][:10]}, {machine}, 1-minute load "
        f"{min(load):.1f}-{max(load):.1f}, {len(load)} interleaved rounds; the two updates are checked equal to "
        f"round-off on shared weights first). JAX's update runs at {floor['jax_jit']:.0%} of our step's matmul "
        f"floor, ours at {floor['eager']:.0%} (eager) and {floor['compiled']:.0%} (compiled): the gap is small "
        "element-wise kernels, autograd and Adam overhead, not the matmuls (bench/README.md has the profile)."])


# The benchmark itself keeps one core busy, so a 1-minute load average up to about 1.5 means nothing else ran.
ALONE_LOAD = 1.5


def load_words(start: float, loads: list[float]) -> str:
    """How busy the machine was: 'on otherwise idle cores' when no round saw a load above ALONE_LOAD, else
    'under load' (other jobs shared the cores), with the load averages either way."""
    seen = (f"the 1-minute load average was {start:.1f} at the start and {min(loads):.1f}-{max(loads):.1f} during "
            "the rounds")
    if max(loads) <= ALONE_LOAD:
        return f"on otherwise idle cores: {seen}"
    return f"**under load**: {seen} (other jobs shared the 2 cores)"


def table(r: dict[str, Any]) -> str:
    """The README section: how it was measured, the table, the targets met or not, and the profile."""
    cpu, ratios = r["steps_per_cpu_s"], r["ratio_to_jax_jit_cpu_rounds"]
    med_c, med_w = r["median_steps_per_cpu_s"], r["median_steps_per_s"]
    loads = [load[0] for load in r["load_average_per_round"]]
    eq, v = r["equality"], r["versions"]
    path = {"native": "the native oneMKL sgemm", "mkl_shim": "oneMKL's AVX-512 sgemm forced on by the LD_PRELOAD "
            "shim (`--mkl-shim`, a ceiling, not a default)"}[r.get("matmul_path", "native")]
    lines = [f"Measured {r['started']} on {r['cpu']['model']} ({r['cpu']['logical_cpus']} logical CPUs, AVX-512 "
             f"{'on' if r['cpu']['avx512f'] else 'off'}), matmuls by {path}, pinned to core "
             f"{r['threads']['sched_setaffinity']}, "
             f"{r['rounds']} interleaved rounds of about {r['block_seconds']:.0f} CPU-seconds per variant, "
             f"{load_words(r['load_average_start'][0], loads)}; torch "
             f"{v['torch']}, jax {v['jax']}, optax {v['optax']}; `{r['command']}`.", "",
             f"Equality (one update from the same weights on the same pen batch): largest difference of the "
             f"losses and metrics {eq['worst']['metrics']:.1e}, of the updated parameters {eq['worst']['params']:.1e} "
             f"(both as |a - b| / (1 + |b|); bound {eq['bounds']['params']:.1e}, 8 float32 eps, tests/roundoff.py; "
             f"the largest parameter step is {eq['largest_parameter_step']:.1e}), of the gradients "
             f"{eq['worst']['grads']:.1e} of each tensor's largest entry (bound {eq['bounds']['grads']:.1e}, "
             f"x sqrt(batch)): **{'equal to round-off' if eq['ok'] else 'NOT equal'}**.",
             "", "| update | steps per CPU-second (rounds) | vs JAX jitted, per CPU-second (rounds) | fraction of the "
             "torch matmul floor | steps per wall-second | vs JAX, per wall-second |", "|---|---|---|---|---|---|"]

    def span(xs: list[float], fmt: str) -> str:
        return f"{fmt.format(min(xs))}-{fmt.format(max(xs))}"

    for k in [k for k in NAMES if k in med_c and k != "sampler"]:
        per_wall = (f"{med_w[k]:.0f} | {r['ratio_to_jax_jit_wall'][k]:.2f}x" if k in med_w else
                    "(CPU time only) | ")
        floor = r["fraction_of_matmul_floor_cpu"].get(k)
        lines.append(f"| {NAMES[k]} | {med_c[k]:.0f} ({span(cpu[k], '{:.0f}')}) | "
                     f"**{r['ratio_to_jax_jit_cpu'][k]:.2f}x** ({span(ratios[k], '{:.2f}')}) | "
                     f"{'' if floor is None else f'{floor:.0%}'} | {per_wall} |")
    share = med_c["eager"] / med_c["sampler"]
    lines += ["", f"The floor rows replay the eager step's {r['matmul_calls_per_step']} matrix products alone: with "
              "torch (bench/bench_speed.py's `MatmulReplay`, shapes and strides as recorded), and with XLA (the same "
              "shapes, bias included, in one jitted JAX function). "
              f"Our sampler alone makes {med_c['sampler']:.0f} batches per "
              f"CPU-second, {share:.0%} of the eager row's time; the JAX rows gather their batch inside the jitted "
              f"update by indices drawn beforehand. {compile_times(r)}", "",
              "Targets of issues 18 and 30 (medians over the rounds, per CPU-second on one core):"]
    for k, target in [(k, t) for k, t in TARGETS.items() if k in r["ratio_to_jax_jit_cpu"]]:
        x = r["ratio_to_jax_jit_cpu"][k]
        lines.append(f"- {NAMES[k]} >= {target:.1f}x JAX's jitted update: **{'met' if x >= target else 'not met'}**, "
                     f"{x:.2f}x ({med_c[k]:.0f} against {med_c['jax_jit']:.0f} steps per CPU-second; rounds "
                     f"{span(ratios[k], '{:.2f}')}).")
    if any(r["ratio_to_jax_jit_cpu"].get(k, 0.0) < t for k, t in TARGETS.items()):
        pe, pc = r["profile"]["eager"], r["profile"]["compiled"]
        lines += ["", f"Where the torch step's time goes (torch.profiler over {r['profile_steps']} steps; each op's "
                  "share of the profiled self time, and that share of the CPU time the profiled steps took, the "
                  "profiler's own overhead included):", "",
                  "| op (eager) | CPU ms/step | share | calls | | op (`compile_agent`) | CPU ms/step | share | calls |",
                  "|---|---|---|---|---|---|---|---|---|"]

        def cells(op: dict) -> str:
            name = re.sub(r"## Call CompiledFxGraph \w+ ##", "an Inductor graph", op["op"])
            return f"`{name}` | {op['cpu_ms_per_step']:.2f} | {op['share']:.0%} | {op['calls_per_step']:.0f}"

        for a, b in zip(pe["top"], pc["top"]):
            lines.append(f"| {cells(a)} | | {cells(b)} |")
        lines.append(f"| all {pe['n_ops']} ops | {pe['profiled_cpu_ms_per_step']:.2f} | | | | all {pc['n_ops']} ops | "
                     f"{pc['profiled_cpu_ms_per_step']:.2f} | | |")
        share_e, share_c = pe["share_by_kind"], pc["share_by_kind"]
        lines += ["", "The same profiles by kind of op (share of the step's self time, and CPU ms per step):", "",
                  "| kind | eager | `compile_agent` |", "|---|---|---|"]
        for k in sorted(set(share_e) | set(share_c), key=lambda k: -share_e.get(k, 0)):
            e, c = share_e.get(k, 0.0), share_c.get(k, 0.0)
            lines.append(f"| {k} | {e:.0%} ({e * pe['profiled_cpu_ms_per_step']:.2f}) | "
                         f"{c:.0%} ({c * pc['profiled_cpu_ms_per_step']:.2f}) |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default="dapg/pen/expert-25ep-v0")
    p.add_argument("--minari-path", default=str(ROOT.parent / "shared" / "data" / "minari"))
    p.add_argument("--core", type=int, default=max(os.sched_getaffinity(0)), help="the one CPU core to run on")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--block-seconds", type=float, default=10.0, help="CPU-seconds per update block and round")
    p.add_argument("--index-pool", type=int, default=200, help="pre-generated batches the JAX rows cycle through")
    p.add_argument("--profile-steps", type=int, default=30)
    p.add_argument("--json", default=None, help="the record (default bench/results/jax_iql.json; with "
                   "--mkl-shim bench/results/jax_iql_mkl_shim.json)")
    p.add_argument("--mkl-shim", action="store_true", help="run with oneMKL's AVX-512 sgemm forced on by an "
                   "LD_PRELOAD shim built with gcc at run time (a measured ceiling)")
    p.add_argument("--warm-cache", action="store_true", help="compile with the user's Inductor cache instead of "
                   "a fresh one (the recorded compile times are then warm ones)")
    p.add_argument("--update-readme", action="store_true", help="rewrite the jax-iql section of bench/README.md")
    p.add_argument("--table-only", action="store_true", help="print (and with --update-readme write) the section "
                   "of an existing --json; run nothing")
    args = p.parse_args(argv)
    if args.profile_steps < 3:  # top_ops profiles 3 windows of profile_steps // 3 calls each
        p.error(f"--profile-steps must be at least 3 (three profiled windows), got {args.profile_steps}")
    args.json = args.json or str(HERE / "results" / ("jax_iql_mkl_shim.json" if args.mkl_shim else "jax_iql.json"))
    if args.mkl_shim and not args.table_only and not os.environ.get("OFFLINE_RL_MKL_SHIM"):
        relaunch_with_mkl_shim(sys.argv[1:] if argv is None else list(argv))
    if not args.table_only and not args.warm_cache:
        use_fresh_inductor_cache()
    settings = {} if args.table_only else pin_to_one_core(args.core)
    sys.path.insert(0, str(HERE))
    from bench_speed import update_readme

    from offline_rl.utils import read_json, write_record

    if args.table_only:
        r = read_json(args.json)
    else:
        r = run(args, settings)
        write_record(args.json, r)
        print(f"written to {args.json}")
    text = table(r)
    print("\n" + text)
    if args.update_readme:
        update_readme(text, start=START, end=END)
        update_readme(readme_rows(r), path=ROOT_README, start=ROOT_START, end=ROOT_END)
        print(f"\nbench/README.md and docs/benchmarks.md updated from {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
