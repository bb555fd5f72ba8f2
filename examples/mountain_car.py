"""Moving Prototypes on gymnasium's MountainCar-v0, from Python alone (no Hydra, no config
files): the settings of `mpq run -m experiment=mountain_car approx=moving`.

    python examples/mountain_car.py                      # 100,000 steps, about a minute
    python examples/mountain_car.py --experiences 5000   # a quick look
"""

from __future__ import annotations

import argparse

import gymnasium

from mpq_cli import ExplorationConfig, MovingConfig, MovingPrototypes, gym_domain, learn_gym


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiences", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = gymnasium.make("MountainCar-v0")  # 200 steps an episode, reward -1 a step
    domain = gym_domain(env, bins=20)  # position x velocity on a 21 x 21 grid, 3 actions
    # the gym problem's settings file (conf/tuning/gym_moving.yaml): a leaf ruptures on its
    # third large update, and merges where Q moves by at most 1% of its range
    approx = MovingPrototypes(domain, MovingConfig(rupture_evidence=3, merging_threshold=0.01),
                              alpha=0.5, gamma=1.0)
    # greedy from the start: Q starts at 0, above every return, so it explores by itself
    result = learn_gym(approx, env, args.experiences, seed=args.seed,
                       exploration=ExplorationConfig(epsilon=0.0))
    print(f"MountainCar-v0 after {args.experiences:,} steps: greedy return "
          f"{result['return']:.1f} over {len(result['returns'])} episodes, "
          f"{approx.tuples:,} tuples")


if __name__ == "__main__":
    main()
