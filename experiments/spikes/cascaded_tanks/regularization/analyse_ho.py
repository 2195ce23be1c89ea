import sys, glob, numpy as np, warnings
warnings.simplefilter("ignore")
from analyse import train_scores, eval_runs, rm
from servo_pendulum.identify import NarxEnsemble
for r in sys.argv[1].split(','):
    out = {}
    for split in ("end", "mid"):
        vals = []
        for s in range(10):
            f = f"pool/{split}_r{float(r):g}_s{s}.npz"
            ens = NarxEnsemble.load(f)
            rr, y = eval_runs(ens, split)
            vals.append(rm(np.median(rr, axis=0), y))
        out[split] = vals
    e, m = np.median(out["end"]), np.median(out["mid"])
    print(f"r={r} end median {e:.3f} mean {np.mean(out['end']):.3f} | mid median {m:.3f} mean {np.mean(out['mid']):.3f} | mean of medians {(e+m)/2:.4f}")
