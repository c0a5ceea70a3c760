# %% [markdown]
# # Exercise 3 — the Decision Transformer's hard parts, then its return dial (solution)
#
# The task, and what each part is for, are in `exercises/ex3_return_dial.py`; the experiment these four functions
# are handed to is `offline_rl/course/exercise_runs/ex3.py`. What to expect: `offline-rl check 3` reports the dial
# of a DT trained with these parts at the check's seed (data best 289 of the cap 500): achieved returns that rise
# with the requested ones up to the data's best (Spearman's rank correlation at least 0.7) and no gain beyond the
# best. No full run of the exercise is recorded in bench/results: `offline-rl solution 3` draws it.

# %%
from __future__ import annotations

import torch
import torch.nn.functional as F

from offline_rl.course.exercise_runs import ex3 as experiment


def window_returns_to_go(episode_rewards: torch.Tensor, start: int, length: int) -> torch.Tensor:
    """Part 1. The returns-to-go R_t of steps t = start, ..., start + length - 1 of one episode.

    episode_rewards: (T,) float, the rewards r_0 ... r_{T-1} of the *whole* episode the window was cut from.
    Returns a (length,) float tensor.
    """
    # R_t = r_t + ... + r_{T-1}: suffix sums of the whole episode (a cumulative sum from the back), then the
    # window's part of them. Summing only the window's rewards would tell the model that every window ends
    # with nothing left to earn.
    to_go = episode_rewards.flip(0).cumsum(0).flip(0)
    return to_go[start:start + length]


def action_loss(token_logits: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Part 2. The training loss of a window batch, from the transformer's output at every token.

    token_logits: (B, 3K, n_actions), one output per token, in the order R_1, s_1, a_1, R_2, s_2, a_2, ...
    (attention is causal: the output at a token has seen that token and every one before it).
    actions: (B, K) long, the actions a_1 ... a_K. mask: (B, K) bool, False at left-padding.
    Returns a scalar: the mean cross-entropy over the real (unpadded) steps.
    """
    # The state token of step t (positions 1, 4, 7, ...) has seen R_<=t, s_<=t, a_<t: exactly what the model
    # knows when it must act. Its output is compared with a_t of the same step (no shift); the action token
    # would have seen a_t itself, the return token not yet s_t.
    at_states = token_logits[:, 1::3]  # (B, K, n_actions)
    return F.cross_entropy(at_states[mask], actions[mask])  # the mean over the real steps


def next_return_to_go(returns_to_go: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor,
                      target_return: float) -> torch.Tensor:
    """Part 3. The return still to come after one step, in n environments at once.

    returns_to_go: (n,) float, what the model was told at this step; rewards: (n,) the rewards just received;
    dones: (n,) bool, True where the episode just ended (the next step is a new episode's first).
    target_return: the return requested at the start of every episode. Returns the (n,) values for the next step.
    """
    # R_{t+1} = R_t - r_t: what is still to come after being paid r_t. A finished episode starts over at the
    # requested return. (A constant target would keep asking for the whole return at every step.)
    return torch.where(dones, torch.full_like(returns_to_go, float(target_return)), returns_to_go - rewards)


def causal_mask(n_tokens: int) -> torch.Tensor:
    """Part 4. Which tokens the output at each token may use: the causal attention mask of n_tokens tokens.

    Returns an (n_tokens, n_tokens) bool tensor, True at [i, j] where the output at token i (the query, a row)
    may use token j (the key, a column). The model adds the padding itself: a padded step is used by no one.
    """
    # M[i, j] = (j <= i): the lower triangle with its diagonal. One diagonal higher, the state token of step t
    # would see a_t and learn to copy it; one lower, no token would see itself (and the first token nothing).
    return torch.ones(n_tokens, n_tokens, dtype=torch.bool).tril()


# %%
if __name__ == "__main__":  # the provided dial (offline_rl/course/exercise_runs/ex3.py), with these four parts
    experiment.main(window_returns_to_go=window_returns_to_go, action_loss=action_loss,
                    next_return_to_go=next_return_to_go, causal_mask=causal_mask)
