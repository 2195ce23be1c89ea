"""End-to-end recipe (only the estimation record is used for every choice), timed.

    python recipe.py R1   # the configuration chosen by the hold-outs among CANDIDATES
    python recipe.py R2   # the configuration fixed to lags 5/5, hidden 5 (NOT a hold-out choice)
Writes results/recipe_<name>.json: per recipe seed the choice, hold-out scores, test RMSE of each
member and of the ensemble (median and mean of the members' clipped free runs), wall times."""
import json, sys, time
from common import *

CURRICULUM = [(10, 20), (50, 20), (200, 20), (0, 300)]          # (horizon, epochs); 0 = full length
CANDIDATES = [(5, 3, 3), (4, 4, 5), (5, 5, 5), (6, 6, 5)]       # (input lags, output lags, hidden)
N_SELECT = 5      # members per candidate and hold-out when choosing
N_ENS = 10        # members of the final ensemble
HOLD = 256        # hold-out length (25 %)


def train(u, y, episode, cfg, seed):
    nu, ny, h = cfg
    m = NarxModel.fit(u, y, episode=episode, input_lags=nu, output_lags=ny, hidden=h, normalization='standard',
                      seed=seed, structure='linear+tansig', max_epochs=0)
    lens = [np.sum(episode == e) for e in np.unique(episode)] if episode is not None else [len(u)]
    longest_window = min(n for n in lens if n > m.max_lag) - m.max_lag
    for hz, ep in CURRICULUM:
        hz = longest_window if hz == 0 else min(hz, longest_window)
        m = m.refine(u, y, episode=episode, horizon=hz, max_epochs=ep, validation_fraction=0.0)
    return m


def holdouts(y, u):
    """The end stretch, and the most central stretch (starts on multiples of HOLD/4) whose samples lie
    in the range of the rest (<= 1 % outside, for u and y) and hold no sample at the record's maximum."""
    n = len(y); out = [n - HOLD]
    best = None
    for s in range(0, n - HOLD + 1, HOLD // 4):
        ho = np.r_[s:s + HOLD]; tr = np.setdiff1d(np.arange(n), ho)
        outside = max(np.mean((y[ho] < y[tr].min()) | (y[ho] > y[tr].max())), np.mean((u[ho] < u[tr].min()) | (u[ho] > u[tr].max())))
        if outside <= 0.01 and not np.any(y[ho] >= y.max() - 1e-9):
            shortest = min(s, n - s - HOLD)
            if best is None or shortest > best[0]:
                best = (shortest, s)
    if best is not None and best[1] != out[0]:
        out.append(best[1])
    return out


def ens_run(runs, how='median'):
    r = np.asarray(runs)
    return np.median(r, 0) if how == 'median' else np.mean(r, 0)


def recipe(u, y, seed, candidates, log):
    t0 = time.perf_counter(); times = {}
    clip = clip_bounds(y)
    scores = {}
    if len(candidates) > 1:
        starts = holdouts(y, u)
        log['holdouts'] = starts
        for cfg in candidates:
            per = []
            for a in starts:
                keep = np.r_[0:a, a + HOLD:len(y)]
                ep = np.r_[np.zeros(a, int), np.ones(len(y) - a - HOLD, int)]
                ep = ep if a > 0 and a + HOLD < len(y) else None
                runs = []
                for i in range(N_SELECT):
                    m = train(u[keep], y[keep], ep, cfg, 1000 * seed + 100 + i)
                    runs.append(free_run(m, u[a:a + HOLD], y[a:a + HOLD], clip))
                per.append(rmse(ens_run(runs), y[a + m.max_lag:a + HOLD]))
            scores[str(cfg)] = (float(np.sqrt(np.mean(np.square(per)))), [float(p) for p in per])
        cfg = min(candidates, key=lambda c: scores[str(c)][0])
    else:
        cfg = candidates[0]
    times['choose'] = time.perf_counter() - t0
    members = []; tm = []
    for i in range(N_ENS):
        t = time.perf_counter(); members.append(train(u, y, None, cfg, 1000 * seed + i)); tm.append(time.perf_counter() - t)
    times['members'] = float(sum(tm)); times['per_member'] = float(np.mean(tm)); times['total'] = time.perf_counter() - t0
    log.update(choice=cfg, scores=scores, times=times)
    return members, clip


if __name__ == '__main__':
    name = sys.argv[1]
    cands = CANDIDATES if name == 'R1' else [(5, 5, 5)]
    allres = []
    for seed in range(5):
        log = {'seed': seed}
        members, clip = recipe(uEst, yEst, seed, cands, log)
        L = members[0].max_lag
        runs = [free_run(m, uVal, yVal, clip) for m in members]
        log['test_members'] = [rmse(r, yVal[L:]) for r in runs]
        log['test_ens_median'] = rmse(ens_run(runs), yVal[L:]); log['test_ens_mean'] = rmse(ens_run(runs, 'mean'), yVal[L:])
        log['test_ens5_median'] = rmse(ens_run(runs[:5]), yVal[L:])
        log['test_noclip_members'] = [fr_rmse(m, uVal, yVal) for m in members]
        allres.append(log)
        print(json.dumps({k: (np.round(v, 3).tolist() if isinstance(v, (list, float)) else v) for k, v in log.items()}, default=str), flush=True)
    first = [r['test_members'][0] for r in allres]
    print(name, 'single member (first of each seed) median %.3f [%.3f, %.3f]' % (np.median(first), min(first), max(first)),
          '| ensemble-10 median-combined per seed', np.round([r['test_ens_median'] for r in allres], 3),
          '| mean-combined', np.round([r['test_ens_mean'] for r in allres], 3),
          '| wall per recipe %.1f s' % np.mean([r['times']['total'] for r in allres]))
    json.dump(allres, open(f'results/recipe_{name}.json', 'w'), default=float, indent=1)
