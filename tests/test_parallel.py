"""run_parallel: jobs in fresh worker processes give exactly what they give in-process, in job order."""

import pytest

from offline_rl.parallel import JobFailed, run_parallel


def test_workers_give_the_same_results_as_in_process_and_keep_the_order():
    from offline_rl.course.cartpole import dataset_facts  # noqa: F401 - a package function is importable

    jobs = [{"seed": s, "n": n} for s, n in [(0, 5), (1, 3), (2, 4)]]
    here = run_parallel(_seeded_draws, jobs, workers=1, progress=False)
    there = run_parallel(_seeded_draws, jobs, workers=2, progress=False)
    assert here == there
    assert [len(r) for r in there] == [5, 3, 4]


def test_a_failing_job_names_itself():
    with pytest.raises(JobFailed, match="boom at 1"):
        run_parallel(_fails_at_one, [{"i": 0}, {"i": 1}], workers=2, progress=False)


def test_a_function_defined_in_main_or_a_closure_is_refused_with_advice():
    with pytest.raises(ValueError, match="importable by name"):
        run_parallel(lambda seed: seed, [{"seed": 0}, {"seed": 1}], workers=2, progress=False)


def _seeded_draws(seed: int, n: int) -> list[float]:
    import torch

    from offline_rl.utils import seed_everything

    seed_everything(seed)
    return torch.rand(n).tolist()


def _fails_at_one(i: int) -> int:
    if i == 1:
        raise RuntimeError(f"boom at {i}")
    return i
