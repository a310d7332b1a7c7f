"""What a follower that sees only the wok can reach on coordination.py's test sets: the demonstrator's own bound.

A demonstration's spatula is the demonstrator's nominal response to its wok motion plus the demonstrator's
randomness (`demonstrator.follower`: coupling and tremor drawn per demonstration), which nothing in the wok's
motion tells. So the best a wok-only follower can expect against a test demonstration is the noise-free response
to the same wok motion (the conditional mean). Per test set, with coordination.py's sets, normaliser and metrics:

  floor        two demonstrator samples for the same wok motion (coordination.py's floor)
  bound        the noise-free response against the test demonstrations: what a perfect follower scores
  one sample   one demonstrator sample against the noise-free response

and the bound's nDTW as a share of the floor, against the held-out goal (HELD_OUT_FLOOR_RATIO). The
adjusted-leader set's reference is the noise-free response itself: there the bound is 0. Both training copies'
normalisers (`--blade-height scaled`, `kept`) are scored: the test sets are the same either way. No model is
trained: seconds.

Writes benchmarks/results/coordination_bound.json.
Usage: python benchmarks/coordination_bound.py [--demos 3 --held-out-demos 12 --cycles 4 --seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench_common import save_result
from coordination import DT, HELD_OUT_FLOOR_RATIO, held_out_set, paper_set, scores

from stirfry_datasets import demonstrator

RESULTS = Path(__file__).parent / "results" / "coordination_bound.json"
TEST_SCALE = 0.85  # the paper set's test copy (stirfry_datasets.cli.PAPER_SPLITS)


def bounds(demos: int, held_out_demos: int, cycles: int, seed: int, blade_height: str) -> dict:
    paper, held = (paper_set(demos, cycles, seed, 8, blade_height),
                   held_out_set(held_out_demos, cycles, seed, 16, 0, blade_height))
    # the same base demonstrations the sets were drawn from (coordination.paper_set, held_out_set)
    paper_demos = [demonstrator.sample_demo(seed + d, n_cycles=cycles) for d in range(demos)]
    test_demos = [demonstrator.sample_demo(seed + d, n_cycles=cycles) for d in range(held_out_demos)][-len(held.tests["held_out"]):]
    noise_free = lambda d: demonstrator.follower(d.left, d.phase, DT, None, noise=False)  # noqa: E731
    responses = dict(
        paper=[demonstrator.scale_demo(demonstrator.Demo(d.left, noise_free(d), d.phase, d.cycle), TEST_SCALE,
                                       blade_height).right for d in paper_demos],
        held_out=[noise_free(d) for d in test_demos])
    out = {}
    for s, name in ((paper, "paper"), (held, "held_out")):
        truth = [e.right for e in s.tests[name]]
        samples, others = s.floors[name]
        floor, bound = scores(samples, others, s.norm), scores(responses[name], truth, s.norm)
        out[name] = dict(episodes=len(truth), floor=floor, bound=bound,
                         one_sample_vs_noise_free=scores(samples, responses[name], s.norm),
                         bound_ndtw_vs_floor=round(bound["ndtw"] / floor["ndtw"], 3))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=3, help="base demos of the paper set")
    parser.add_argument("--held-out-demos", type=int, default=12, help="base demos of the held-out set")
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    by_copies = {bh: bounds(args.demos, args.held_out_demos, args.cycles, args.seed, bh)
                 for bh in demonstrator.BLADE_HEIGHTS}
    save_result(RESULTS, dict(by_blade_height=by_copies, demos=args.demos, held_out_demos=args.held_out_demos,
                              cycles=args.cycles, seed=args.seed, held_out_goal_ratio=HELD_OUT_FLOOR_RATIO))


if __name__ == "__main__":
    main()
