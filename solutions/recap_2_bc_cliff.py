"""Recap exercise 2: the compounding-error cliff of behavioral cloning on CartPole-v1.

Run: python solutions/recap_2_bc_cliff.py [--quick] [--seeds 0 1 2] [--out results/recap]
Trains (or loads from results/cache/) a REINFORCE expert per seed, clones it from 50 episodes, and
measures the clone's episode length from normal starts and from starts jolted by U(+-0.15) on every
state component, then sweeps the jolt from 0 to 0.3 (expert and clone from the same starts).
Saves bc_cliff.png. Every claim is printed with whether it holds.
"""

from offline_rl.course import recap

if __name__ == "__main__":
    args = recap.solution_args(__doc__.splitlines()[0])
    sweep = (0.0, 0.15, 0.3) if args.quick else (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
    seeds = args.seeds or ((0, 1, 2) if args.quick else (0, 1, 2, 3, 4))
    result = recap.bc_cliff(seeds=seeds, eval_episodes=20 if args.quick else 50, sweep=sweep, verbose=True)
    print(f"mean episode length over {len(result['seeds'])} seeds against jolt size:")
    for j, c, e in zip(result["sweep"], result["sweep_clone_mean"], result["sweep_expert_mean"]):
        print(f"  jolt {j:4.2f}: clone {c:6.1f}   expert {e:6.1f}")
    recap.print_claims(result["claims"])
    print(f"figure: {recap.plot_bc_cliff(result, args.out / 'bc_cliff.png')}")
