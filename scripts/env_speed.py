"""Steps per second of the Gymnasium environment (docs/rl.md, "Speed").

Whole episodes of ``HydroCascade/<rig>-v0`` (default: the paper rig, 24 s), driven by
``CascadeExpert`` and by random actions (``env.action_space.sample()``, seeded), each
timed with ``time.perf_counter`` over the loop of docs/rl.md's recipes; a warm-up episode
first, then the median of ``--repeats`` episodes per policy, interleaved. Beside them,
``Simulation(cfg).run()`` of the same configuration without logs (the compiled loop with
no return to Python between samples). Another checkout: run it with that checkout first
on PYTHONPATH.

    python scripts/env_speed.py --repeats 3
    python scripts/env_speed.py --rig excavator --duration 12
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time


def _episode(env, policy) -> tuple[float, int]:
    obs, info = env.reset(seed=0)
    steps, done = 0, False
    w0 = time.perf_counter()
    while not done:
        obs, _reward, terminated, truncated, info = env.step(policy(obs, info))
        steps += 1
        done = terminated or truncated
    return time.perf_counter() - w0, steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rig", default="paper")
    ap.add_argument("--duration", type=float, default=24.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", help="write the figures as JSON here")
    a = ap.parse_args(argv)

    import gymnasium as gym

    from hydrocascade.config import load_config
    from hydrocascade.envs import CascadeExpert, env_id
    from hydrocascade.sim import Simulation

    overrides = [f"simulation.duration={a.duration}"]
    env = gym.make(env_id(a.rig), overrides=overrides)
    expert = CascadeExpert(env)
    env.action_space.seed(0)
    policies = {"CascadeExpert": expert,
                "random": lambda obs, info: env.action_space.sample()}
    cfg = load_config(None, [f"rig={json.dumps(a.rig)}"] + overrides)
    for p in policies.values():  # warm-up: compiled kernels loaded, caches filled
        _episode(env, p)
    Simulation(cfg).run(pipeline=False)
    walls: dict[str, list[float]] = {k: [] for k in (*policies, "Simulation.run")}
    steps = {}
    for _ in range(a.repeats):
        for name, p in policies.items():
            w, n = _episode(env, p)
            walls[name].append(w)
            steps[name] = n
        w0 = time.perf_counter()
        Simulation(cfg).run(pipeline=False)
        walls["Simulation.run"].append(time.perf_counter() - w0)
    res = {"rig": a.rig, "duration_s": a.duration, "repeats": a.repeats,
           "load_average": os.getloadavg()[0], "cases": {}}
    for name, ws in walls.items():
        med = statistics.median(ws)
        case = {"episode_s": med, "all_s": ws}
        if name in steps:
            case["steps"] = steps[name]
            case["steps_per_s"] = steps[name] / med
            case["us_per_step"] = 1e6 * med / steps[name]
        res["cases"][name] = case
    print(f"{a.rig}, {a.duration:g} s episodes, median of {a.repeats}:")
    for name, c in res["cases"].items():
        extra = f"  {c['steps_per_s']:.0f} steps/s, {c['us_per_step']:.1f} us a step" \
            if "steps" in c else ""
        print(f"  {name:16s} {c['episode_s']:.3f} s{extra}")
    if a.out:
        with open(a.out, "w", encoding="utf-8") as f:
            json.dump(res, f, indent=1)
            f.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
