"""Property-based: every malformed dataset gives a ValueError that names the problem, never a crash."""

import gymnasium as gym
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offline_rl.data import OfflineDataset

OBS_SPACE = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
DISCRETE = gym.spaces.Discrete(2)
BOX = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


def episode(rng, T, continuous):
    return {"observations": rng.normal(size=(T + 1, 3)).astype(np.float32),
            "actions": rng.uniform(-1, 1, (T, 2)).astype(np.float32) if continuous else rng.integers(0, 2, T),
            "rewards": rng.normal(size=T),
            "terminations": np.r_[np.zeros(T - 1, bool), [True]],
            "truncations": np.zeros(T, bool)}


FIELDS = ["observations", "actions", "rewards", "terminations", "truncations"]
CORRUPTIONS = ["drop_row", "add_row", "nan", "posinf", "neginf", "strings", "object", "wrong_width", "scalar",
               "empty_episode", "missing", "unterminated", "early_done", "non_bool_flag", "bad_action"]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**16), n_eps=st.integers(1, 4), T=st.integers(2, 8),
       victim_frac=st.floats(0, 0.999), field=st.sampled_from(FIELDS), how=st.sampled_from(CORRUPTIONS),
       step_frac=st.floats(0, 0.999), continuous=st.booleans())
def test_malformed_datasets_raise_value_errors_naming_the_problem(seed, n_eps, T, victim_frac, field, how,
                                                                   step_frac, continuous):
    rng = np.random.default_rng(seed)
    eps = [episode(rng, T, continuous) for _ in range(n_eps)]
    victim = int(victim_frac * n_eps)
    ep = eps[victim]
    step = int(step_frac * T)
    arr = ep[field]
    expect = [field]  # the message must name the field (or what is wrong) ...
    if how == "drop_row":
        ep[field] = arr[:-1] if len(arr) > 1 else arr[:0]
        expect = [field, "rows"] if field != "rewards" else ["rows"]
    elif how == "add_row":
        ep[field] = np.concatenate([arr, arr[-1:]])
        expect = ["rows"] if field != "terminations" and field != "truncations" else ["rows"]
    elif how in ("nan", "posinf", "neginf"):
        if field in ("terminations", "truncations"):
            ep[field] = arr.astype(np.float64)
        else:
            ep[field] = arr.astype(np.float64)
        ep[field][step] = {"nan": np.nan, "posinf": np.inf, "neginf": -np.inf}[how]
        expect = [f"episode {victim}", field]
    elif how == "strings":
        ep[field] = np.array(["x"] * len(arr))
        expect = [f"episode {victim}", field, "dtype"]
    elif how == "object":
        ep[field] = [np.zeros(2), np.zeros(3)] + [0] * (len(arr) - 2)
        expect = [f"episode {victim}", field]
    elif how == "wrong_width":
        ep[field] = np.zeros((len(arr), 5))
        expect = [f"episode {victim}"]
    elif how == "scalar":
        ep[field] = np.float64(1.0)
        expect = [f"episode {victim}", field, "scalar"]
    elif how == "empty_episode":
        for k in FIELDS:
            ep[k] = ep[k][:1] if k == "observations" else ep[k][:0]
        expect = [f"episode {victim}", "empty"]
    elif how == "missing":
        del ep[field]
        expect = [f"episode {victim}", field, "missing"]
    elif how == "unterminated":
        ep["terminations"] = np.zeros(T, bool)
        ep["truncations"] = np.zeros(T, bool)
        expect = [f"episode {victim}", f"step {T - 1}", "neither a termination nor a truncation"]
    elif how == "early_done":
        ep["truncations"] = ep["truncations"].copy()
        ep["truncations"][min(step, T - 2)] = True
        expect = [f"episode {victim}", "before the last step"]
    elif how == "non_bool_flag":
        ep["terminations"] = ep["terminations"].astype(np.float64) * 2.0
        expect = [f"episode {victim}", "terminations", "booleans"]
    elif how == "bad_action":
        if continuous:
            ep["actions"] = np.zeros((T, 3), np.float32)
            expect = [f"episode {victim}", "actions", "shape"]
        else:
            ep["actions"] = ep["actions"].copy()
            ep["actions"][step] = 7
            expect = [f"episode {victim}, step {step}", "actions", "outside Discrete(2)"]
    try:
        OfflineDataset.from_episodes(eps, OBS_SPACE, BOX if continuous else DISCRETE)
    except ValueError as e:
        msg = str(e)
        assert any(name in msg for name in expect[:1]), (how, field, msg)
        assert all(part in msg for part in expect), (how, field, expect, msg)
        return
    # A few corruptions are harmless (e.g. a NaN cast into a float flag column is still caught above);
    # anything that loads must be a genuinely valid dataset.
    raise AssertionError(f"{how} on {field} was accepted")
