"""Alternate collection steps between two source trees (BASE, NEW: checkouts of the package) in two
persistent workers, so both see the same machine load; the median per-round CPU ratio and whether every
round gave the same visit counts and root values.

    python docs/bench/search_step/driver.py BASE NEW ROUNDS STEPS [hydra overrides]
"""
import json, os, statistics, subprocess, sys
from pathlib import Path
rounds, steps = int(sys.argv[3]), int(sys.argv[4])
extra = sys.argv[5:]
def start(path):
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, str(Path(__file__).with_name("worker.py")), *extra], cwd=path, env=env, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p
procs = {"base": start(sys.argv[1]), "new": start(sys.argv[2])}
res = {k: [] for k in procs}
for r in range(rounds):
    for k, p in (procs.items() if r % 2 == 0 else reversed(list(procs.items()))):
        p.stdin.write(f"{steps}\n"); p.stdin.flush()
        res[k].append(json.loads(p.stdout.readline()))
ratios = [b["cpu"] / n["cpu"] for b, n in zip(res["base"], res["new"])]
print("base cpu s/step", [round(x["cpu"], 4) for x in res["base"]])
print("new  cpu s/step", [round(x["cpu"], 4) for x in res["new"]])
print("ratios", [round(x, 2) for x in ratios])
print("median ratio", round(statistics.median(ratios), 3), "median base", round(statistics.median(x["cpu"] for x in res["base"]), 4),
      "median new", round(statistics.median(x["cpu"] for x in res["new"]), 4))
print("same visits every round", all(b["visits"] == n["visits"] for b, n in zip(res["base"], res["new"])),
      "same root values", all(b["rv"] == n["rv"] for b, n in zip(res["base"], res["new"])))
for p in procs.values():
    p.stdin.close(); p.wait()
