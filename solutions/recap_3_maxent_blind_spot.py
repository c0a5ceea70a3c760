"""Recap exercise 3: MaxEnt IRL on the grid, and its blind spot.

Run: python solutions/recap_3_maxent_blind_spot.py [--seeds 0 1 2 3 4] [--out results/recap]
Runs MaxEntIRL for 40 rounds with expert visits from every start and prints the correlation of the
recovered and the true reward every 8 rounds; then trains it on data that records only the top two rows
and measures what the reward of the never-seen cells is (agreement across seeds, spread, the goal).
Saves maxent_blind_spot.png.
"""

from offline_rl.course import recap

if __name__ == "__main__":
    args = recap.solution_args(__doc__.splitlines()[0])
    result = recap.maxent_blind_spot(seeds=args.seeds or (0, 1, 2, 3, 4), rounds=40, report_every=8, verbose=True)
    print(f"never-seen cells: spread across seeds {result['spread_blind']:.3f} vs observed {result['spread_seen']:.3f};"
          f" seeds agree on the observed pattern (r = {result['seed_agreement_seen']:.2f}), on the never-seen one "
          f"r = {result['seed_agreement_blind']:.2f}")
    recap.print_claims(result["claims"])
    print(f"figure: {recap.plot_maxent(result, args.out / 'maxent_blind_spot.png')}")
