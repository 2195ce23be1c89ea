"""Combination rules on the saved pools: hold-outs decide, the test is reported."""
import glob, sys, warnings
import numpy as np
from servo_pendulum.identify import NarxEnsemble
warnings.simplefilter("ignore")
D = np.genfromtxt('/work/shared/data/cascaded_tanks.csv', delimiter=',', skip_header=1)
uE, uV, yE, yV = (D[:, i].copy() for i in range(4))

def runs(ens, u, y):
    L = ens.max_lag
    return ens.simulate_members(u, y[:L])[..., 0], y[L:]

def rm(p, y):
    return float(np.sqrt(np.mean((p - y) ** 2)))

def train_scores(ens, split):
    """Each member's free-run RMSE on its own training data."""
    if split == "end":
        r, y = runs(ens, uE[:768], yE[:768]); return np.sqrt(np.mean((r - y) ** 2, axis=1))
    if split == "mid":
        r1, y1 = runs(ens, uE[:384], yE[:384]); r2, y2 = runs(ens, uE[640:], yE[640:])
        return np.sqrt((np.sum((r1 - y1) ** 2, axis=1) + np.sum((r2 - y2) ** 2, axis=1)) / (len(y1) + len(y2)))
    r, y = runs(ens, uE, yE); return np.sqrt(np.mean((r - y) ** 2, axis=1))

def eval_runs(ens, split):
    L = ens.max_lag
    if split == "end":
        return runs(ens, uE[768 - L:], yE[768 - L:])
    if split == "mid":
        return runs(ens, uE[384 - L:640], yE[384 - L:640])
    return runs(ens, uV, yV)

rules = {
    "median": lambda r, t: np.median(r, axis=0),
    "mean": lambda r, t: np.mean(r, axis=0),
    "trim2": lambda r, t: np.median(r[t <= 2 * np.median(t)], axis=0),
    "trim1.5": lambda r, t: np.median(r[t <= 1.5 * np.median(t)], axis=0),
    "best10": lambda r, t: np.median(r[np.argsort(t)[:10]], axis=0),
    "best5": lambda r, t: np.median(r[np.argsort(t)[:5]], axis=0),
}
if __name__ == "__main__":
    for r_ in sys.argv[1].split(','):
        res = {}
        for split in ("end", "mid", "full"):
            for f in sorted(glob.glob(f"pool/{split}_r{float(r_):g}_s*.npz")):
                ens = NarxEnsemble.load(f)
                t = train_scores(ens, split)
                rr, y = eval_runs(ens, split)
                for name, rule in rules.items():
                    res.setdefault((split, name), []).append(rm(rule(rr, t), y))
                res.setdefault((split, "members"), []).extend([rm(x, y) for x in rr])
        print(f"r={r_}")
        for name in list(rules) + ["members"]:
            row = [np.median(res.get((s, name), [np.nan])) for s in ("end", "mid", "full")]
            n = len(res.get(("full", name), []))
            print(f"  {name:8s} end {row[0]:.3f} mid {row[1]:.3f} test {row[2]:.3f}  (n_full={n})", [round(v, 3) for v in res.get(("full", name), [])][:5])
