#!/usr/bin/env python3
"""Throughput of cde_rs's Gymnasium envs, the wrist image every step.

It prints the JSON fields of its MuJoCo counterpart, which steps FrankaKitchen-v1 the same way:
one line per run and a summary line, with `steps_per_s` (wall clock) and
`steps_per_cpu_s` (per CPU-second of the process, all threads: rayon's physics workers and the
renderer's, lavapipe's without a GPU), the per-core figure to compare on a shared machine.

Modes
  single : gymnasium.make("cde/<Task>-v0").step(random action); every step returns the rendered
           84x84 wrist image and the concept masks (the renderer's object ids: segmentation).
  vector : gymnasium.make_vec("cde/<Task>-v0", num_envs=N), one Rust BatchEnv (physics on rayon,
           one render batch per step); a step counts N env steps.

Steps are counted across episode ends, as kitchen_fps.py does: `reset()` is called at every end
(the vector env autoresets) and its time is included.

Usage:
  python cde-py/bench/fps.py --mode single --steps 2000 --runs 3
  python cde-py/bench/fps.py --mode single --steps 2000 --runs 3 --render-quality flat
  python cde-py/bench/fps.py --mode vector --num-envs 8 --steps 500 --runs 3
"""

import argparse
import json
import os
import statistics
import time

import gymnasium as gym
import numpy as np

import cde_rs


def run_once(mode, task, steps, num_envs, seed, warmup, render_quality):
    env_id = cde_rs.ENV_IDS[task]
    camera = {"render_quality": render_quality}
    if mode == "single":
        env = gym.make(env_id, camera=camera)
        env.reset(seed=seed)
    else:
        env = gym.make_vec(env_id, num_envs=num_envs, camera=camera)
        env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(warmup):
        env.step(env.action_space.sample())

    n_resets = 0
    reset_s = 0.0
    checksum = 0.0
    t0 = time.perf_counter()
    t_cpu0 = time.process_time()
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        checksum += float(np.asarray(obs)[..., 42, 42, 0].sum()) + float(info["masks"].sum())
        if mode == "single" and (terminated or truncated):
            tr = time.perf_counter()
            env.reset()
            reset_s += time.perf_counter() - tr
            n_resets += 1
        elif mode == "vector":
            n_resets += int(np.sum(terminated | truncated))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - t_cpu0
    env.close()
    env_steps = steps * (num_envs if mode == "vector" else 1)
    return dict(
        mode=mode,
        task=task,
        num_envs=num_envs if mode == "vector" else 1,
        steps=env_steps,
        wall_s=round(wall, 4),
        steps_per_s=round(env_steps / wall, 2),
        cpu_s=round(cpu, 4),
        steps_per_cpu_s=round(env_steps / cpu, 2),
        resets=n_resets,
        reset_wall_s=round(reset_s, 3),
        checksum=checksum,
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", default="single", choices=["single", "vector"])
    ap.add_argument("--task", default="microwave", choices=sorted(cde_rs.ENV_IDS))
    ap.add_argument("--steps", type=int, default=2000, help="env.step calls per run (x num_envs env steps in vector mode)")
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--warmup", type=int, default=5, help="untimed steps before timing")
    ap.add_argument("--render-quality", default="textured", choices=["textured", "flat"],
                    help="the wrist camera's look (camera.render_quality)")
    a = ap.parse_args()

    results = []
    for i in range(a.runs):
        r = run_once(a.mode, a.task, a.steps, a.num_envs, a.seed + i, a.warmup, a.render_quality)
        r["render_quality"] = a.render_quality
        r["loadavg_1m_after"] = round(os.getloadavg()[0], 2)
        print(json.dumps(r), flush=True)
        results.append(r)
    summary = dict(
        summary=True,
        env=cde_rs.ENV_IDS[a.task],
        mode=a.mode,
        render_quality=a.render_quality,
        num_envs=results[0]["num_envs"],
        steps=results[0]["steps"],
        runs=a.runs,
        median_steps_per_s=statistics.median(r["steps_per_s"] for r in results),
        median_steps_per_cpu_s=statistics.median(r["steps_per_cpu_s"] for r in results),
        gymnasium=gym.__version__,
        numpy=np.__version__,
        affinity=sorted(os.sched_getaffinity(0)),
        RAYON_NUM_THREADS=os.environ.get("RAYON_NUM_THREADS"),
        LP_NUM_THREADS=os.environ.get("LP_NUM_THREADS"),
    )
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
