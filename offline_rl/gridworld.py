"""The 5x5 gridworld of the episode: 4 moves, walls by clipping, a reward per cell, value iteration.
Also lesson 0b's slippery corridor and lesson 3b's chain (`ChainEnv`, where good pieces must be stitched).

Cells are numbered row-major, `s = row * size + col`; cell (4, 4) = 24 is the bottom-right corner.
Actions: 0 up, 1 down, 2 left, 3 right. Moving into a wall leaves you where you are.
The reward is received for the cell you *land in*: r(s, a) = R[next_state(s, a)].
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

ACTIONS = {0: (-1, 0), 1: (1, 0), 2: (0, -1), 3: (0, 1)}
ACTION_NAMES = ("up", "down", "left", "right")


def next_state_table(n_rows: int, n_cols: int) -> np.ndarray:
    """next_state[s, a] of an n_rows x n_cols grid (cells row-major, walls by clipping), built once with array
    arithmetic."""
    rows, cols = np.divmod(np.arange(n_rows * n_cols), n_cols)
    dr = np.array([ACTIONS[a][0] for a in range(4)])
    dc = np.array([ACTIONS[a][1] for a in range(4)])
    nr = np.clip(rows[:, None] + dr[None, :], 0, n_rows - 1)
    nc = np.clip(cols[:, None] + dc[None, :], 0, n_cols - 1)
    return (nr * n_cols + nc).astype(np.int64)


@dataclass
class ValueIterationResult:
    values: np.ndarray  # V*(s), shape (S,)
    q: np.ndarray  # Q*(s, a), shape (S, A)
    policy: np.ndarray  # greedy action per state, shape (S,)
    iterations: int


class GridWorld:
    """A deterministic `size` x `size` grid with a reward per cell and an optional absorbing goal."""

    n_actions = 4

    def __init__(self, size: int = 5, goal: int | None = None, reward: np.ndarray | None = None,
                 terminal_goal: bool = False):
        self.size = size
        self.n_states = size * size
        self.goal = self.n_states - 1 if goal is None else goal
        if reward is None:
            reward = np.zeros(self.n_states)
            reward[self.goal] = 1.0
        reward = np.asarray(reward, dtype=np.float64).reshape(-1)
        if reward.shape != (self.n_states,):
            raise ValueError(f"reward must have one entry per cell ({self.n_states}), got shape {reward.shape}")
        self.reward = reward
        self.terminal_goal = terminal_goal
        self.next_state = next_state_table(size, size)  # next_state[s, a]

    def coords(self, s: int | np.ndarray) -> tuple:
        return np.divmod(s, self.size)

    def step(self, s: int | np.ndarray, a: int | np.ndarray):
        """(next state, reward) for arrays or scalars of states and actions."""
        s2 = self.next_state[s, a]
        return s2, self.reward[s2]

    def value_iteration(self, gamma: float = 0.9, reward: np.ndarray | None = None, tol: float = 1e-10,
                        max_iterations: int = 10_000) -> ValueIterationResult:
        """Q(s,a) = R[s'(s,a)] + gamma * V(s'), V = max_a Q, iterated to `tol`, all states at once.

        With `terminal_goal`, the goal is absorbing: no reward or value flows out of it.
        """
        r = self.reward if reward is None else np.asarray(reward, dtype=np.float64)
        v = np.zeros(self.n_states)
        not_terminal = np.ones(self.n_states)
        if self.terminal_goal:
            not_terminal[self.goal] = 0.0
        iterations = 0
        while iterations < max_iterations:
            iterations += 1
            q = (r[self.next_state] + gamma * v[self.next_state]) * not_terminal[:, None]
            v_new = q.max(axis=1)
            converged = np.max(np.abs(v_new - v)) < tol
            v = v_new
            if converged:
                break
        q = (r[self.next_state] + gamma * v[self.next_state]) * not_terminal[:, None]
        return ValueIterationResult(values=v, q=q, policy=q.argmax(axis=1), iterations=iterations)

    def rollout(self, policy: np.ndarray, start: int, length: int) -> list[tuple[int, int, float, int]]:
        """Follow a deterministic table policy for `length` steps: a list of (s, a, r, s')."""
        traj, s = [], int(start)
        for _ in range(length):
            a = int(policy[s])
            s2, r = self.step(s, a)
            traj.append((s, a, float(r), int(s2)))
            s = int(s2)
            if self.terminal_goal and s == self.goal:
                break
        return traj

    def steps_to_goal(self, policy: np.ndarray, start: int, max_steps: int = 100) -> int | None:
        """How many steps the policy needs from `start` to the goal (None if it never arrives)."""
        s = int(start)
        for t in range(max_steps + 1):
            if s == self.goal:
                return t
            s = int(self.next_state[s, policy[s]])
        return None

    def manhattan_to_goal(self) -> np.ndarray:
        r, c = np.divmod(np.arange(self.n_states), self.size)
        gr, gc = divmod(self.goal, self.size)
        return np.abs(r - gr) + np.abs(c - gc)


class GridWorldEnv(gym.Env):
    """The grid as a gymnasium env, so the same agents run on it and on CartPole.

    Observation: one-hot of the cell (float32, length size*size). Reward +1 on reaching the goal, which
    ends the episode (terminated); a time limit of `max_steps` truncates. Starts are uniform over non-goal
    cells unless `start` is given.
    """

    metadata = {"render_modes": []}

    def __init__(self, size: int = 5, max_steps: int = 50, start: int | None = None, goal: int | None = None,
                 step_reward: float = 0.0):
        self.grid = GridWorld(size=size, goal=goal, terminal_goal=True)
        self.max_steps = max_steps
        self.start = start
        self.step_reward = step_reward
        n = self.grid.n_states
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(n,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self._s = 0
        self._t = 0

    def _obs(self) -> np.ndarray:
        o = np.zeros(self.grid.n_states, dtype=np.float32)
        o[self._s] = 1.0
        return o

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "start" in options:
            self._s = int(options["start"])
        elif self.start is not None:
            self._s = int(self.start)
        else:
            choices = [s for s in range(self.grid.n_states) if s != self.grid.goal]
            self._s = int(self.np_random.choice(choices))
        self._t = 0
        return self._obs(), {"state": self._s}

    def step(self, action):
        self._s = int(self.grid.next_state[self._s, int(action)])
        self._t += 1
        terminated = self._s == self.grid.goal
        reward = 1.0 if terminated else self.step_reward
        truncated = (not terminated) and self._t >= self.max_steps
        return self._obs(), reward, terminated, truncated, {"state": self._s}


gym.register(id="offline_rl/GridWorld-v0", entry_point="offline_rl.gridworld:GridWorldEnv")


class ChainEnv(gym.Env):
    """A sure small reward now, or a long corridor to a large one: lesson 3b's world for stitching.

    States 0 (the start) .. length - 1; observation: the one-hot of the state (float32). Action 1 moves on:
    from the start into the corridor (state 1), along it, and from its last state to the goal (reward
    `goal_reward`, the episode ends). Action 0 ends the episode: at the start it takes the exit (reward
    `exit_reward`); in the corridor it steps off it (reward 0). The best return from the start is the
    goal's, through length - 1 moves on; the exit pays less but at once. `start`: the state every episode
    begins in (0: the task), or None for a state drawn uniformly (how a log gathered from anywhere in the
    corridor was recorded). Deterministic: each action leads to one known next state.
    """

    metadata = {"render_modes": []}

    def __init__(self, length: int = 10, exit_reward: float = 3.0, goal_reward: float = 10.0, start: int | None = 0):
        if length < 2:
            raise ValueError(f"the chain needs length >= 2 (the start and one corridor state), got {length}")
        if start is not None and not 0 <= start < length:
            raise ValueError(f"start must be a state 0..{length - 1} or None (uniform), got {start}")
        self.length, self.exit_reward, self.goal_reward, self.start = length, exit_reward, goal_reward, start
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(length,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self._s = 0

    def _obs(self) -> np.ndarray:
        return np.eye(self.length, dtype=np.float32)[self._s]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._s = int(self.np_random.integers(self.length)) if self.start is None else int(self.start)
        return self._obs(), {"state": self._s}

    def step(self, action):
        if int(action) == 0:  # the exit at the start; off the corridor anywhere else
            reward = self.exit_reward if self._s == 0 else 0.0
            return self._obs(), reward, True, False, {"state": self._s}
        if self._s == self.length - 1:  # the corridor's end: the goal
            return self._obs(), self.goal_reward, True, False, {"state": self._s}
        self._s += 1
        return self._obs(), 0.0, False, False, {"state": self._s}


gym.register(id="offline_rl/Chain-v0", entry_point="offline_rl.gridworld:ChainEnv", max_episode_steps=100)


class SlipperyCorridor:
    """A `width` x `length` corridor between two rows of lava, where a move slips with probability `slip`.

    Cells are numbered row-major, `s = row * length + col`. The start is the middle row's first cell; the
    goal is the last column (any safe row), reward 1 on reaching it; rows 0 and width - 1 are lava (the
    episode ends, reward 0). With probability `slip` the chosen move is replaced by one of the 4 moves
    drawn uniformly (so the intended one again with probability slip / 4). Walls clip as in `GridWorld`.
    Lesson 0b's world for compounding error: the longer the corridor, the more slips an episode meets.
    """

    n_actions = 4

    def __init__(self, length: int, width: int = 7, slip: float = 0.2):
        if length < 2 or width < 3:
            raise ValueError(f"the corridor needs length >= 2 and width >= 3, got {length} x {width}")
        if not 0.0 <= slip <= 1.0:
            raise ValueError(f"slip is a probability, got {slip}")
        self.length, self.width, self.slip = length, width, slip
        self.n_states = length * width
        rows, cols = np.divmod(np.arange(self.n_states), length)
        self.next_state = next_state_table(width, length)
        self.lava = (rows == 0) | (rows == width - 1)
        self.goal = ~self.lava & (cols == length - 1)
        self.terminal = self.lava | self.goal
        self.start = (width // 2) * length
        self.rows, self.cols = rows, cols

    def features(self) -> np.ndarray:
        """(n_states, width + length) float32: the one-hot of the row next to the one-hot of the column."""
        return np.concatenate([np.eye(self.width, dtype=np.float32)[self.rows],
                               np.eye(self.length, dtype=np.float32)[self.cols]], axis=1)

    def expert(self, gamma: float = 0.95, tol: float = 1e-12) -> np.ndarray:
        """The optimal policy (an action per cell) by value iteration with the slip in the model:
        Q(s, a) = sum_a' P(a' | a) [R(s') + gamma V(s') (s' not terminal)], with s' = next_state[s, a'] and
        P(a' | a) = (1 - slip) [a' = a] + slip / 4."""
        reward = self.goal.astype(np.float64)
        move = (1.0 - self.slip) * np.eye(4) + self.slip / 4.0  # move[a, a']: the move made when a is chosen
        v = np.zeros(self.n_states)
        for _ in range(100_000):
            s2 = self.next_state
            q = (reward[s2] + gamma * np.where(self.terminal[s2], 0.0, v[s2])) @ move.T  # (S, A)
            v_new = np.where(self.terminal, 0.0, q.max(axis=1))
            if np.max(np.abs(v_new - v)) < tol:
                break
            v = v_new
        return q.argmax(axis=1)

    def run(self, policy: np.ndarray, episodes: int, horizon: int,
            rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
        """`episodes` episodes of a table policy (an action per cell) from the start, `horizon` steps at most,
        all at once. Returns (reached the goal, per episode; the states each episode acted in, in order)."""
        policy = np.asarray(policy)
        s = np.full(episodes, self.start)
        alive = np.ones(episodes, dtype=bool)
        states = np.full((horizon, episodes), -1)
        for t in range(horizon):
            states[t] = np.where(alive, s, -1)
            a = np.where(rng.random(episodes) < self.slip, rng.integers(0, 4, episodes), policy[s])
            s = np.where(alive, self.next_state[s, a], s)
            alive &= ~self.terminal[s]
        reached = self.goal[s]
        return reached, [col[col >= 0] for col in states.T]

    def states_until(self, policy: np.ndarray, n_states: int, horizon: int, rng: np.random.Generator,
                     batch: int = 8) -> np.ndarray:
        """The states of whole episodes of `policy`, in order, until there are `n_states` (the last one cut)."""
        out, have = [], 0
        while have < n_states:
            for ep in self.run(policy, batch, horizon, rng)[1]:
                out.append(ep)
                have += len(ep)
                if have >= n_states:
                    break
        return np.concatenate(out)[:n_states]
