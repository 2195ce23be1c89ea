"""identify.fit on servo-pendulum data (issue 11, item 6), shrunk; the full comparison with
``servo-pendulum train`` is ``benchmarks/bench_fit_pendulum.py`` (docs/identification-workflow.md)."""

from __future__ import annotations

import numpy as np

from servo_pendulum import identify
from servo_pendulum.identify import collect, stability
from servo_pendulum.identify.surrogate import closed_loop_fit


def test_fit_on_wide_episodes_with_lags_1_holds_the_closed_loop(surrogate_data):
    # collect_wide's falls leave episodes of 20-50 samples: fit takes the episodes as a list and
    # caps the fixed horizons at the shortest; its full-length stage is one window per episode.
    episodes = [(ep.u, ep.y) for ep in surrogate_data.episodes()]
    ens = identify.fit(
        episodes, dt=surrogate_data.dt, members=2, configs=[(1, 1, 5)], curriculum=[(10, 10), (None, 20)]
    )
    assert ens.provenance["n_episodes"] == len(episodes) and ens.provenance["dt"] == surrogate_data.dt
    assert all(h == [10, "full"] for h in ens.provenance["member_horizons"])
    assert ens.members[0].provenance["refinement"]["windows"] == [len(episodes), 0]
    test = collect(5.0, noise_std=5.0, seed=1000)  # the paper's 5 V excitation, an independent seed
    gain = np.asarray(test.metadata["gain"])
    plant = stability.plant_spectral_radius("paper", gain, test.dt)
    for m in ens.members:
        # measured: radius 0.9780 (the plant 0.9780), worst state 99.89-99.90 % over 5 s
        assert abs(stability.model_spectral_radius(m, gain) - plant) < 0.01
        assert min(closed_loop_fit(m, test)) > 99.0


def test_fit_lowers_lags_the_full_state_cannot_resolve(surrogate_data):
    # Noise-free full state: output lags above 1 make the regressors rank-deficient (y(k-1) is a
    # function of y(k-2), u(k-2)); the recipe lowers them until they are not, and says so.
    episodes = [(ep.u, ep.y) for ep in surrogate_data.episodes()]
    ens = identify.fit(episodes, dt=surrogate_data.dt, members=1, curriculum=[(10, 5)])
    p = ens.provenance
    assert p["lag_reductions"] and all(r["to"][1] == 1 for r in p["lag_reductions"])
    assert all(m.output_lags == [1, 1, 1, 1] for m in ens.members) and p["redundant_lags"] == []
    # Configurations that became equal pool their members under distinct seeds.
    pairs = {(tuple(c), s) for c, s in zip(p["member_configs"], p["member_seeds"])}
    assert len(ens.members) == 4 and len(pairs) == 4
    # The noise-free data get almost no weight decay.
    assert p["refine"]["regularization"] < 1e-7
