"""Ensemble size on the hold-outs (r = 1e-3 pools, seeds 0-9): k members per configuration."""
import numpy as np, warnings
warnings.simplefilter("ignore")
from analyse import eval_runs, rm
from servo_pendulum.identify import NarxEnsemble
res = {}
for split in ("end", "mid"):
    runs = {}
    for s in range(10):
        ens = NarxEnsemble.load(f"pool/{split}_r0.001_s{s}.npz")
        rr, y = eval_runs(ens, split)
        runs[s] = rr.reshape(4, 5, -1)  # config-major, 5 members per configuration
    for k in (2, 3, 5):
        vals = [rm(np.median(runs[s][:, :k].reshape(-1, runs[s].shape[-1]), axis=0), y) for s in range(10)]
        res[(split, 4 * k)] = vals
    vals = [rm(np.median(np.concatenate([runs[a], runs[a + 1]], axis=1).reshape(-1, runs[a].shape[-1]), axis=0), y) for a in range(0, 10, 2)]
    res[(split, 40)] = vals
    res[(split, 41)] = [rm(np.median(np.concatenate([runs[a], runs[a + 5]], axis=1).reshape(-1, runs[a].shape[-1]), axis=0), y) for a in range(5)]
for n in (8, 12, 20, 40, 41):
    e, m = np.median(res[("end", n)]), np.median(res[("mid", n)])
    print(f"N={n:2d} end {e:.3f} (mean {np.mean(res[('end', n)]):.3f}) mid {m:.3f} (mean {np.mean(res[('mid', n)]):.3f}) mean-of-medians {(e + m) / 2:.4f} groups {len(res[('end', n)])}")
