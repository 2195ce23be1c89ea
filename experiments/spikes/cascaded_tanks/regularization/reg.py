"""Does weight decay (refine's regularization ratio) help recipe R3? Chosen on the estimation
record's two hold-outs (end: train [0,768) score [768,1024); mid: train [0,384)+[640,1024) as two
episodes, score [384,640)); the test record is reported only."""
import json, sys, time, warnings
import numpy as np
from servo_pendulum.identify import fit
warnings.simplefilter("ignore")
D = np.genfromtxt('/work/shared/data/cascaded_tanks.csv', delimiter=',', skip_header=1)
uE, uV, yE, yV = (D[:, i].copy() for i in range(4))

def score(ens, u, y):
    L = ens.max_lag
    p = np.ravel(ens.simulate(u, y[:L]))
    return float(np.sqrt(np.mean((p - y[L:]) ** 2)))

rs = [float(v) for v in sys.argv[1].split(',')]
seeds = [int(v) for v in sys.argv[2].split(',')]
out = {}
for r in rs:
    row = {"end": [], "mid": [], "test": [], "members_test": []}
    t0 = time.time()
    for s in seeds:
        opts = dict(regularization=r) if r > 0 else {}
        e = fit(uE[:768], yE[:768], dt=4.0, seed=s, **opts)
        row["end"].append(score(e, uE[768 - e.max_lag:], yE[768 - e.max_lag:]))
        m = fit([(uE[:384], yE[:384]), (uE[640:], yE[640:])], dt=4.0, seed=s, **opts)
        row["mid"].append(score(m, uE[384 - m.max_lag:640], yE[384 - m.max_lag:640]))
        t = fit(uE, yE, dt=4.0, seed=s, **opts)
        row["test"].append(score(t, uV, yV))
        from servo_pendulum.identify import NarxEnsemble
        row["members_test"] += [score(NarxEnsemble([mm], t.bound), uV, yV) for mm in t.members]
    row["wall"] = time.time() - t0
    out[r] = row
    print(r, "end %.3f mid %.3f | test ens %.3f members med %.3f" % (np.median(row["end"]), np.median(row["mid"]), np.median(row["test"]), np.median(row["members_test"])), [round(v, 3) for v in row["test"]], flush=True)
json.dump(out, open(f"/work/research11/reg/reg_{sys.argv[1]}_{sys.argv[2]}.json", "w"))
