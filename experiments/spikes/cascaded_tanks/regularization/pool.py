"""Train and save recipe ensembles for the end / mid hold-outs and the whole record, per r and seed."""
import os, sys, time, warnings
import numpy as np
from servo_pendulum.identify import fit
warnings.simplefilter("ignore")
D = np.genfromtxt('/work/shared/data/cascaded_tanks.csv', delimiter=',', skip_header=1)
uE, uV, yE, yV = (D[:, i].copy() for i in range(4))
rs = [float(v) for v in sys.argv[1].split(',')]
seeds = [int(v) for v in sys.argv[2].split(',')]
os.makedirs("pool", exist_ok=True)
for r in rs:
    for s in seeds:
        for split in ("end", "mid", "full"):
            f = f"pool/{split}_r{r:g}_s{s}.npz"
            if os.path.exists(f):
                continue
            t0 = time.time()
            if split == "end":
                e = fit(uE[:768], yE[:768], dt=4.0, seed=s, regularization=r)
            elif split == "mid":
                e = fit([(uE[:384], yE[:384]), (uE[640:], yE[640:])], dt=4.0, seed=s, regularization=r)
            else:
                e = fit(uE, yE, dt=4.0, seed=s, regularization=r)
            e.save(f)
            print(f, round(time.time() - t0, 1), flush=True)
