# %% [markdown]
# # Exercise 3 — the Decision Transformer's hard parts, then its return dial
#
# A Decision Transformer reads a trajectory as tokens $R_1, s_1, a_1, R_2, s_2, a_2, \ldots$ where
# $R_t = r_t + r_{t+1} + \dots + r_T$ is the return still to come, and learns to predict the action from what
# came before it. Told a return when acting, it tries to earn it. Almost all of it is ordinary
# supervised learning; four places are not. The newsletter's own sketch got three of them wrong (its mask was
# right, but it also handed the whole sequence to the decoder as unmasked memory, which undid it). You write
# them (the `# YOUR CODE HERE` parts; each raises NotImplementedError until you do):
#
# 1. `window_returns_to_go`: the model is trained on windows of K steps cut out of whole episodes. What
#    is the return "still to come" at a step in the middle of such a window?
# 2. `action_loss`: the transformer gives an output at every token. Which one is its guess of a_t, and
#    what may that token have seen?
# 3. `next_return_to_go`: while acting, the model is told how much return is still to come. What should
#    it be told after each reward?
# 4. `causal_mask`: attention lets the output at each token draw on other tokens of the window. Which
#    ones may it use? The mask is $M \in \{0, 1\}^{n \times n}$ over a window's $n = 3K$ tokens, with
#    $M_{ij} = 1$ where the output at token $i$ may use token $j$: the tokens already known when token
#    $i$ is written, and none written after it.
#
# `offline-rl check 3` checks each part on small hand-computed tensors and says what a wrong answer looks
# like; once all four hold it trains the package's Decision Transformer *with your four functions in
# place of its own* and sweeps the requested return. `offline-rl exercise 3` runs the same dial (3 seeds)
# and plots it (the experiment is `offline_rl/course/exercise_runs/ex3.py`, which the last lines of this file
# hand your four functions to). Before you run it, say what you expect: does the achieved return follow the
# requested one? What can a model that imitates the trajectories it has seen earn when asked for more than
# the data's best? The data is lesson 4's mix without heuristic-only episodes, so its best episode lies well
# below CartPole's cap of 500: a model that went past it could show it, and the check measures where yours
# stops.
#
# Things to try once it passes: put one mistake back (e.g. sum within the window, or let each token see
# the next one) and watch what the check and the dial say; pass `sample_actions=False` (argmax acting) to
# `train_with_parts` and see what becomes of the dial; train on data with the heuristic-only episodes
# (`mixed_quality_dataset(10, seed=seed)` of `offline_rl.course.cartpole`: its best is the cap, 500) and
# ask why a ceiling there proves nothing.

# %%
from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: F401 - for action_loss

from offline_rl.course.exercise_runs import ex3 as experiment


def window_returns_to_go(episode_rewards: torch.Tensor, start: int, length: int) -> torch.Tensor:
    """Part 1. The returns-to-go R_t of steps t = start, ..., start + length - 1 of one episode.

    episode_rewards: (T,) float, the rewards r_0 ... r_{T-1} of the *whole* episode the window was cut from.
    Returns a (length,) float tensor.
    """
    # YOUR CODE HERE. R_t is the sum of the rewards from step t (r_t included) to the end of the *episode*,
    # not of the window: a window cut from the middle of an episode still has the episode's rest to come.
    # The window only says which steps' R_t to return.
    raise NotImplementedError("window_returns_to_go (part 1)")


def action_loss(token_logits: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Part 2. The training loss of a window batch, from the transformer's output at every token.

    token_logits: (B, 3K, n_actions), one output per token, in the order R_1, s_1, a_1, R_2, s_2, a_2, ...
    (attention is causal: the output at a token has seen that token and every one before it).
    actions: (B, K) long, the actions a_1 ... a_K. mask: (B, K) bool, False at left-padding.
    Returns a scalar: the mean cross-entropy over the real (unpadded) steps.
    """
    # YOUR CODE HERE. The guess of a_t is the output at the token that has seen exactly what the model knows
    # when it must act at step t: R_<=t, s_<=t and a_<t, but not a_t. It is scored against a_t of that same
    # step. The loss is a mean over the real steps only: padded steps are not data.
    raise NotImplementedError("action_loss (part 2)")


def next_return_to_go(returns_to_go: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor,
                      target_return: float) -> torch.Tensor:
    """Part 3. The return still to come after one step, in n environments at once.

    returns_to_go: (n,) float, what the model was told at this step; rewards: (n,) the rewards just received;
    dones: (n,) bool, True where the episode just ended (the next step is a new episode's first).
    target_return: the return requested at the start of every episode. Returns the (n,) values for the next step.
    """
    # YOUR CODE HERE. R_{t+1} is the return still to come once r_t has been paid: it shrinks by what was
    # just earned. Where an episode has just ended, the next step is a new episode's first, whose return
    # still to come is the one requested.
    raise NotImplementedError("next_return_to_go (part 3)")


def causal_mask(n_tokens: int) -> torch.Tensor:
    """Part 4. Which tokens the output at each token may use: the causal attention mask of n_tokens tokens.

    Returns an (n_tokens, n_tokens) bool tensor, True at [i, j] where the output at token i (the query, a row)
    may use token j (the key, a column). The model adds the padding itself: a padded step is used by no one.
    """
    # YOUR CODE HERE. When acting, tokens are written one after another, so the output at token i may use
    # every token already written when token i is, itself included, and none written after it. Then the
    # output at s_t cannot see a_t, the action it must guess.
    raise NotImplementedError("causal_mask (part 4)")


# %%
if __name__ == "__main__":  # the provided dial (offline_rl/course/exercise_runs/ex3.py), with these four parts
    experiment.main(window_returns_to_go=window_returns_to_go, action_loss=action_loss,
                    next_return_to_go=next_return_to_go, causal_mask=causal_mask)
