"""Alternate collection steps between an eager and a torch.compile-d static search step in two workers.

    python docs/bench/search_step/compile/driver.py ROUNDS STEPS SOURCE_TREE [hydra overrides]
"""
import json, os, statistics, subprocess, sys
from pathlib import Path
rounds, steps = int(sys.argv[1]), int(sys.argv[2])
def start(flag):
    env = {**os.environ, "PYTHONPATH": sys.argv[3], "OMP_NUM_THREADS": "1", "COMPILE": flag}
    p = subprocess.Popen([sys.executable, str(Path(__file__).with_name("worker.py")), *sys.argv[4:]], cwd=sys.argv[3], env=env, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    print(flag, p.stdout.readline().strip(), flush=True)
    return p
procs = {"eager": start("0"), "compiled": start("1")}
res = {k: [] for k in procs}
for r in range(rounds):
    for k, p in (procs.items() if r % 2 == 0 else reversed(list(procs.items()))):
        p.stdin.write(f"{steps}\n"); p.stdin.flush()
        res[k].append(json.loads(p.stdout.readline()))
ratios = [b["cpu"] / n["cpu"] for b, n in zip(res["eager"], res["compiled"])]
print("eager cpu s/step", [round(x["cpu"], 4) for x in res["eager"]])
print("compiled cpu s/step", [round(x["cpu"], 4) for x in res["compiled"]])
print("median ratio", round(statistics.median(ratios), 3))
print("visits equal", [b["visits"] == n["visits"] for b, n in zip(res["eager"], res["compiled"])])
print("rv", [(round(b["rv"],4), round(n["rv"],4)) for b, n in zip(res["eager"], res["compiled"])])
