"""Recap exercise 1: tiny IRL on the 5x5 grid (projection method, one-hot features, 30 iterations).

Run: python solutions/recap_1_tiny_irl.py [--seeds 0 1 2] [--out results/recap]
Shows: the recovered reward's greedy policy is the expert's (up to ties) in every state, yet the reward
is not the true one (reward ambiguity), while it still peaks at the goal. Saves tiny_irl.png.
"""

from offline_rl.course import recap

if __name__ == "__main__":
    args = recap.solution_args(__doc__.splitlines()[0])
    result = recap.tiny_irl(seeds=args.seeds or (0, 1, 2, 3, 4), n_iterations=30)
    run = result["runs"][0]
    print(f"seed {run['seed']}: {run['iterations_run']} projection iterations run (the loop stops once a policy "
          f"matches the expert's feature expectations); recovered reward, scaled to max |w| = 1:")
    print((run["w"] / abs(run["w"]).max()).reshape(5, 5).round(2))
    print("true reward:")
    print(run["true_reward"].reshape(5, 5))
    recap.print_claims(result["claims"])
    print(f"figure: {recap.plot_tiny_irl(result, args.out / 'tiny_irl.png')}")
