"""offline-rl: learn offline reinforcement learning from small, readable, from-scratch PyTorch code."""

__version__ = "0.1.0"

from offline_rl import gridworld as _gridworld  # noqa: E402,F401 - registers offline_rl/GridWorld-v0
