"""Alternate collection steps between two persistent workers, so both see the same machine load; the
median per-round CPU ratio and whether every round gave the same visit counts and root values.

    python docs/bench/search_step/driver.py BASE NEW ROUNDS STEPS [hydra overrides]
        two source trees (checkouts of the package), eager
    python docs/bench/search_step/driver.py --compile TREE ROUNDS STEPS [hydra overrides]
        one source tree, eager against torch.compile-d static-shape search steps
"""
import json, os, statistics, subprocess, sys
from pathlib import Path
if sys.argv[1] == "--compile":
    tree, rounds, steps, *extra = sys.argv[2:]
    trees = {"eager": (tree, "0"), "compiled": (tree, "1")}
    extra = ["search.static_shapes=true", *extra]
else:
    base, new, rounds, steps, *extra = sys.argv[1:]
    trees = {"base": (base, "0"), "new": (new, "0")}
rounds, steps = int(rounds), int(steps)
def start(name, path, compiled):
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "COMPILE": compiled}
    p = subprocess.Popen([sys.executable, str(Path(__file__).with_name("worker.py")), *extra], cwd=path, env=env,
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    ready = p.stdout.readline().split()
    assert ready and ready[0] == "ready", f"{name} worker did not start"
    print(f"{name}: first 3 steps {ready[1]} s wall", flush=True)
    return p
procs = {name: start(name, *tree) for name, tree in trees.items()}
res = {k: [] for k in procs}
for r in range(rounds):
    for k, p in (procs.items() if r % 2 == 0 else reversed(list(procs.items()))):
        p.stdin.write(f"{steps}\n"); p.stdin.flush()
        res[k].append(json.loads(p.stdout.readline()))
a, b = procs
ratios = [x["cpu"] / y["cpu"] for x, y in zip(res[a], res[b])]
for k in procs:
    print(f"{k} cpu s/step", [round(x["cpu"], 4) for x in res[k]])
print("ratios", [round(x, 2) for x in ratios])
print("median ratio", round(statistics.median(ratios), 3),
      *(f"median {k} {statistics.median(x['cpu'] for x in res[k]):.4f}" for k in procs))
print("same visits every round", all(x["visits"] == y["visits"] for x, y in zip(res[a], res[b])),
      "largest root-value difference", max(abs(x["rv"] - y["rv"]) for x, y in zip(res[a], res[b])))
for p in procs.values():
    p.stdin.close(); p.wait()
