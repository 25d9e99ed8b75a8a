"""Benchmark of the algorithm core (no ROS): rollout speed against raw MuJoCo, the split
of one iteration, an optional side-by-side with sb3-contrib TRPO, and simulator scale.

    python scripts/bench_core.py                      # Swimmer-v4 and Hopper-v4
    python scripts/bench_core.py --scale 64 --scale-steps 256   # N=64 agents in one process

Results are printed as a table (and --json FILE writes them); docs/benchmarks.md
reports what was seen on the project's machine.
"""
from __future__ import annotations

import argparse
import json
import time

import mujoco

from fednpg.config import from_dict
from fednpg.simulate import build, run_round
from fednpg_agent_node.agent import limit_threads
from fednpg_agent_node.rollout import make_env
from fednpg_server_node.server import RoundResult


def raw_physics_rate(env_id: str, steps: int) -> float:
    """Env steps/s of bare mujoco.mj_step x frame_skip on the same model."""
    env, _ = make_env(env_id, 0)
    model, data, skip = env.model, env.data, env.frame_skip
    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=skip)
    return steps / (time.perf_counter() - t)


def iteration_split(env_id: str, rounds: int) -> dict:
    """One agent at the paper's T: seconds per phase, averaged over ``rounds`` rounds (after one warm-up)."""
    cfg = from_dict({"env": env_id, "agents": 1, "iterations": rounds + 1})
    agents, server = build(cfg)
    sums: dict[str, float] = {}
    for k in range(rounds + 1):
        t0 = time.perf_counter()
        msg, phases = server.open_round(), {"line search": 0.0, "server": 0.0}
        while True:  # the local step, then the line search's probe and trial
            ta = time.perf_counter()
            reply = agents[0].handle(msg)
            tb = time.perf_counter()
            if msg.kind != "global":
                phases["line search"] += tb - ta
            server.offer(reply)
            out = server.close_phase()
            phases["server"] += time.perf_counter() - tb
            if isinstance(out, RoundResult):
                break
            msg = out
        if k == 0:
            continue
        for name, value in {**agents[0].report.timings, **phases}.items():
            sums[name] = sums.get(name, 0.0) + value / rounds
        sums["total"] = sums.get("total", 0.0) + (time.perf_counter() - t0) / rounds
    sums["steps"] = cfg.agent.steps
    sums["d"] = agents[0].d
    return sums


def sb3_trpo(env_id: str, steps: int) -> dict | None:
    """sb3-contrib TRPO on the same number of steps, if installed (not a dependency)."""
    try:
        import gymnasium as gym
        from sb3_contrib import TRPO
    except ImportError:
        return None
    model = TRPO("MlpPolicy", gym.make(env_id), n_steps=steps, batch_size=128, seed=0, device="cpu",
                 policy_kwargs={"net_arch": [64, 64]})
    t = time.perf_counter()
    model.learn(total_timesteps=steps * 3)
    total = time.perf_counter() - t
    env = gym.make(env_id)
    env.reset(seed=0)
    t = time.perf_counter()
    obs = env.reset()[0]
    for _ in range(steps):
        action, _ = model.predict(obs)
        obs, _, term, trunc, _ = env.step(action)
        if term or trunc:
            obs = env.reset()[0]
    collect = steps / (time.perf_counter() - t)
    return {"end_to_end_steps_per_s": steps * 3 / total, "collect_steps_per_s": collect}


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def scale(n: int, steps: int, rounds: int) -> dict:
    before = rss_mb()
    cfg = from_dict({"env": "Swimmer-v4", "agents": n, "iterations": rounds, "steps": steps})
    agents, server = build(cfg)
    run_round(agents, server)  # first round allocates the batches
    after_build = rss_mb()
    t = time.perf_counter()
    for _ in range(rounds):
        res = run_round(agents, server)
    per_round = (time.perf_counter() - t) / rounds
    return {"agents": n, "steps": steps, "mb_per_agent": (after_build - before) / n, "s_per_round": per_round,
            "participants": len(res.participants)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default="Swimmer-v4,Hopper-v4")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--scale", type=int, default=0, help="also time N agents in one process")
    p.add_argument("--scale-steps", type=int, default=256)
    p.add_argument("--json", help="write the results here")
    a = p.parse_args()
    limit_threads(1)
    out: dict = {}
    for env_id in a.envs.split(","):
        raw = raw_physics_rate(env_id, 20000)
        split = iteration_split(env_id, a.rounds)
        rollout_rate = split["steps"] / split["rollout"]
        update = split["critic"] + split["solve"] + split["line search"]
        out[env_id] = {"raw_steps_per_s": raw, "rollout_steps_per_s": rollout_rate,
                       "rollout_share_of_raw": rollout_rate / raw, "update_share_of_iteration": update / split["total"],
                       **split}
        print(f"{env_id}: d={split['d']} T={split['steps']}  raw physics {raw:,.0f} steps/s  rollout "
              f"{rollout_rate:,.0f} steps/s ({100 * rollout_rate / raw:.0f}% of raw, target >= 50%)")
        print(f"  one iteration {split['total'] * 1000:.0f} ms: rollout {split['rollout'] * 1000:.0f}, critic "
              f"{split['critic'] * 1000:.0f}, FVP/CG {split['solve'] * 1000:.0f}, line search "
              f"{split['line search'] * 1000:.0f}, server {split['server'] * 1000:.1f} ms;"
              f" update (critic + CG + line search) {100 * update / split['total']:.0f}% of the iteration (target <= 30%)")
        if env_id.startswith("Swimmer"):
            sb3 = sb3_trpo(env_id, split["steps"])
            if sb3:
                out[env_id]["sb3_contrib_trpo"] = sb3
                print(f"  sb3-contrib TRPO: {sb3['end_to_end_steps_per_s']:,.0f} steps/s end to end, collection "
                      f"{sb3['collect_steps_per_s']:,.0f} steps/s ({100 * sb3['collect_steps_per_s'] / raw:.0f}% of raw);"
                      f" ours end to end {split['steps'] / split['total']:,.0f} steps/s")
            else:
                print("  sb3-contrib not installed: no TRPO side-by-side")
    if a.scale:
        s = scale(a.scale, a.scale_steps, 3)
        out["scale"] = s
        print(f"scale: N={s['agents']} agents (T={s['steps']}) in one process: {s['mb_per_agent']:.1f} MB per agent, "
              f"{s['s_per_round']:.2f} s per round")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2, default=float)


if __name__ == "__main__":
    main()
