"""Off-policy evaluation: the value of a policy from a log that another policy wrote, without the environment.

- `policy`: what an estimator asks of the evaluated policy (`TargetPolicy`), and `policy_from_agent`; a policy of
  the episode so far answers along the log (`on_log`, `LogAnswers`; the DT: `DTLogPolicy`).
- `fqe`: fitted Q evaluation, `fit_fqe` (the estimate at the log's initial states, a bootstrap interval).
- `stacked_fqe`: `fit_fqe_stacked`, FQE of K policies at once (K stacked copies of fit_fqe's network).
- `importance_sampling`: per-decision weighted importance sampling, behaviour probabilities known or fitted.
- `doubly_robust`: the weighted doubly robust estimate (FQE's Q as the control variate).
- `proxies`: the signals a learner tries first (the agent's own Q, held-out TD error, log-likelihood).
"""

from offline_rl.ope.doubly_robust import DREstimate, weighted_doubly_robust
from offline_rl.ope.fqe import FittedQ, FQEConfig, FQEEstimate, bootstrap_interval, fit_fqe, fqe_target
from offline_rl.ope.importance_sampling import (
           ISEstimate,
           collector_behaviour_probs,
           fitted_behaviour_probs,
           per_decision_wis,
)
from offline_rl.ope.policy import (
           ContinuousPolicy,
           DiscretePolicy,
           DTLogPolicy,
           LogAnswers,
           TargetPolicy,
           greedy_probs,
           policy_from_agent,
           softened_probs,
           tabular_policy,
)
from offline_rl.ope.proxies import action_log_likelihood, heldout_td_error, own_initial_q
from offline_rl.ope.stacked_fqe import fit_fqe_stacked

__all__ = ["ContinuousPolicy", "DREstimate", "DTLogPolicy", "DiscretePolicy", "LogAnswers", "FQEConfig",
           "FQEEstimate", "FittedQ", "ISEstimate", "TargetPolicy", "action_log_likelihood", "bootstrap_interval",
           "collector_behaviour_probs", "fit_fqe", "fit_fqe_stacked", "fitted_behaviour_probs", "fqe_target",
           "greedy_probs", "heldout_td_error", "own_initial_q", "per_decision_wis", "policy_from_agent",
           "softened_probs", "tabular_policy", "weighted_doubly_robust"]
