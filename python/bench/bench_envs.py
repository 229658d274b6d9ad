"""Env steps/s from Python, side by side in one run: ``skild_envs.make_vec``, gymnasium's
``SyncVectorEnv`` over ``skild_envs``' single env, and the reference mini-behavior envs (in
``SyncVectorEnv``, run by a worker process in the reference's own Python environment).

    python python/bench/bench_envs.py --reference-dir DIR --reference-python PY \
        [--envs cleaning_car ...] [--sizes 1 64 1024] [--reference-sizes 1 64] [--seconds 2] \
        [--rounds 3]

DIR holds a checkout of JiahengHu/mini-behavior-ihrl, PY a Python with its dependencies
(minigrid, gym-minigrid, matplotlib, h5py). The reference envs are built with the settings
recorded in ``../shared/traces/<env>.jsonl`` (``evaluate_graph`` on: skild always computes the
graph). Per env, each round runs the three kinds at every size; each figure is the median over
rounds and each ratio the median of the per-round ratios. Actions are uniformly random from a
pre-drawn pool; resets are included. Everything runs on one thread. The reference runs only at
``--reference-sizes``: 1024 reference cleaning_car envs held over 18 GB while still being built.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
MINI_BEHAVIOR = ("installing_printer", "thawing", "cleaning_car")


def timed_steps(step, num_envs, num_actions, seconds, seed=0):
    """Env steps/s of calling ``step(actions)`` for ``seconds`` (after a short warm-up)."""
    rng = np.random.default_rng(seed)
    pool = [rng.integers(0, num_actions, num_envs) for _ in range(64)]
    for i in range(3):
        step(pool[i])
    calls, start = 0, time.perf_counter()
    while True:
        step(pool[calls % len(pool)])
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls * num_envs / elapsed


def reference_settings(shared, env_id):
    with open(Path(shared) / "traces" / f"{env_id}.jsonl") as f:
        first = json.loads(f.readline())
    return first["gym_id"], first["settings"], len(first["action_names"])


def reference_worker():
    """Answer `{"env", "n", "seconds", "shared"}` lines with reference steps/s (runs in the
    reference's Python, with the reference checkout as its working directory)."""
    import gymnasium as gym

    sys.path.insert(0, os.getcwd())
    import mini_behavior  # noqa: F401  (registers the MiniGrid-* ids)

    cache = {}
    for line in sys.stdin:
        job = json.loads(line)
        gym_id, settings, num_actions = reference_settings(job["shared"], job["env"])
        # Built once per env and size (1024 reference envs take minutes and gigabytes), kept
        # while the rounds of one env run.
        if job["env"] not in cache:
            cache.clear()
            cache[job["env"]] = {}
        built = cache[job["env"]]
        if job["n"] not in built:
            make = lambda: gym.make(gym_id, **settings)  # noqa: E731
            built[job["n"]] = gym.vector.SyncVectorEnv([make] * job["n"])
            built[job["n"]].reset(seed=0)
        venv = built[job["n"]]
        rate = timed_steps(venv.step, job["n"], num_actions, job["seconds"])
        print(json.dumps({"steps_per_s": rate}), flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reference-dir", type=Path, required=True)
    p.add_argument("--reference-python", required=True)
    p.add_argument("--shared", type=Path, default=REPO_ROOT.parent / "shared")
    p.add_argument("--envs", nargs="+", default=list(MINI_BEHAVIOR), choices=MINI_BEHAVIOR)
    p.add_argument("--sizes", nargs="+", type=int, default=[1, 64, 1024])
    p.add_argument("--reference-sizes", nargs="+", type=int, default=[1, 64])
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", type=Path, help="also write every measurement here")
    args = p.parse_args()

    import gymnasium as gym

    import skild_envs

    worker = subprocess.Popen(
        [args.reference_python, os.path.abspath(__file__), "--worker"],
        cwd=args.reference_dir, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        stderr=subprocess.DEVNULL,
    )

    def reference(env_id, n):
        job = {"env": env_id, "n": n, "seconds": args.seconds, "shared": str(args.shared.resolve())}
        worker.stdin.write(json.dumps(job) + "\n")
        worker.stdin.flush()
        answer = worker.stdout.readline()
        if not answer:
            raise RuntimeError(f"the reference worker stopped while running {env_id} x {n}")
        return json.loads(answer)["steps_per_s"]

    rates = {}  # (env, n, kind) -> [steps/s per round]
    for env_id in args.envs:
        for r in range(args.rounds):
            a = skild_envs.env_layout(env_id).num_actions
            for n in args.sizes:
                vec = skild_envs.make_vec(env_id, n, seed=r)
                vec.reset(seed=r)
                sync = gym.vector.SyncVectorEnv([lambda: skild_envs.SkildEnv(env_id)] * n)
                sync.reset(seed=r)
                kinds = {
                    "make_vec": lambda: timed_steps(vec.step, n, a, args.seconds, r),
                    "sync": lambda: timed_steps(sync.step, n, a, args.seconds, r),
                }
                if n in args.reference_sizes:
                    kinds["reference"] = lambda: reference(env_id, n)
                for kind, run in kinds.items():
                    rates.setdefault((env_id, n, kind), []).append(run())
                    print(f"round {r} {env_id} x{n} {kind}: {rates[(env_id, n, kind)][-1]:,.0f} steps/s",
                          file=sys.stderr, flush=True)
    worker.stdin.close()
    worker.wait()

    med = statistics.median
    print("| env | envs | make_vec steps/s | SyncVectorEnv(skild single) steps/s | reference steps/s "
          "| make_vec / reference | make_vec / SyncVectorEnv |")
    print("|---|---|---|---|---|---|---|")
    for env_id in args.envs:
        for n in args.sizes:
            v, s = rates[(env_id, n, "make_vec")], rates[(env_id, n, "sync")]
            ref = rates.get((env_id, n, "reference"))
            ref_rate = f"{med(ref):,.0f}" if ref else "not run"
            ref_ratio = f"{med([x / y for x, y in zip(v, ref)]):,.0f}×" if ref else "–"
            print(f"| {env_id} | {n} | {med(v):,.0f} | {med(s):,.0f} | {ref_rate} "
                  f"| {ref_ratio} | {med([x / y for x, y in zip(v, s)]):,.1f}× |")
    if args.json:
        args.json.write_text(json.dumps([
            {"env": e, "envs": n, "kind": k, "steps_per_s": v} for (e, n, k), v in rates.items()
        ], indent=1))


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        reference_worker()
    else:
        main()
