"""A random agent flies one episode; the drone camera's frames become an animated GIF.

    python python/examples/random_rollout_gif.py --world blockworld-train --route path --seed 3 --out rollout.gif

Needs pillow (`pip install pillow`). Every frame is crates/render's picture of the camera
after each 6 s step (render_mode="rgb_array").
"""

import argparse

import numpy as np
from PIL import Image

import cinedrone


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--world", default="blockworld-train")
    p.add_argument("--route", default="path")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--out", default="rollout.gif")
    a = p.parse_args()
    env = cinedrone.make(a.world, a.route, render_mode="rgb_array")
    obs, _ = env.reset(seed=a.seed)
    env.action_space.seed(a.seed)
    frames = [env.render()]
    total = 0.0
    while True:
        action = env.action_space.sample()
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        frames.append(env.render())
        print(f"step {info['step']}: {cinedrone.SHOTS[action]:>5}  reward {reward:+.3f}")
        if terminated or truncated:
            break
    images = [Image.fromarray(np.asarray(f)) for f in frames]
    images[0].save(a.out, save_all=True, append_images=images[1:], duration=800, loop=0)
    print(f"return {total:.3f}; wrote {a.out} ({len(images)} frames)")


if __name__ == "__main__":
    main()
