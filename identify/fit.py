"""``fit``: the one-call identifier for logged data (issue 11), recipe R3 of the Cascaded Tanks spike.

The recipe (``experiments/spikes/cascaded_tanks/README.md``, measured there; every choice from the
data given, nothing from a test record):

1. An output bound per output: ``[min - 0.2 range, max]``, the max widened by 0.2 range too unless
   at least 3 samples sit at the max (then the record saturates there).
2. Members of four capacities, (input lags, output lags, hidden) = (5, 3, 3), (4, 4, 5), (5, 5, 5),
   (6, 6, 5), ten seeded members each (seeds ``1000 seed + i``): ``NarxModel.fit(...,
   structure="linear+tansig", normalization="standard", max_epochs=0)`` (the least-squares ARX
   plus Nguyen-Widrow hidden units with zero output weights), then ``refine`` on the free-run error
   over the curriculum horizons 10, 50, 200 (20 epochs each) and whole episodes (``"full"``, 300
   epochs), ``validation_fraction=0``; every horizon capped at the shortest episode less the
   member's ``max_lag``. Lags are capped at a tenth of the shortest episode.
   Every refine stage has weight decay from the noise: MATLAB's regularization ratio
   r = min(:data:`DECAY` x the one-step MSE of least-squares ARX at the largest lags,
   :data:`MAX_REGULARIZATION`) (1e-3 on Cascaded Tanks, chosen there on hold-outs; 1.4e-8 on the
   noise-free pendulum).
3. The result, a :class:`~servo_pendulum.identify.NarxEnsemble`, runs free as the step-wise median
   of its members' free runs, each clipped to the bound.

Why pool capacities rather than choose one by a hold-out: on Cascaded Tanks every hold-out carved
from the estimation record preferred the smaller models, which were worse on the test record; the
mixed pool, median-combined, was better on both hold-outs than the single configurations.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from servo_pendulum import limits
from servo_pendulum.errors import ConfigError, DataError, ResourceLimitError

from .arx import ArxModel
from .ensemble import NarxEnsemble
from .narx import NarxModel
from .narx_options import RedundantRegressorWarning, check_regressor_rank, recorded, with_defaults

RECIPE = "R3"
RECIPE_VERSION = 1
#: (input lags, output lags, hidden) of the members.
CONFIGS: tuple[tuple[int, int, int], ...] = ((5, 3, 3), (4, 4, 5), (5, 5, 5), (6, 6, 5))
#: Seeded members per configuration: 10 (40 members). With weight decay, measured on the Cascaded
#: Tanks estimation record's two hold-outs (pools of seeds 0-9, median-combined): the mean of the
#: two median RMSEs is 0.497 V with 8 members, 0.505 with 12, 0.474 with 20 and 0.453 with 40
#: (0.456 with the seeds paired otherwise). Without decay the spike had found 20 (40 no better).
MEMBERS = 10
#: The most seeded members per configuration one call takes (a bound on its job list, not advice).
MAX_MEMBERS = 100_000
#: (horizon, epochs) of refine's stages; None is the full window length.
CURRICULUM: tuple[tuple[int | None, int], ...] = ((10, 20), (50, 20), (200, 20), (None, 300))
#: The bound's margin (fraction of the range) and the samples at the max that mean saturation.
MARGIN = 0.2
SATURATION_COUNT = 3
#: refine's weight decay: MATLAB's regularization ratio r (minimise (1 - r) mse + r msw), set from
#: the data as r = min(DECAY x the one-step residual MSE of least-squares ARX at the largest lags
#: (normalised units), MAX_REGULARIZATION). No fixed r suits every record: on the noise-free pendulum
#: r = 1e-6 already breaks the closed loop (radius 1.056 against the plant's 0.978; 1e-7 does not),
#: while Cascaded Tanks wants 1e-3, chosen on its estimation record's two hold-outs (last quarter;
#: central quarter), 10 recipe seeds each: mean of the two median ensemble RMSEs 0.501 V at r = 0,
#: 0.484 at 3e-4, 0.474 at 1e-3 (3 seeds: 3e-3 and 1e-2 worse). The cap is that hold-out optimum; the
#: noise term keeps noise-free data (ARX MSE ~1e-9: r ~1e-8) out of harm's way. Cascaded Tanks (ARX MSE
#: 1.6e-4) sits at the cap. experiments/spikes/cascaded_tanks/regularization/.
DECAY = 10.0
MAX_REGULARIZATION = 1e-3
#: Lags at most this fraction of the shortest episode.
LAG_FRACTION = 0.1
#: Members trained at once (threads=1 each; the result does not depend on it). Measured on the
#: 2-core machine: 5.3-6.8 s per Cascaded Tanks fit against 9.0-10.5 s with 1 (docs/identification-workflow.md).
WORKERS = 2
DECAY_REASON = (
    "weight decay r = min(DECAY x the one-step MSE of least-squares ARX at the largest lags (normalised "
    "units), MAX_REGULARIZATION): it scales with the noise, so noise-free records are left almost free, "
    "and is capped at the value Cascaded Tanks' hold-outs chose"
)
REASON = (
    "capacities are pooled and median-combined rather than one chosen by a hold-out, because on "
    "Cascaded Tanks every hold-out carved from the estimation record preferred the smaller models, "
    "which were worse on the test record, while the mixed pool was better on both hold-outs than any "
    "single configuration"
)


def _episodes(u, y) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(u, y)`` as a list of 2-D float episodes: lists of arrays ``u_i``, ``y_i``, or one list of
    ``(u_i, y_i)`` pairs with ``y`` None, are several episodes."""
    if isinstance(u, (list, tuple)) and y is None:
        pairs = list(u)
    elif isinstance(u, (list, tuple)) and u and all(isinstance(a, np.ndarray) for a in u):
        if not isinstance(y, (list, tuple)) or len(y) != len(u):
            raise DataError("with a list of u episodes, y must be a list of as many episodes", "y")
        pairs = list(zip(u, y))
    else:
        pairs = [(u, y)]
    out = []
    for e, (eu, ey) in enumerate(pairs):
        where = f" (episode {e})" if len(pairs) > 1 else ""
        arrays = []
        for name, a in (("u", eu), ("y", ey)):
            arr = np.asarray(a, dtype=np.float64)
            if arr.ndim == 1:
                arr = arr[:, None]
            if arr.ndim != 2:
                raise DataError(f"{name} must have shape (T,) or (T, n){where}, got {arr.shape}", name)
            bad = ~np.isfinite(arr)
            if bad.any():
                k, c = np.argwhere(bad)[0]
                raise DataError(
                    f"{name} contains NaN or infinite values{where}: first at sample {k}, column {c} ({arr[k, c]})",
                    name,
                )
            arrays.append(np.ascontiguousarray(arr))
        if len(arrays[0]) != len(arrays[1]):
            raise DataError(
                f"u and y must have the same number of samples{where}, got {len(arrays[0])} and {len(arrays[1])}", "y"
            )
        out.append((arrays[0], arrays[1]))
    if not out:
        raise DataError("no data: give u, y or a list of (u, y) episodes", "u")
    shapes = {(a.shape[1], b.shape[1]) for a, b in out}
    if len(shapes) != 1:
        raise DataError(f"every episode must have the same columns, got (n_u, n_y) = {sorted(shapes)}", "u")
    return out


def noise_level(episodes, input_lags: int, output_lags: int) -> float:
    """The one-step residual MSE of least-squares ARX with these lags on ``episodes``, in the
    normalised units refine's errors are in (``mapminmax`` of the data: 2 error / range), averaged
    over the outputs: an estimate of what no model of these lags can fit (noise, unmodelled)."""
    y_all = np.concatenate([ey for _, ey in episodes])
    u_all = np.concatenate([eu for eu, _ in episodes])
    episode = (
        None if len(episodes) == 1 else np.concatenate([np.full(len(eu), i) for i, (eu, _) in enumerate(episodes)])
    )
    arx = ArxModel.fit(u_all, y_all, input_lags=input_lags, output_lags=output_lags, episode=episode)
    span = y_all.max(axis=0) - y_all.min(axis=0)
    span = np.where(span > 0, span, 1.0)
    sse, n = 0.0, 0
    for eu, ey in episodes:
        if len(eu) > arx.max_lag:
            e = 2.0 * (ey[arx.max_lag :] - arx.predict(eu, ey)) / span
            sse, n = sse + float(np.sum(e**2)), n + e.size
    return sse / n if n else 0.0


def output_bound(y: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Step 1 of the recipe: ``(lo, hi, why)`` per output from the data ``y`` (T, n_y)."""
    lo_y, hi_y = y.min(axis=0), y.max(axis=0)
    r = hi_y - lo_y
    r = np.where(r > 0, r, np.maximum(np.abs(hi_y), 1.0))
    lo, hi, why = lo_y - MARGIN * r, hi_y.copy(), []
    for c in range(y.shape[1]):
        at_max = int(np.sum(y[:, c] >= hi_y[c] - 1e-9 * max(1.0, abs(hi_y[c]))))
        if at_max >= SATURATION_COUNT:
            why.append(f"saturation detected at the max ({at_max} samples at {hi_y[c]:g}): hi = max")
        else:
            hi[c] = hi_y[c] + MARGIN * r[c]
            why.append(f"{at_max} sample(s) at the max, no saturation: hi = max + {MARGIN} range")
    return lo, hi, why


def _redundant(episodes, nu: int, ny: int) -> bool:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RedundantRegressorWarning)
        return check_regressor_rank(episodes, nu, [ny] * episodes[0][1].shape[1]) > 0


def _resolve_lags(episodes, cfgs, *, reduce: bool):
    """The configurations with lags the data resolve: where the regressor matrix is rank-deficient
    (noise-free full-state outputs with output lags above 1, say), the output lags and then the
    input lags are lowered one at a time until it is not (``reduce``; the recipe's own
    configurations only). Returns ``(configs, reductions, still_redundant)``; what stays redundant
    is warned about once per configuration, here in the calling thread."""
    out, reductions, redundant = [], [], []
    known: dict[tuple[int, int], bool] = {}  # each lag pair's SVD once

    def deficient(a: int, b: int) -> bool:
        if (a, b) not in known:
            known[a, b] = _redundant(episodes, a, b)
        return known[a, b]

    for nu, ny, h in cfgs:
        a, b = nu, ny
        while reduce and (a > 1 or b > 1) and deficient(a, b):
            if b > 1:
                b -= 1
            else:
                a -= 1
        if (a, b) != (nu, ny):
            reductions.append(
                {"from": [nu, ny, h], "to": [a, b, h], "why": "the regressors at the given lags are rank-deficient"}
            )
        out.append((a, b, h))
    for a, b in dict.fromkeys((a, b) for a, b, _ in out):
        # Still deficient (given configurations, or nothing left to lower): warn, with its advice.
        if deficient(a, b) and check_regressor_rank(episodes, a, [b] * episodes[0][1].shape[1], stacklevel=4):
            redundant.append([a, b])
    return out, reductions, redundant


def _train_member(
    u, y, episode, cfg, seed, curriculum, opts, regularization=0.0, stop: threading.Event | None = None
) -> tuple[NarxModel, float, list[int | str]]:
    """One member: the linear+tansig start and its refinement curriculum. ``stop`` (set on Ctrl-C,
    seen at the next epoch, also in worker threads, where Python delivers no signal) ends it with
    its best weights so far; a Ctrl-C this thread sees does the same and sets ``stop``."""
    stop = threading.Event() if stop is None else stop

    def watch(*_epoch: object) -> bool:
        if stop.is_set():
            raise KeyboardInterrupt  # the binding's sign for "interrupted": best weights kept
        return True

    t0 = time.perf_counter()
    nu, ny, h = cfg
    m = NarxModel.fit(
        u,
        y,
        episode=episode,
        input_lags=nu,
        output_lags=ny,
        hidden=h,
        normalization="standard",
        seed=seed,
        structure="linear+tansig",
        max_epochs=0,
        threads=1,
    )
    lens = [len(u)] if episode is None else np.unique(episode, return_counts=True)[1].tolist()
    shortest = min(n for n in lens if n > m.max_lag) - m.max_lag
    horizons: list[int | str] = []
    for hz, epochs in curriculum:
        if stop.is_set():
            break
        # None: one window per episode over all of it (each episode its own length).
        hz = "full" if hz is None else min(int(hz), shortest)
        horizons.append(hz)
        m = m.refine(
            u,
            y,
            episode=episode,
            horizon=hz,
            max_epochs=epochs,
            validation_fraction=0.0,
            regularization=regularization,
            threads=1,
            progress=watch,
            **opts,
        )
        if m.stop_reason == "interrupted":
            stop.set()
    return m, time.perf_counter() - t0, horizons


def fit(
    u,
    y=None,
    *,
    dt: float | None = None,
    seed: int = 0,
    members: int | None = None,
    configs: Sequence[tuple[int, int, int]] | None = None,
    curriculum: Sequence[tuple[int | None, int]] | None = None,
    workers: int = WORKERS,
    progress: bool = False,
    regularization: float | None = None,
    **options: Any,
) -> NarxEnsemble:
    """Identify a :class:`~servo_pendulum.identify.NarxEnsemble` from logged data (recipe R3, module docstring).

    ``u`` (T,) or (T, n_u), ``y`` (T,) or (T, n_y), one row per sample; or lists of episodes
    ``[u_0, u_1, ...]``, ``[y_0, ...]`` (or one list of ``(u_i, y_i)`` pairs and no ``y``). ``dt``
    [s], the sample period, is required (recorded, not used by the recipe). ``seed``: member i
    gets ``1000 seed + i``. ``members``: seeded members per configuration (default 5), ``configs``:
    the (input lags, output lags, hidden) list (default :data:`CONFIGS`; given, it is not capped),
    ``curriculum``: (horizon or None for full length, epochs) stages: these three shrink the recipe
    (tests, quick looks) and are recorded. ``workers``: members trained at once (threads=1 each; the
    result does not depend on it). ``progress=True``: a bar over the members. Ctrl-C ends the whole
    fit within an epoch: the ensemble of the members trained so far (the running ones at their best
    weights) is returned, with ``provenance["interrupted"]`` True. ``regularization``:
    refine's weight decay ratio r in [0, 1) (default: from the noise, :data:`DECAY`, capped at
    :data:`MAX_REGULARIZATION`). ``options``: trainlm
    options for refine (``mu``, ``mu_dec``, ...), as :meth:`NarxModel.refine` takes them.

    Raises :class:`~servo_pendulum.errors.ConfigError` (``dt`` missing, not positive or not finite,
    bad options) and :class:`~servo_pendulum.errors.DataError` (NaN/inf, naming the array and the
    first bad sample; data too short for the lags).
    """
    if dt is None:
        raise ConfigError("dt (the sample period [s]) is required", "dt")
    try:
        dt = float(dt)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"dt must be a number [s], got {dt!r}", "dt") from e
    if not (np.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be positive and finite [s], got {dt}", "dt")
    if not limits.whole(seed) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed}", "seed")
    per = MEMBERS if members is None else members
    if not limits.whole(per) or per < 1:
        raise ConfigError(f"members must be a positive integer, got {members}", "members")
    if per > MAX_MEMBERS:  # each member is a whole fit: past this the job list alone exhausts memory
        raise ResourceLimitError(f"members must be at most {MAX_MEMBERS} per configuration, got {per}", "members")
    if not limits.whole(workers) or workers < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers}", "workers")
    stages = list(CURRICULUM if curriculum is None else curriculum)
    if not stages or any(
        (h is not None and (not limits.whole(h) or h < 1)) or not limits.whole(e) or e < 0 for h, e in stages
    ):
        raise ConfigError(
            f"curriculum must be (horizon >= 1 or None, epochs >= 0) pairs, got {curriculum!r}", "curriculum"
        )
    opts = with_defaults(options)
    if regularization is not None:
        regularization = limits.real("regularization", regularization)
    if regularization is not None and not (np.isfinite(float(regularization)) and 0.0 <= float(regularization) < 1.0):
        raise ConfigError(f"regularization must be in [0, 1), got {regularization}", "regularization")

    episodes = _episodes(u, y)
    shortest = min(len(eu) for eu, _ in episodes)
    if configs is None:
        cap = int(LAG_FRACTION * shortest)
        if cap < 1:
            raise DataError(
                f"the data are too short for the lags: the shortest episode has {shortest} samples, the recipe "
                f"needs at least {int(np.ceil(1 / LAG_FRACTION))} (lags up to a tenth of it)",
                "u",
            )
        cfgs = [(min(a, cap), min(b, cap), h) for a, b, h in CONFIGS]
        lag_note = f"lags capped at {cap} (a tenth of the shortest episode, {shortest} samples)" if cap < 6 else ""
    else:
        cfgs = [(int(a), int(b), int(h)) for a, b, h in configs]
        if not cfgs:
            raise ConfigError("configs must hold at least one (input lags, output lags, hidden)", "configs")
        lag_note = "configs given"
        biggest = max(max(a, b) for a, b, _ in cfgs)
        if biggest >= shortest:
            raise DataError(
                f"the data are shorter than the lags: largest lag {biggest}, shortest episode {shortest} samples", "u"
            )
    u_all = np.concatenate([eu for eu, _ in episodes])
    y_all = np.concatenate([ey for _, ey in episodes])
    episode = (
        None if len(episodes) == 1 else np.concatenate([np.full(len(eu), i) for i, (eu, _) in enumerate(episodes)])
    )
    lo, hi, why = output_bound(y_all)
    cfgs, reductions, redundant = _resolve_lags(episodes, cfgs, reduce=configs is None)
    biggest_lags = max(cfgs, key=lambda c: max(c[0], c[1]))
    noise = noise_level(episodes, biggest_lags[0], biggest_lags[1]) if regularization is None else None
    if noise is not None:
        reg = min(DECAY * noise, MAX_REGULARIZATION)
    else:
        assert regularization is not None
        reg = float(regularization)

    # Configurations that became equal by lag reduction pool their members (distinct seeds).
    counts = {c: cfgs.count(c) for c in dict.fromkeys(cfgs)}
    jobs = [(cfg, 1000 * int(seed) + i) for cfg, k in counts.items() for i in range(int(per) * k)]
    t0 = time.perf_counter()
    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(jobs), desc="identify.fit members", unit="member")
        except ImportError:
            bar = None

    # Ctrl-C ends the whole fit, not just the member it lands in: the members running stop at their
    # next epoch with their best weights, the ones not started are skipped, and the ensemble of those
    # trained is returned (provenance "interrupted").
    stop = threading.Event()

    def run(job):
        if stop.is_set():
            return None
        cfg, s = job
        out = _train_member(u_all, y_all, episode, cfg, s, stages, options, reg, stop)
        if bar is not None:
            bar.update(1)
        return out

    # The regressors' rank is checked once per configuration, here, where a warning reaches the
    # caller; the members' own checks (the same data) are silenced for the whole pool from this
    # thread, since the filters are process-wide and catch_warnings in a worker is not thread-safe.
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RedundantRegressorWarning)
            if workers > 1 and len(jobs) > 1:
                with ThreadPoolExecutor(max_workers=int(workers)) as pool:
                    futures = [pool.submit(run, j) for j in jobs]
                    try:
                        done = [f.result() for f in futures]
                    except KeyboardInterrupt:
                        stop.set()
                        done = [f.result() for f in futures]
            else:
                done = []
                for j in jobs:
                    try:
                        done.append(run(j))
                    except KeyboardInterrupt:  # between the Rust calls, where Python sees it
                        stop.set()
                        break
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    kept = [(job, r) for job, r in zip(jobs, done) if r is not None]
    if not kept:
        raise KeyboardInterrupt
    jobs, results = [j for j, _ in kept], [r for _, r in kept]

    from servo_pendulum import __version__

    provenance = {
        "kind": "identify.fit",
        "recipe": RECIPE,
        "recipe_version": RECIPE_VERSION,
        "version": __version__,
        "dt": dt,
        "n_samples": int(len(u_all)),
        "n_episodes": len(episodes),
        "n_inputs": int(u_all.shape[1]),
        "n_outputs": int(y_all.shape[1]),
        "seed": int(seed),
        "configs": [list(c) for c in cfgs],
        "config_note": lag_note,
        "redundant_lags": redundant,
        "lag_reductions": reductions,
        "members_per_config": int(per),
        "member_seeds": [s for _, s in jobs],
        "member_configs": [list(c) for c, _ in jobs],
        "curriculum": [[h, e] for h, e in stages],
        "member_horizons": [hz for _, _, hz in results],
        "fit": {"structure": "linear+tansig", "normalization": "standard", "max_epochs": 0},
        "refine": {"validation_fraction": 0.0, "stride": "horizon", "regularization": reg, **recorded(opts)},
        "decay": (
            {
                "DECAY": DECAY,
                "MAX_REGULARIZATION": MAX_REGULARIZATION,
                "arx_lags": list(biggest_lags[:2]),
                "arx_one_step_mse": noise,
                "why": DECAY_REASON,
            }
            if noise is not None
            else "regularization given"
        ),
        "bound": {"lo": lo.tolist(), "hi": hi.tolist(), "why": why, "margin": MARGIN},
        "combination": "step-wise median of the members' clipped free runs",
        "why": REASON,
        "workers": int(workers),
        "interrupted": stop.is_set(),
        "wall_s": wall,
        "member_wall_s": [t for _, t, _ in results],
    }
    ensemble = NarxEnsemble([m for m, _, _ in results], (lo, hi), provenance)
    if len(results) > 1:  # the surrogate env's default uncertainty limit is a multiple of it
        ensemble.record_disagreement(episodes)
    return ensemble
