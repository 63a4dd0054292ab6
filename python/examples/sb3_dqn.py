"""Stable-Baselines3's DQN on the cinedrone Gymnasium environment (not run in CI: torch is
about 4 GB). Install: `pip install ./python stable-baselines3`.

    python python/examples/sb3_dqn.py --timesteps 1500 --out sb3-dqn

The observation is a Dict, so SB3 flattens it with MultiInputPolicy (the map lane, the
one-hot shot and the count, as the Rust DQN sees them). 1500 steps are 300 episodes of 5
steps, the paper's block-world budget. The trained agent is then scored with
`cinedrone.evaluate` on the Rust evaluator's episodes (seed 4242, never used in training),
beside the built-in baselines.
"""

import argparse

import cinedrone


def main():
    from stable_baselines3 import DQN

    p = argparse.ArgumentParser()
    p.add_argument("--world", default="blockworld-train")
    p.add_argument("--route", default="path")
    p.add_argument("--timesteps", type=int, default=1500)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="sb3-dqn")
    a = p.parse_args()
    env = cinedrone.make(a.world, a.route)
    # gamma 0.3 and a short exploration schedule as cinedrone's own DQN defaults.
    model = DQN("MultiInputPolicy", env, gamma=0.3, learning_starts=50, exploration_fraction=0.5, target_update_interval=50, seed=a.seed, verbose=1)
    model.learn(total_timesteps=a.timesteps)
    model.save(a.out)

    def policy(obs):
        action, _ = model.predict(obs, deterministic=True)
        return int(action)

    for world in ["blockworld-train", "blockworld-test1", "blockworld-test2"]:
        sb3 = cinedrone.evaluate(world, "path", policy, episodes=100, seed=4242, name="sb3-dqn")
        back = cinedrone.evaluate(world, "path", "back", episodes=100, seed=4242)
        print(f"{world}: sb3-dqn {sb3['mean_reward_per_step']:.3f}  back {back['mean_reward_per_step']:.3f}")


if __name__ == "__main__":
    main()
