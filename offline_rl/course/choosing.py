"""Lesson 7's experiment: choosing among trained policies from the log alone, scored against the truth.

The candidates are lesson 6's CartPole runs: every (method, dataset, seed) of BC, %BC, naive DQN, CQL and IQL,
at every budget of its curve (`which_method.run_job` keeps the networks at each budget; the lesson reads lesson
6's folder when it is there, and trains the same runs otherwise). Their true returns are lesson 6's online
evaluations; the estimators never see them.

- `candidate_jobs` / `candidates_of`: the runs, and one `Candidate` per (run, budget);
- `score_log(dataset, seed, candidates, ...)`: every offline estimate of every candidate trained on one log
  (a module-level job, so `offline_rl.parallel.run_parallel` spreads the 9 logs over the cores):
  FQE (`offline_rl.ope.fit_fqe_stacked`, all candidates of the log at once), per-decision WIS with the
  behaviour fitted by BC (an argmax target and a softened one), and the proxies a learner tries first (the
  agent's own Q at the initial states, its TD error on held-out episodes, its agreement with the log's actions);
- `log_metrics` / `summarize`: per estimator and log, the rank correlation with the true returns, the regret
  of its pick, and whether the pick beats BC and %BC; `budget_choices`: each run's budget picked by FQE against
  its largest budget;
- `summary_rows`, `plot_estimates`, `plot_spearman`: the lesson's table and figures;
- the DT's policies, in a section of their own: `score_dt_log` (FQE and WIS asked along the log's histories,
  `offline_rl.ope.DTLogPolicy`), `discounted_value` / `discounted_truths` (the truth FQE estimates, from the online
  returns), `dt_log_metrics` / `dt_summarize` / `dt_claims` / `dt_rows_table` (the rank correlation over its budgets,
  FQE's error against the discounted truth beside the other candidates', FQE's pick with and without them);
- `read_pen_record`: the pen candidates scored the same way (bench/bench_select_pen.py's record);
- exercise 2's alpha sweep as candidates (bench/bench_select_ex2.py's jobs and record): `ex2_train_job` (one run
  of the solution's design, its networks kept), `score_ex2_log` (every estimate of one seed's alphas, the behaviour
  known exactly), `ex2_log_metrics` / `ex2_summarize` / `ex2_claims` / `ex2_rows` (the picks, regrets and
  verdicts), `read_ex2_record`.

The truth has noise of its own: each true return is the mean of `which_method.FULL.eval_episodes` (20) online
episodes, so two candidates a few dozen points apart may be in either order; the regret is measured against it.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from offline_rl import algos, plotting
from offline_rl.algos.cql import CQLConfig
from offline_rl.course import cartpole
from offline_rl.course import which_method as wm
from offline_rl.course.claims import (
           FAILS,
           HOLDS,
           NOT_RESOLVED,
           Verdict,
           all_of,
           bound_verdict,
           mean_pm_std,
           mean_std,
           paired_verdict,
           spearman,
)
from offline_rl.course.exercise_runs import ex2
from offline_rl.data import DatasetSpec
from offline_rl.ope import (
           DTLogPolicy,
           FQEConfig,
           action_log_likelihood,
           collector_behaviour_probs,
           fit_fqe_stacked,
           fitted_behaviour_probs,
           heldout_td_error,
           own_initial_q,
           per_decision_wis,
           policy_from_agent,
           weighted_doubly_robust,
)
from offline_rl.utils import configure_threads, read_json, write_json

# The candidates of the lesson's main table. The Decision Transformer acts on the episode so far (its returns-to-go
# and context), not on the observation: it is scored along the log's own histories in a section of its own
# (`score_dt_log`, `dt_summarize`), so that these candidates' numbers stay what they were.
CANDIDATE_METHODS = ("bc", "filtered_bc", "naive_dqn", "cql", "iql")
DT_METHOD = "dt"
# Held-out episodes for the held-out TD error: a second log of the same behaviour, collected with another seed
# (the runs trained on every episode of their log, as lesson 6 trains them).
HELDOUT_SEED = 100_000
GAMMA = 0.99  # the discount of every estimate (the candidates' own); the truth is the undiscounted return
# FQE's settings: offline_rl.ope.FQEConfig's defaults (measured on CartPole's 70/30 log, exercise 4).
FQE_FULL = {"steps": 5000, "bootstrap": 200}
FQE_QUICK = {"steps": 200, "bootstrap": 20}
BEHAVIOUR_STEPS = {"full": 1000, "quick": 100}  # BC updates fitting mu, the behaviour, for importance sampling
WIS_TEMPERATURE = 1.0  # the softened target: softmax(score / 1) of the scores the agent takes the argmax of
# The picker a learner without any estimator would use: lesson 6's value-based method with its defaults, at the
# largest budget it was trained for.
DEFAULT_PICK = "iql"
# Each estimator: its label, and whether a higher value means a better candidate (the held-out TD error: lower).
ESTIMATORS: dict[str, tuple[str, bool]] = {
    "fqe": ("FQE", True),
    "wis_soft": (f"WIS, softmax target (T={WIS_TEMPERATURE:g})", True),
    "wis_greedy": ("WIS, argmax target", True),
    "own_q": ("own Q at s0", True),
    "heldout_td": ("held-out TD error", False),
    "agreement": ("agreement with the log", True),
}
VALUE_ONLY = ("own_q", "heldout_td")  # proxies of the agent's own Q: value-based candidates only
PICKERS = ("oracle", *ESTIMATORS, "largest_budget", "random")  # the order of the lesson's table


@dataclass(frozen=True)
class Candidate:
    """One trained policy: a run of lesson 6 at one budget of its curve, with its true (online) return."""

    method: str
    dataset: str
    seed: int
    step: int
    true_return: float
    path: str  # its networks (`which_method.policy_path`)
    largest: bool  # the largest budget of its run

    @property
    def label(self) -> str:
        return f"{wm.METHODS[self.method][1]} at {self.step}"


# ---------------------------------------------------------------------- the candidates
def candidate_jobs(budget: wm.Budget, seeds: Sequence[int], cache_dir: str | Path, quick: bool,
                   device: str = "cpu", methods: Sequence[str] = CANDIDATE_METHODS) -> list[dict[str, Any]]:
    """The `which_method.run_job` jobs of every candidate run of `methods` (default: the main table's; the DT's
    with `(DT_METHOD,)`), exactly as lesson 6 writes them (so a cache of lesson 6 is read back), keeping the
    networks at every budget."""
    return [dict(method=m, dataset=d, seed=s, budgets=budget.of(m), eval_episodes=budget.eval_episodes, quick=quick,
                 device=device, batch_size=budget.batch_size, cache_dir=str(cache_dir), keep_policies=True)
            for m in methods for d in wm.DATASETS for s in seeds]


def candidates_of(runs: Sequence[Mapping[str, Any]], cache_dir: str | Path) -> list[Candidate]:
    """One Candidate per (run, budget), its true return the run's evaluation at that budget."""
    out = []
    for r in runs:
        steps = r["curve"]["steps"]
        for step, ret in zip(steps, r["curve"]["final_return"]):
            path = wm.policy_path(cache_dir, r["method"], r["dataset"], r["seed"], step)
            out.append(Candidate(r["method"], r["dataset"], int(r["seed"]), int(step), float(ret), str(path),
                                 step == steps[-1]))
    return out


# ---------------------------------------------------------------------- the estimates of one log
def td_trend(curve: Sequence[tuple[int, float]]) -> float:
    """The TD loss of the last quarter of a fit over the quarter before it (> 1: still rising)."""
    losses = np.array([loss for _, loss in curve], dtype=np.float64)
    q = max(1, len(losses) // 4)
    before = losses[-2 * q:-q] if len(losses) >= 2 * q else losses[:q]
    return float(losses[-q:].mean() / max(before.mean(), 1e-12))


def score_log(dataset: str, seed: int, candidates: Sequence[Mapping[str, Any]], fqe: Mapping[str, Any],
              behaviour_steps: int, quick: bool = False, device: str = "cpu", batch_size: int | None = None
              ) -> dict[str, Any]:
    """Every offline estimate of every candidate (`Candidate` as a dict) trained on the log (dataset, seed).

    Reads only the log (and, for the held-out TD error, a second log of the same behaviour), never a true
    return. A plain, picklable result: {"dataset", "seed", "rows": one dict per candidate with its estimates,
    "value_bounds", "behaviour_agreement", "seconds"}.
    """
    configure_threads()
    t0 = time.perf_counter()
    log = wm.make_dataset(dataset, seed, device=device)
    heldout = wm.make_dataset(dataset, HELDOUT_SEED + seed, device=device)
    agents = [wm.load_policy(c["path"], c["method"], dataset, seed, quick=quick, device=device, batch_size=batch_size)
              for c in candidates]
    greedy = [policy_from_agent(a) for a in agents]
    t_load = time.perf_counter()

    config = FQEConfig(gamma=GAMMA, seed=seed, device=device, **fqe)
    estimates = fit_fqe_stacked(greedy, log, config, progress=False)
    bounds = log.value_bounds(GAMMA)
    t_fqe = time.perf_counter()

    # mu(a_t | s_t) fitted by BC on the log: what a learner has (the few-expert log mixes two behaviours).
    mu, behaviour = fitted_behaviour_probs(log, steps=behaviour_steps, seed=seed)
    behaviour_agreement = action_log_likelihood(policy_from_agent(behaviour), log)["agreement"]
    rows = []
    for c, agent, pi, est in zip(candidates, agents, greedy, estimates):
        wis_greedy = per_decision_wis(pi, mu, log, GAMMA)
        wis_soft = per_decision_wis(policy_from_agent(agent, temperature=WIS_TEMPERATURE), mu, log, GAMMA)
        value_based = c["method"] in wm.VALUE_BASED
        possible = bool(math.isfinite(est.value) and bounds["lower"] <= est.value <= bounds["upper"])
        rows.append({**c, "fqe": est.value, "fqe_ci": [est.ci_low, est.ci_high], "fqe_possible": possible,
                     "fqe_final_td_loss": est.final_td_loss, "fqe_td_trend": td_trend(est.td_loss_curve),
                     "wis_greedy": wis_greedy.value, "wis_greedy_alive": wis_greedy.alive_episodes,
                     "wis_soft": wis_soft.value, "wis_soft_ess": wis_soft.ess, "n_episodes": log.n_episodes,
                     "own_q": own_initial_q(agent, log) if value_based else math.nan,
                     "heldout_td": heldout_td_error(agent, heldout, GAMMA) if value_based else math.nan,
                     "agreement": action_log_likelihood(pi, log)["agreement"]})
    t_end = time.perf_counter()
    return {"dataset": dataset, "seed": int(seed), "rows": rows, "value_bounds": bounds,
            "behaviour_agreement": behaviour_agreement, "fqe_config": asdict(config),
            "seconds": {"load": t_load - t0, "fqe": t_fqe - t_load, "wis_and_proxies": t_end - t_fqe,
                        "total": t_end - t0}}


def fqe_of_log(dataset: str, seed: int, candidates: Sequence[Mapping[str, Any]],
               settings: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """FQE alone of every candidate of the log (dataset, seed), once per named setting (FQEConfig fields): the
    estimates, whether each lies within the value bounds, the seconds (bench/bench_fqe_gamma.py's job)."""
    configure_threads()
    log = wm.make_dataset(dataset, seed)
    policies = [policy_from_agent(wm.load_policy(c["path"], c["method"], dataset, seed)) for c in candidates]
    fits = {}
    for name, fields in settings.items():
        t0 = time.perf_counter()
        config = FQEConfig(seed=seed, bootstrap=0, **fields)
        estimates = fit_fqe_stacked(policies, log, config, progress=False)
        bounds = log.value_bounds(config.gamma)
        fits[name] = {"values": [e.value for e in estimates],
                      "possible": [bool(math.isfinite(e.value) and bounds["lower"] <= e.value <= bounds["upper"])
                                   for e in estimates],
                      "seconds": time.perf_counter() - t0}
    return {"dataset": dataset, "seed": int(seed), "fits": fits}


# ---------------------------------------------------------------------- scoring the estimators
def oriented_scores(rows: Sequence[Mapping[str, Any]], estimator: str,
                    estimators: Mapping[str, tuple[str, bool]] = ESTIMATORS) -> np.ndarray:
    """Each candidate's score under `estimator`, higher = judged better; NaN where it gives none (a proxy of the
    agent's own Q on BC, an FQE estimate outside every value the rewards allow). `estimators`: the table that
    says which way each estimator points (lesson 6's candidates: ESTIMATORS; exercise 2's: EX2_ESTIMATORS)."""
    _, higher = estimators[estimator]
    values = np.array([r[estimator] for r in rows], dtype=np.float64)
    if estimator == "fqe":
        values = np.where([r["fqe_possible"] for r in rows], values, np.nan)
    return values if higher else -values


def reference_return(rows: Sequence[Mapping[str, Any]], method: str) -> float:
    """The true return of `method` at its largest budget on this log: what a pick is compared with."""
    return next(r["true_return"] for r in rows if r["method"] == method and r["largest"])


def log_metrics(rows: Sequence[Mapping[str, Any]], picker: str) -> dict[str, Any]:
    """How `picker` does on one log's candidates: the rank correlation of its scores with the true returns (over
    the candidates it scores), its pick, the pick's regret (the best true return minus the pick's; for "random",
    the mean over candidates), and whether the pick's true return beats BC's and %BC's at their largest budgets."""
    truth = np.array([r["true_return"] for r in rows], dtype=np.float64)
    best = float(truth.max())
    rho, n_scored = math.nan, len(rows)  # an estimator scores only some candidates (set below)
    if picker == "oracle":
        pick = int(truth.argmax())
    elif picker == "largest_budget":
        pick = next(i for i, r in enumerate(rows) if r["method"] == DEFAULT_PICK and r["largest"])
    elif picker == "random":
        regret = float((best - truth).mean())
        return {"spearman": math.nan, "pick": None, "pick_return": float(truth.mean()), "best_return": best,
                "regret": regret, "regret_pct": 100 * regret / best, "n_scored": len(rows),
                "beats_bc": float((truth > reference_return(rows, "bc")).mean()),
                "beats_filtered_bc": float((truth > reference_return(rows, "filtered_bc")).mean())}
    else:
        scores = oriented_scores(rows, picker)
        scored = np.isfinite(scores)
        n_scored = int(scored.sum())
        if n_scored >= 2:
            rho = spearman(scores[scored], truth[scored])
        pick = int(np.where(scored, scores, -np.inf).argmax()) if scored.any() else None
    if pick is None:  # the estimator scored no candidate
        return {"spearman": rho, "pick": None, "pick_return": math.nan, "best_return": best, "regret": math.nan,
                "regret_pct": math.nan, "n_scored": 0, "beats_bc": math.nan, "beats_filtered_bc": math.nan}
    pr = float(truth[pick])
    return {"spearman": rho, "pick": rows[pick]["method"] + f"@{rows[pick]['step']}", "pick_return": pr,
            "best_return": best, "regret": best - pr, "regret_pct": 100 * (best - pr) / best,
            "n_scored": n_scored,
            "beats_bc": float(pr > reference_return(rows, "bc")),
            "beats_filtered_bc": float(pr > reference_return(rows, "filtered_bc"))}


def value_based_spearman(rows: Sequence[Mapping[str, Any]], estimator: str) -> float:
    """The rank correlation of `estimator` with the truth over the value-based candidates only (where the agent's
    own Q exists, so FQE and own Q are compared on the same candidates)."""
    sub = [r for r in rows if r["method"] in wm.VALUE_BASED]
    scores, truth = oriented_scores(sub, estimator), np.array([r["true_return"] for r in sub])
    ok = np.isfinite(scores)
    return spearman(scores[ok], truth[ok]) if ok.sum() >= 2 else math.nan


def budget_choices(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """For each run of the log (one method), the budget FQE's estimate picks against the largest budget: the true
    return of each and their difference."""
    out = []
    for m in CANDIDATE_METHODS:
        run = sorted((r for r in rows if r["method"] == m), key=lambda r: r["step"])
        if not run:
            continue
        scores = oriented_scores(run, "fqe")
        pick = run[int(np.where(np.isfinite(scores), scores, -np.inf).argmax())] if np.isfinite(scores).any() \
            else run[-1]
        out.append({"method": m, "fqe_step": pick["step"], "fqe_return": pick["true_return"],
                    "largest_step": run[-1]["step"], "largest_return": run[-1]["true_return"],
                    "gain": pick["true_return"] - run[-1]["true_return"]})
    return out


def summarize(logs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per dataset, per picker: the per-seed metrics and their mean and std over seeds; the budget choices; the
    value-based rank correlations of FQE and own Q; the share of episodes WIS with an argmax target keeps."""
    out: dict[str, Any] = {}
    for d in wm.DATASETS:
        mine = sorted((x for x in logs if x["dataset"] == d), key=lambda x: x["seed"])
        if not mine:
            continue
        per_picker = {}
        for p in PICKERS:
            seeds = [log_metrics(x["rows"], p) for x in mine]
            per_picker[p] = {"per_seed": seeds,
                             **{f"{k}_mean": mean_std([s[k] for s in seeds])[0]
                                for k in ("spearman", "regret", "regret_pct", "beats_bc", "beats_filtered_bc")},
                             **{f"{k}_std": mean_std([s[k] for s in seeds])[1] for k in ("spearman", "regret_pct")}}
        budgets = [budget_choices(x["rows"]) for x in mine]
        out[d] = {"seeds": [x["seed"] for x in mine], "pickers": per_picker,
                  "budget_gain_per_seed": [float(np.mean([b["gain"] for b in bs])) for bs in budgets],
                  "budget_choices": budgets,
                  "value_based_spearman": {e: [value_based_spearman(x["rows"], e) for x in mine]
                                           for e in ("fqe", "own_q")},
                  "wis_greedy_alive_share": [float(np.mean([r["wis_greedy_alive"] / r["n_episodes"]
                                                            for r in x["rows"]])) for x in mine],
                  "fqe_possible_share": [float(np.mean([r["fqe_possible"] for r in x["rows"]])) for x in mine]}
    return out


def picker_label(p: str) -> str:
    return {"oracle": "oracle (the true returns)", "largest_budget": f"{wm.METHODS[DEFAULT_PICK][1]} at its "
            "largest budget", "random": "a random pick (expected)"}.get(p) or ESTIMATORS[p][0]


def fmt(x: float, digits: int = 2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def summary_rows(summary: Mapping[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The lesson's table: per dataset and picker, the rank correlation with the truth, regret@1 (return and % of
    the best), and how often its pick beats BC and %BC at their largest budgets (means over seeds)."""
    headers = ["dataset", "picker", "Spearman (mean ± std)", "regret@1 (return)", "regret@1 (% of best)",
               "pick > BC", "pick > %BC"]
    rows = []
    for d, s in summary.items():
        n = len(s["seeds"])
        for p in PICKERS:
            m = s["pickers"][p]
            rho = f"{fmt(m['spearman_mean'])} ± {fmt(m['spearman_std'])}" if math.isfinite(m["spearman_mean"]) else "-"
            beats = [f"{m[k + '_mean'] * n:.0f}/{n}" if p != "random" else f"{m[k + '_mean']:.0%}"
                     for k in ("beats_bc", "beats_filtered_bc")]
            rows.append([d, picker_label(p), rho, fmt(m["regret_mean"], 0),
                         f"{fmt(m['regret_pct_mean'], 0)} ± {fmt(m['regret_pct_std'], 0)}", *beats])
    return headers, rows


# ---------------------------------------------------------------------- figures
def plot_estimates(logs: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """One panel per dataset: each candidate's FQE estimate against its true return, coloured by method; an
    estimate outside the value bounds is drawn hollow at the panel's edge."""
    datasets = [d for d in wm.DATASETS if any(x["dataset"] == d for x in logs)]
    fig, axes = plotting.new_figure(ncols=len(datasets), width=4.6, height=4.0)
    axes = np.atleast_1d(axes)
    for ax, d in zip(axes, datasets):
        rows = [r for x in logs if x["dataset"] == d for r in x["rows"]]
        for m in CANDIDATE_METHODS:
            mine = [r for r in rows if r["method"] == m]
            ok = [r for r in mine if r["fqe_possible"]]
            ax.scatter([r["fqe"] for r in ok], [r["true_return"] for r in ok], s=18, color=wm.COLORS[m],
                       label=wm.METHODS[m][1])
            bad = [r for r in mine if not r["fqe_possible"]]
            if bad:
                upper = max(x["value_bounds"]["upper"] for x in logs if x["dataset"] == d)
                ax.scatter([upper] * len(bad), [r["true_return"] for r in bad], s=18, facecolors="none",
                           edgecolors=wm.COLORS[m])
        ax.set_title(f"{d}: FQE against the truth")
        ax.set_xlabel(f"FQE estimate of V(s0) (discounted, gamma {GAMMA:g})")
        ax.set_ylabel("true return (online, undiscounted)")
        ax.grid(alpha=0.3)
    plotting.legend(axes[0])
    return plotting.save(fig, path)


def plot_spearman(summary: Mapping[str, Any], path: Path) -> Path:
    """Per dataset, each estimator's rank correlation with the true returns (mean over seeds, with the seeds' std),
    and the line of the goal (0.6)."""
    fig, ax = plotting.new_figure(width=8.5, height=3.8)
    est = list(ESTIMATORS)
    width = 0.8 / len(summary)
    for i, (d, s) in enumerate(summary.items()):
        means = [s["pickers"][e]["spearman_mean"] for e in est]
        stds = [s["pickers"][e]["spearman_std"] for e in est]
        x = np.arange(len(est)) + (i - (len(summary) - 1) / 2) * width
        ax.bar(x, np.nan_to_num(means), width, yerr=np.nan_to_num(stds), label=d, capsize=2)
    ax.axhline(0.6, ls="--", color="k", lw=1, label="goal 0.6")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xticks(np.arange(len(est)), [ESTIMATORS[e][0] for e in est], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("Spearman with the true return")
    ax.set_ylim(-1, 1)
    plotting.legend(ax, ncol=4)
    ax.set_title("how well each offline signal ranks the candidates")
    return plotting.save(fig, path)


# ---------------------------------------------------------------------- the Decision Transformer's policies
# The DT acts on its history, so the estimators ask it along the log (`offline_rl.ope.policy.DTLogPolicy`): its
# greedy rule given each row's logged context, its returns-to-go counted down from the target it is evaluated
# with. WIS is exact for it; FQE's next action comes from the log's history at s', where the DT's own episodes
# would make other histories: an approximation, measured here against the discounted truth.
DT_ERROR_EFFECT = 5.0  # discounted value (CartPole's V lies in [1, 100)): a gap in FQE's error that matters
DT_REGRET_EFFECT = 5.0  # % of the best return: a change of FQE's regret@1 that matters


def discounted_value(returns: Sequence[float], gamma: float = GAMMA) -> float:
    """The true discounted value of a CartPole policy from its online returns: every step pays 1, so an episode
    of return R lasted R steps and was worth sum_{t < R} gamma^t = (1 - gamma^R) / (1 - gamma); the mean over the
    episodes. What FQE estimates (the lesson's truth, the undiscounted return, ranks the same way per episode)."""
    r = np.asarray(returns, dtype=np.float64)
    return float(((1.0 - gamma ** r) / (1.0 - gamma)).mean())


def discounted_truths(runs: Sequence[Mapping[str, Any]], gamma: float = GAMMA) -> dict[str, float]:
    """`discounted_value` of every (run, budget) of `runs` (which_method.run_job's results), keyed by
    `truth_key`."""
    return {truth_key(r["method"], r["dataset"], r["seed"], step): discounted_value(returns, gamma)
            for r in runs for step, returns in zip(r["curve"]["steps"], r["curve"]["returns"])}


def truth_key(method: str, dataset: str, seed: int, step: int) -> str:
    return f"{method}/{dataset}/seed{int(seed)}/step{int(step)}"


def score_dt_log(dataset: str, seed: int, candidates: Sequence[Mapping[str, Any]], fqe: Mapping[str, Any],
                 behaviour_steps: int, quick: bool = False, device: str = "cpu") -> dict[str, Any]:
    """FQE and per-decision WIS (argmax target, behaviour fitted by BC) of the DT's candidates (`Candidate` as a
    dict, one per budget of its run) on the log (dataset, seed), each asked along the log's histories, with the
    same settings as `score_log` (the same FQE config and seed, the same fitted behaviour), and the agreement of
    its greedy action with the log's. Reads only the log, never a true return. A plain, picklable result."""
    configure_threads()
    t0 = time.perf_counter()
    log = wm.make_dataset(dataset, seed, device=device)
    agents = [wm.load_policy(c["path"], DT_METHOD, dataset, seed, quick=quick, device=device) for c in candidates]
    policies = [DTLogPolicy(a, name=f"DT at {c['step']}") for a, c in zip(agents, candidates)]
    config = FQEConfig(gamma=GAMMA, seed=seed, device=device, **fqe)
    estimates = fit_fqe_stacked(policies, log, config, progress=False)
    bounds = log.value_bounds(GAMMA)
    t_fqe = time.perf_counter()
    mu, _ = fitted_behaviour_probs(log, steps=behaviour_steps, seed=seed)
    rows = []
    for c, agent, pi, est in zip(candidates, agents, policies, estimates):
        wis = per_decision_wis(pi, mu, log, GAMMA)
        possible = bool(math.isfinite(est.value) and bounds["lower"] <= est.value <= bounds["upper"])
        rows.append({**c, "fqe": est.value, "fqe_ci": [est.ci_low, est.ci_high], "fqe_possible": possible,
                     "fqe_td_trend": td_trend(est.td_loss_curve), "wis_greedy": wis.value,
                     "wis_greedy_alive": wis.alive_episodes, "n_episodes": log.n_episodes,
                     "target_return": float(agent.config.target_return),
                     "agreement": action_log_likelihood(pi, log)["agreement"]})
    t_end = time.perf_counter()
    return {"dataset": dataset, "seed": int(seed), "rows": rows, "value_bounds": bounds,
            "seconds": {"fqe": t_fqe - t0, "wis_and_agreement": t_end - t_fqe, "total": t_end - t0}}


def fqe_errors(rows: Sequence[Mapping[str, Any]], truths: Mapping[str, float]) -> np.ndarray:
    """FQE's estimate - the discounted truth, of each candidate whose estimate lies within the value bounds."""
    return np.array([r["fqe"] - truths[truth_key(r["method"], r["dataset"], r["seed"], r["step"])]
                     for r in rows if r["fqe_possible"]], dtype=np.float64)


def dt_log_metrics(dt_rows: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]],
                   truths: Mapping[str, float]) -> dict[str, Any]:
    """One log: the rank correlation of FQE and of WIS (argmax target) with the true returns over the DT's
    budgets; FQE's mean absolute error against the discounted truth on the DT's candidates and on the log's other
    candidates (`rows`); FQE's pick and regret@1 without the DT's candidates and with them (`log_metrics` of
    both lists); the share of episodes WIS keeps a weight on."""
    truth = np.array([r["true_return"] for r in dt_rows], dtype=np.float64)
    rho = {}
    for est in ("fqe", "wis_greedy"):
        scores = oriented_scores(dt_rows, est)
        ok = np.isfinite(scores)
        rho[est] = spearman(scores[ok], truth[ok]) if ok.sum() >= 2 else math.nan
    dt_err, other_err = fqe_errors(dt_rows, truths), fqe_errors(rows, truths)
    without, joined = log_metrics(rows, "fqe"), log_metrics([*rows, *dt_rows], "fqe")
    mean = lambda x: float(x.mean()) if x.size else math.nan  # noqa: E731 - NaN when no estimate was within bounds
    return {"spearman_fqe": rho["fqe"], "spearman_wis_greedy": rho["wis_greedy"],
            "fqe_error_dt": mean(np.abs(dt_err)), "fqe_error_others": mean(np.abs(other_err)),
            "fqe_bias_dt": mean(dt_err), "fqe_bias_others": mean(other_err),
            "fqe_possible_dt": int(sum(r["fqe_possible"] for r in dt_rows)), "n_dt": len(dt_rows),
            "n_others": len(rows),
            "pick_without": without["pick"], "regret_pct_without": without["regret_pct"],
            "pick_with": joined["pick"], "regret_pct_with": joined["regret_pct"],
            "regret_with": joined["regret"], "best_with": joined["best_return"],
            "dt_is_best": bool(truth.max() > max(r["true_return"] for r in rows)),
            "wis_greedy_alive_share": float(np.mean([r["wis_greedy_alive"] / r["n_episodes"] for r in dt_rows]))}


def dt_summarize(dt_logs: Sequence[Mapping[str, Any]], logs: Sequence[Mapping[str, Any]],
                 truths: Mapping[str, float]) -> dict[str, Any]:
    """`dt_log_metrics` of every log (matched to its `score_log` result by dataset and seed), in the order of
    `dt_logs`, with the per-log lists the claims read."""
    by_log = {(x["dataset"], x["seed"]): x["rows"] for x in logs}
    per_log = [{"dataset": x["dataset"], "seed": x["seed"],
                **dt_log_metrics(x["rows"], by_log[(x["dataset"], x["seed"])], truths)} for x in dt_logs]
    keys = ("spearman_fqe", "spearman_wis_greedy", "fqe_error_dt", "fqe_error_others", "fqe_bias_dt",
            "fqe_bias_others", "regret_pct_without",
            "regret_pct_with", "wis_greedy_alive_share")
    return {"per_log": per_log, **{k: [m[k] for m in per_log] for k in keys}}


def dt_claims(dt: Mapping[str, Any]) -> list[tuple[str, Verdict, str]]:
    """The DT section's claims from `dt_summarize`'s per-log lists (the 9 logs are the unit), each a three-valued
    verdict with its stated effect."""
    n = len(dt["per_log"])
    rho, err_dt, err_others = dt["spearman_fqe"], dt["fqe_error_dt"], dt["fqe_error_others"]
    without, joined, alive = dt["regret_pct_without"], dt["regret_pct_with"], dt["wis_greedy_alive_share"]
    return [
        ("dt_fqe_ranks_its_budgets", bound_verdict(rho, 0.6, below=False),
         f"over each log's {dt['per_log'][0]['n_dt'] if n else 0} DT budgets, Spearman of FQE (along the log's "
         f"histories) with the true return: {mean_pm_std(rho, 2)} over {n} logs; holds if the band is at or above "
         "0.6 (the course's goal), fails if below it"),
        ("dt_fqe_further_off_than_on_the_others", paired_or_open(err_dt, err_others, DT_ERROR_EFFECT),
         f"FQE's mean absolute error against the discounted truth (the online returns' (1 - gamma^R) / (1 - gamma)): "
         f"{mean_pm_std(err_dt)} on the DT's policies against {mean_pm_std(err_others)} on the log's "
         f"{dt['per_log'][0]['n_others'] if n else 0} policies of the observation (paired over {n} logs; "
         "estimates outside the value bounds left out); holds if larger in "
         f"every log, fails if it cannot be {DT_ERROR_EFFECT:g} larger even at the edge of the spread"),
        ("dt_joining_raises_fqe_regret", paired_or_open(joined, without, DT_REGRET_EFFECT),
         f"FQE's regret@1 (% of the best true return) with the DT's policies among each log's candidates "
         f"{mean_pm_std(joined)} against {mean_pm_std(without)} without them (paired over {n} logs); holds if higher "
         f"in every log, fails if it cannot be {DT_REGRET_EFFECT:g} points higher even at the edge of the spread"),
        ("dt_wis_argmax_keeps_almost_no_episode", bound_verdict(alive, 0.05, below=True),
         f"the share of the log's episodes whose WIS weight stays above 0 under the DT's greedy rule: "
         f"{mean_pm_std([100 * a for a in alive])}% (mean over its budgets, then ± std over {n} logs); holds if "
         "under 5%"),
    ]


def dt_rows_table(dt: Mapping[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The DT section's table, one row per log: the rank correlations over the DT's budgets, FQE's mean error
    against the discounted truth (signed, and its mean absolute value) on the DT's policies and on the others, and
    FQE's pick and regret@1 without and with the DT's policies."""
    headers = ["dataset", "seed", "Spearman FQE (DT budgets)", "Spearman WIS argmax", "FQE - truth: DT",
               "FQE - truth: others", "FQE pick without DT", "regret@1 %", "FQE pick with DT", "regret@1 %"]
    rows = [[m["dataset"], m["seed"], fmt(m["spearman_fqe"]), fmt(m["spearman_wis_greedy"]),
             f"{fmt(m['fqe_bias_dt'], 1)} (|.| {fmt(m['fqe_error_dt'], 1)})",
             f"{fmt(m['fqe_bias_others'], 1)} (|.| {fmt(m['fqe_error_others'], 1)})", m["pick_without"],
             fmt(m["regret_pct_without"], 0), m["pick_with"], fmt(m["regret_pct_with"], 0)] for m in dt["per_log"]]
    return headers, rows


# ---------------------------------------------------------------------- the pen record
PEN_RECORD = wm.REPO_ROOT / "bench" / "results" / "select_pen.json"


def read_pen_record(path: str | Path) -> dict[str, Any]:
    """The pen candidates scored offline (bench/bench_select_pen.py's record): per dataset, the candidates' FQE
    estimates and true normalized scores, FQE's rank correlation and the regret of each picker."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (bench/bench_select_pen.py writes it; or run the lesson with "
                                "--pen-from none)")
    rec = read_json(path)
    tables = rec.get("datasets") if isinstance(rec, dict) else None
    if not isinstance(tables, list) or not all(isinstance(t, dict) and {"dataset", "candidates", "picks"} <= set(t)
                                               for t in tables):
        raise ValueError(f"{path} is not the pen selection record: expected {{'datasets': [{{'dataset', "
                         "'candidates', 'picks', ...}}, ...]}} (bench/bench_select_pen.py)")
    return rec


PEN_RULES = {"fqe": "FQE (trusted fits)", "own_q": "own Q (IQL only)", "log_likelihood": "log-likelihood of the log",
             "defaults_at_largest_budget": "IQL defaults at the largest budget"}
PEN_POINTS = 10.0  # the goal on the pen: a pick within 10 normalized points of the best candidate


def pen_regret_spread(table: Mapping[str, Any], pick: str | None) -> float:
    """The standard error of a pen regret from the truth's own noise: each true score is the mean of its final
    evaluation's episodes, so best - pick is known to about sqrt(se_best^2 + se_pick^2)."""
    rows = {r["candidate"]: r for r in table["candidates"]}
    best = max(rows.values(), key=lambda r: r["true_normalized"])
    if pick is None or pick not in rows:
        return math.nan
    se = [r["true_normalized_std"] / math.sqrt(max(1, r["final_episodes"])) for r in (best, rows[pick])]
    return 0.0 if pick == best["candidate"] else float(math.hypot(*se))


def pen_lines(pen: Mapping[str, Any]) -> list[str]:
    """What the pen record says, a line per dataset and rule."""
    out = [f"pen candidates ({len(pen['datasets'][0]['candidates'])} per dataset, seed {pen.get('seed')}; truth: "
           f"{pen.get('final_episodes')} online episodes each), from {pen.get('command', 'bench/bench_select_pen.py')}"]
    for t in pen["datasets"]:
        best = t["picks"]["oracle"]
        out.append(f"{t['dataset']}: Spearman(FQE, truth) {fmt(t['spearman_fqe_vs_truth'])}; {t['fits_trusted']} of "
                   f"{t['candidates_count']} fits trusted (settled and within the value bounds); best candidate "
                   f"{best['candidate']} ({fmt(best['true_normalized'], 1)})")
        for rule, label in PEN_RULES.items():
            p = t["picks"].get(rule)
            if p:
                out.append(f"  {label:38s} picks {p['candidate']!s:24s} true {fmt(p['true_normalized'], 1):>6s}, "
                           f"regret {fmt(p['regret'], 1)} points")
        out.append(f"  {'a random pick (expected)':38s} regret {fmt(t['random_pick_expected_regret'], 1)} points")
    return out


def pen_claims(pen: Mapping[str, Any]) -> list[tuple[str, Verdict, str]]:
    """The pen's claims: on each dataset, FQE's pick within PEN_POINTS of the best candidate (one seed: the spread
    is the truth's own evaluation noise), and its rank correlation at least 0.6 (one seed: no spread, so it holds
    or fails on the number)."""
    out = []
    for t in pen["datasets"]:
        name = t["dataset"].split("/")[-1].split("-")[0]
        p = t["picks"]["fqe"]
        spread = pen_regret_spread(t, p["candidate"])
        regret = p["regret"]
        if not (math.isfinite(regret) and math.isfinite(spread)):
            near = Verdict(NOT_RESOLVED, detectable_gap=math.inf)
        elif regret + spread < PEN_POINTS:
            near = Verdict(HOLDS)
        elif regret - spread > PEN_POINTS:
            near = Verdict(FAILS)
        else:
            near = Verdict(NOT_RESOLVED, detectable_gap=spread)
        rho = t["spearman_fqe_vs_truth"]
        ranks = Verdict(HOLDS if (rho is not None and math.isfinite(rho) and rho >= 0.6) else FAILS)
        out.append((f"fqe_meets_the_goal_on_pen_{name}", all_of([near, ranks]),
                    f"{t['dataset']}: FQE's pick {p['candidate']} is {fmt(regret, 1)} ± {fmt(spread, 1)} normalized "
                    f"points below the best candidate (goal: within {PEN_POINTS:g}; ± the truth's evaluation noise) "
                    f"and FQE's Spearman with the truth is {fmt(rho)} (goal: at least 0.6; one seed, no spread); "
                    f"read from the pen selection record"))
        bc = t["picks"]["fqe"]
        keys = [k for k in bc if k.startswith("beats_")]
        out.append((f"fqe_pick_beats_bc_on_pen_{name}", Verdict.of(all(bool(bc[k]) for k in keys)) if keys
                    else Verdict(NOT_RESOLVED, detectable_gap=math.inf),
                    f"{t['dataset']}: FQE's pick against BC and %BC at the largest budget: "
                    + ", ".join(f"{k} {bc[k]}" for k in keys) + " (one seed; holds if it beats both)"))
    return out


# ---------------------------------------------------------------------- exercise 2's alpha sweep
# The candidates are exercise 2's CQL runs (one per cql_alpha, on one weak log per seed), trained with the
# solution's design (ex2.ALPHAS, ex2.DATA, ex2.CQL, ex2.FULL); their truth is the exercise's own online return (its
# 20 final episodes). BC and %BC on the same log and budget are the baselines every "beats" is against.
EX2_RECORD = wm.REPO_ROOT / "bench" / "results" / "select_ex2.json"
EX2_SWEEP_RECORD = wm.REPO_ROOT / "bench" / "results" / "ex2_sweep.json"  # the solution's record of the same runs
# BC and %BC as exercise 2's control trains them (`exercise_runs.imitation`: lesson 6's settings, raw observations,
# %BC on the best quarter).
EX2_BASELINES: dict[str, dict[str, Any]] = {m: dict(wm.METHOD_SETTINGS[m]) for m in ("bc", "filtered_bc")}
EX2_DEFAULT_ALPHA = CQLConfig().cql_alpha  # the package's default penalty weight: the choice with no estimator
EX2_QUICK = {"alphas": (ex2.ALPHAS[0], EX2_DEFAULT_ALPHA), "seeds": 1,
             "budget": {"steps": 40, "batch_size": 64, "eval_episodes": 2}}  # the pipeline, not a verdict
# Each estimator of exercise 2's candidates and which way it points. The behaviour is known exactly (the log's
# collector: the weak heuristic with ex2.DATA's random fraction), so importance sampling needs no fitted mu.
EX2_ESTIMATORS: dict[str, tuple[str, bool]] = {
    "fqe": ESTIMATORS["fqe"],
    **{k: (label.replace("WIS", "WIS (known mu)"), up) for k, (label, up) in ESTIMATORS.items() if k.startswith("wis")},
    "dr_greedy": ("weighted DR (known mu, FQE's Q), argmax target", True),
    **{k: ESTIMATORS[k] for k in ("own_q", "heldout_td", "agreement")},
}
# Two rules with no estimator: exercise 2's own offline criterion (the smallest alpha whose peak training q_max
# stays within 1/(1 - gamma), `ex2.offline_pick`, here per seed) and the package's default alpha.
EX2_PICKERS = ("oracle", *EX2_ESTIMATORS, "q_within_bound", "default_alpha", "random")


def ex2_policy_path(cache_dir: str | Path, seed: int, alpha: float) -> Path:
    """Where `ex2_train_job` keeps the networks of the CQL run (alpha, seed)."""
    return Path(cache_dir) / f"cql_alpha{alpha:g}_seed{seed}.pt"


def ex2_run_settings(method: str, alpha: float | None) -> tuple[str, dict[str, Any]]:
    """`cartpole.run`'s algorithm and overrides for one run of exercise 2's design: "cql" at `alpha` with ex2.CQL
    (the solution's `train_and_evaluate`), or a baseline ("bc", "filtered_bc") as EX2_BASELINES trains it."""
    if method == "cql":
        if alpha is None:
            raise ValueError("a CQL run of exercise 2 needs its cql_alpha")
        return "cql", {"cql_alpha": float(alpha), **ex2.CQL}
    if method not in EX2_BASELINES:
        raise ValueError(f"unknown method '{method}' for exercise 2's candidates; choose cql, "
                         + ", ".join(EX2_BASELINES))
    return "bc", dict(EX2_BASELINES[method])


def ex2_train_job(method: str, seed: int, cache_dir: str, steps: int, batch_size: int, eval_episodes: int,
                  alpha: float | None = None) -> dict[str, Any]:
    """One run of exercise 2's design on the log `cartpole.dataset(seed=seed, **ex2.DATA)`, trained and evaluated
    by `cartpole.run` exactly as the solution does (same seeds, so the same return as bench/results/ex2_sweep.json);
    a CQL run keeps its networks (`ex2_policy_path`). A plain, picklable result (a job of
    `offline_rl.parallel.run_parallel`): {"method", "alpha", "seed", "true_return", "returns", "q_max", "path",
    "train_steps_per_s"}. With the same job already in `cache_dir` (its .json and, for CQL, its networks), that
    result is read back instead."""
    job = {"method": method, "alpha": alpha, "seed": int(seed), "steps": int(steps), "batch_size": int(batch_size),
           "eval_episodes": int(eval_episodes), "data": ex2.DATA, "settings": ex2_run_settings(method, alpha)[1]}
    policy = ex2_policy_path(cache_dir, seed, alpha) if method == "cql" else None
    cache = policy.with_suffix(".json") if policy is not None else Path(cache_dir) / f"{method}_seed{seed}.json"
    if cache.is_file() and (policy is None or policy.is_file()):
        saved = read_json(cache)
        if saved.get("job") == job:
            return {**saved["result"], "reused": True}
    configure_threads()
    algo, overrides = ex2_run_settings(method, alpha)
    ds = cartpole.dataset(seed=seed, **ex2.DATA)
    r = cartpole.run(algo, ds, steps, seed=seed, batch_size=batch_size, eval_episodes=eval_episodes,
                     keep_agent=True, **overrides)
    if policy is not None:
        wm.save_policy(policy, r.agent)
    out = {"method": method, "alpha": alpha, "seed": int(seed), "true_return": float(r.final_return),
           "returns": [float(x) for x in r.final_returns],
           "q_max": r.peak("q_max") if "q_max" in r.metrics else math.nan,
           "path": str(policy) if policy is not None else None, "train_steps_per_s": r.steps_per_s}
    write_json(cache, {"job": job, "result": out})
    return out


def ex2_load_cql(path: str | Path, alpha: float, seed: int, batch_size: int, device: str = "cpu") -> Any:
    """The CQL agent `ex2_train_job("cql", seed, alpha=alpha, ...)` trained: built as `cartpole.run` builds it,
    then given the saved networks."""
    algo, overrides = ex2_run_settings("cql", alpha)
    spec = DatasetSpec.from_dataset(cartpole.dataset(seed=seed, **ex2.DATA))
    agent = algos.get_algo(algo).make_agent(spec, device=device, batch_size=batch_size, **overrides)
    return wm.load_policy_into(path, agent, device)


def score_ex2_log(seed: int, candidates: Sequence[Mapping[str, Any]], fqe: Mapping[str, Any], batch_size: int,
                  device: str = "cpu") -> dict[str, Any]:
    """Every offline estimate of exercise 2's candidates (`ex2_train_job`'s CQL results) trained on the log of
    `seed`, as `score_log` computes them for lesson 6's, but with the behaviour known exactly: the log's
    collector took a uniformly random action with probability f = ex2.DATA's random_fraction and the weak
    heuristic's otherwise, mu(a | s) = f / 2 + (1 - f) [a = h(s)] (`collector_behaviour_probs`). Adds the
    weighted doubly robust estimate of the argmax target (FQE's Q as its control variate). Reads only the log
    (and a second log of the same behaviour for the held-out TD error), never a true return."""
    configure_threads()
    t0 = time.perf_counter()
    log = cartpole.dataset(seed=seed, device=device, **ex2.DATA)
    heldout = cartpole.dataset(seed=HELDOUT_SEED + seed, device=device, **ex2.DATA)
    agents = [ex2_load_cql(c["path"], c["alpha"], seed, batch_size, device) for c in candidates]
    greedy = [policy_from_agent(a) for a in agents]
    config = FQEConfig(gamma=GAMMA, seed=seed, device=device, **fqe)
    estimates = fit_fqe_stacked(greedy, log, config, progress=False)
    bounds = log.value_bounds(GAMMA)
    t_fqe = time.perf_counter()
    mu = collector_behaviour_probs(log, heuristic=cartpole.weak_heuristic)
    rows = []
    for c, agent, pi, est in zip(candidates, agents, greedy, estimates):
        wis_greedy = per_decision_wis(pi, mu, log, GAMMA)
        wis_soft = per_decision_wis(policy_from_agent(agent, temperature=WIS_TEMPERATURE), mu, log, GAMMA)
        dr = weighted_doubly_robust(pi, mu, log, GAMMA, est.q_function).value if est.q_function is not None \
            else math.nan
        possible = bool(math.isfinite(est.value) and bounds["lower"] <= est.value <= bounds["upper"])
        rows.append({**c, "fqe": est.value, "fqe_ci": [est.ci_low, est.ci_high], "fqe_possible": possible,
                     "fqe_td_trend": td_trend(est.td_loss_curve), "wis_greedy": wis_greedy.value,
                     "wis_greedy_alive": wis_greedy.alive_episodes, "wis_soft": wis_soft.value,
                     "wis_soft_ess": wis_soft.ess, "dr_greedy": dr, "n_episodes": log.n_episodes,
                     "own_q": own_initial_q(agent, log), "heldout_td": heldout_td_error(agent, heldout, GAMMA),
                     "agreement": action_log_likelihood(pi, log)["agreement"]})
    t_end = time.perf_counter()
    return {"seed": int(seed), "rows": sorted(rows, key=lambda r: r["alpha"]), "value_bounds": bounds,
            "fqe_config": asdict(config),
            "seconds": {"fqe": t_fqe - t0, "wis_and_proxies": t_end - t_fqe, "total": t_end - t0}}


def ex2_pick(rows: Sequence[Mapping[str, Any]], picker: str) -> int | None:
    """The index (in `rows`, sorted by alpha) of the candidate `picker` chooses, or None when it chooses none
    ("random", an estimator that scored no candidate, a default alpha that was not trained)."""
    if picker == "oracle":
        return int(np.argmax([r["true_return"] for r in rows]))
    if picker == "default_alpha":
        return next((i for i, r in enumerate(rows) if r["alpha"] == EX2_DEFAULT_ALPHA), None)
    if picker == "q_within_bound":  # ex2.offline_pick's rule on this seed alone
        return next((i for i, r in enumerate(rows) if r["q_max"] <= cartpole.Q_POSSIBLE_MAX), len(rows) - 1)
    if picker == "random":
        return None
    scores = oriented_scores(rows, picker, EX2_ESTIMATORS)
    return int(np.where(np.isfinite(scores), scores, -np.inf).argmax()) if np.isfinite(scores).any() else None


def pick_outcome(truth: np.ndarray, pick: int | None, baselines: Mapping[str, float]) -> dict[str, float]:
    """What a pick among candidates with true returns `truth` is worth: its true return, the best one, its regret
    (best - pick, in return and in % of the best) and whether it beats each baseline's true return
    (`beats_<name>`: 1.0 or 0.0). `pick=None` is the uniformly random pick: the expected values over the
    candidates (the beats as shares)."""
    best = float(truth.max())
    picked = truth if pick is None else truth[pick:pick + 1]
    regret = float((best - picked).mean())
    return {"pick_return": float(picked.mean()), "best_return": best, "regret": regret,
            "regret_pct": 100.0 * regret / best,
            **{f"beats_{name}": float((picked > ref).mean()) for name, ref in baselines.items()}}


def ex2_log_metrics(log: Mapping[str, Any], picker: str) -> dict[str, Any]:
    """How `picker` does on one seed's candidates (`log`: score_ex2_log's result with "baselines", the true
    returns of BC and %BC on the same log): its rank correlation with the truth over the candidates it scores
    (estimators only), its pick (the alpha), `pick_outcome`."""
    rows = log["rows"]
    truth = np.array([r["true_return"] for r in rows], dtype=np.float64)
    rho, n_scored = math.nan, len(rows)
    if picker in EX2_ESTIMATORS:
        scores = oriented_scores(rows, picker, EX2_ESTIMATORS)
        scored = np.isfinite(scores)
        n_scored = int(scored.sum())
        rho = spearman(scores[scored], truth[scored]) if n_scored >= 2 else math.nan
    pick = ex2_pick(rows, picker)
    if pick is None and picker != "random":  # it chose nothing: no outcome to score
        return {"spearman": rho, "alpha": None, "n_scored": 0,
                **{k: math.nan for k in pick_outcome(truth, 0, log["baselines"])}}
    return {"spearman": rho, "alpha": None if pick is None else rows[pick]["alpha"], "n_scored": n_scored,
            **pick_outcome(truth, pick, log["baselines"])}


EX2_STATISTICS = ("spearman", "pick_return", "regret", "regret_pct", "beats_bc", "beats_filtered_bc")


def ex2_summarize(logs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per picker: the per-seed metrics and each statistic's mean and std over the seeds; the baselines' true
    returns per seed; the share of episodes WIS with an argmax target keeps; the share of FQE estimates within
    the value bounds."""
    logs = sorted(logs, key=lambda x: x["seed"])
    pickers = {}
    for p in EX2_PICKERS:
        per_seed = [ex2_log_metrics(x, p) for x in logs]
        pickers[p] = {"per_seed": per_seed,
                      **{f"{k}_{stat}": mean_std([m[k] for m in per_seed])[i] for k in EX2_STATISTICS
                         for i, stat in enumerate(("mean", "std"))}}
    return {"seeds": [x["seed"] for x in logs], "pickers": pickers,
            "baselines": {b: [x["baselines"][b] for x in logs] for b in EX2_BASELINES},
            "wis_greedy_alive_share": [float(np.mean([r["wis_greedy_alive"] / r["n_episodes"] for r in x["rows"]]))
                                       for x in logs],
            "fqe_possible_share": [float(np.mean([r["fqe_possible"] for r in x["rows"]])) for x in logs]}


def is_number(x: float | None) -> bool:
    """A finite number (a NaN read back from a JSON record is None)."""
    return x is not None and math.isfinite(x)


def paired_or_open(a: Sequence[float | None], b: Sequence[float | None], effect: float) -> Verdict:
    """`claims.paired_verdict`, or not resolved with an infinite detectable gap when a seed has no number (a rule
    that picked nothing there), as `claims.bound_verdict` treats a NaN."""
    if not all(is_number(x) for x in [*a, *b]):
        return Verdict(NOT_RESOLVED, detectable_gap=math.inf)
    return paired_verdict(a, b, effect)


def ex2_claims(summary: Mapping[str, Any]) -> list[tuple[str, Verdict, str]]:
    """Exercise 2's claims from `ex2_summarize`'s numbers (the seeds are paired: each seed's candidates and
    baselines share its log and its evaluation episodes), each a three-valued verdict with its stated effect:
    FQE's pick beats BC, and %BC, by the return effect lesson 6 uses (`which_method.RETURN_EFFECT`); its regret
    is below a random pick's by that effect; it meets the course's goal (within 10% of the best, Spearman at
    least 0.6); FQE ranks the alphas better than the agents' own Q (by 0.2 in Spearman)."""
    p = summary["pickers"]
    fqe, rnd, own = p["fqe"]["per_seed"], p["random"]["per_seed"], p["own_q"]["per_seed"]
    picks = [m["pick_return"] for m in fqe]
    effect = wm.RETURN_EFFECT
    out = []
    for b, label in (("bc", "BC"), ("filtered_bc", "%BC")):
        ref = summary["baselines"][b]
        out.append((f"ex2_fqe_pick_beats_{b}", paired_or_open(picks, ref, effect),
                    f"exercise 2: the true return of FQE's alpha {mean_pm_std(picks)} against {label} on the same "
                    f"log and budget {mean_pm_std(ref)} (paired over {len(ref)} seeds); holds if higher in every "
                    f"seed, fails if the per-seed lead cannot be {effect:g} even at the edge of its spread"))
    regrets, random_regrets = [m["regret"] for m in fqe], [m["regret"] for m in rnd]
    out.append(("ex2_fqe_regret_below_random", paired_or_open(random_regrets, regrets, effect),
                f"exercise 2: regret@1 of FQE's alpha {mean_pm_std(regrets)} against a random alpha's expected "
                f"{mean_pm_std(random_regrets)} (return below the seed's best alpha; paired over seeds); holds if "
                f"lower in every seed, fails if it cannot be {effect:g} lower even at the edge of the spread"))
    regret_pct, rho = [m["regret_pct"] for m in fqe], [m["spearman"] for m in fqe]
    out.append(("ex2_fqe_meets_the_goal", all_of([bound_verdict(regret_pct, 10.0, below=True),
                                                  bound_verdict(rho, 0.6, below=False)]),
                f"exercise 2: FQE's alpha is {mean_pm_std(regret_pct)}% below the best alpha's true return (goal: "
                f"under 10%) and its Spearman with the truth over the {len(p['fqe']['per_seed'])} seeds' alphas is "
                f"{mean_pm_std(rho, 2)} (goal: at least 0.6), mean ± std over seeds; holds if both bands are on the "
                "goal's side"))
    own_rho = [m["spearman"] for m in own]
    out.append(("ex2_fqe_ranks_better_than_own_q", paired_or_open(rho, own_rho, 0.2),
                f"exercise 2: Spearman with the true return over the alphas, FQE {mean_pm_std(rho, 2)} against the "
                f"agents' own Q {mean_pm_std(own_rho, 2)} (paired over seeds); holds if higher in every seed, fails "
                "if it cannot be 0.2 higher even at the edge of the spread"))
    return out


def ex2_picker_label(p: str) -> str:
    return {"oracle": "oracle (the true returns)", "random": "a random alpha (expected)",
            "q_within_bound": f"smallest alpha with peak q_max <= {cartpole.Q_POSSIBLE_MAX:g} (exercise 2's rule)",
            "default_alpha": f"the default alpha ({EX2_DEFAULT_ALPHA:g})"}.get(p) or EX2_ESTIMATORS[p][0]


def ex2_rows(summary: Mapping[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The table of exercise 2's pickers: Spearman with the truth, the alphas picked per seed, regret@1 (return and
    % of the best) and how often the pick beats BC and %BC (means over seeds)."""
    headers = ["picker", "Spearman (mean ± std)", "alpha per seed", "regret@1 (return)", "regret@1 (% of best)",
               "pick > BC", "pick > %BC"]
    n = len(summary["seeds"])
    rows = []
    for p in EX2_PICKERS:
        m = summary["pickers"][p]
        rho = f"{fmt(m['spearman_mean'])} ± {fmt(m['spearman_std'])}" if is_number(m["spearman_mean"]) else "-"
        alphas = "-" if p == "random" else ", ".join("-" if s["alpha"] is None else f"{s['alpha']:g}"
                                                      for s in m["per_seed"])
        beats = ["-" if not is_number(m[k + "_mean"]) else f"{m[k + '_mean'] * n:.0f}/{n}" if p != "random"
                 else f"{m[k + '_mean']:.0%}" for k in ("beats_bc", "beats_filtered_bc")]
        rows.append([ex2_picker_label(p), rho, alphas, fmt(m["regret_mean"], 0),
                     f"{fmt(m['regret_pct_mean'], 0)} ± {fmt(m['regret_pct_std'], 0)}", *beats])
    return headers, rows


def read_ex2_record(path: str | Path) -> dict[str, Any]:
    """bench/bench_select_ex2.py's record (exercise 2's alphas scored offline against their truth), checked."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (python bench/bench_select_ex2.py writes it)")
    rec = read_json(path)
    summary = rec.get("summary") if isinstance(rec, dict) else None
    if not isinstance(summary, dict) or not {"seeds", "pickers", "baselines"} <= set(summary) \
            or set(summary["pickers"]) != set(EX2_PICKERS):
        raise ValueError(f"{path} is not exercise 2's selection record: expected {{'summary': {{'seeds', 'pickers' "
                         f"({', '.join(EX2_PICKERS)}), 'baselines'}}, ...}} (bench/bench_select_ex2.py)")
    return rec


__all__ = ["CANDIDATE_METHODS", "DT_METHOD", "Candidate", "ESTIMATORS", "EX2_ESTIMATORS", "EX2_PICKERS", "PICKERS",
           "ex2_claims", "ex2_load_cql", "ex2_log_metrics", "ex2_pick", "ex2_rows", "ex2_summarize", "ex2_train_job",
           "pick_outcome", "read_ex2_record", "score_ex2_log", "budget_choices", "candidate_jobs", "candidates_of",
           "discounted_truths", "discounted_value", "dt_claims", "dt_log_metrics", "dt_rows_table", "dt_summarize",
           "fqe_errors", "fqe_of_log", "score_dt_log", "truth_key", "log_metrics", "oriented_scores",
           "pen_claims", "pen_lines", "plot_estimates", "plot_spearman", "read_pen_record", "score_log", "summarize",
           "summary_rows", "td_trend", "value_based_spearman"]
