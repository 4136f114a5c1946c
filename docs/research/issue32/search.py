import sys, json
import numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from tune import evaluate, base
cur = dict(base)
best = evaluate({})[0]; print("start", best, flush=True)
for rnd in range(2):
    for k in base:
        for f in (0.1, 0.3, 3.0, 10.0):
            ch = dict(cur); ch[k] = cur[k] * f
            v = evaluate(ch)
            if v[0] > best + 1e-3:
                best, cur = v[0], ch
                print("better", rnd, k, f, v.round(4), json.dumps(cur), flush=True)
print("final", best, json.dumps(cur))
