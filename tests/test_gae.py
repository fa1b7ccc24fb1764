"""GAE with termination, truncation and the epoch cut (OmniSafe's finish_path semantics)."""

import numpy as np

from exotherm.algos.gae import gae, gae_reference

# Three paths in one epoch of 6 steps, gamma = lam = 0.5:
#   t=0,1  terminated at t=1        -> bootstrap 0
#   t=2..4 truncated at t=4          -> bootstrap V(final obs) = 10
#   t=5    cut by the epoch end      -> bootstrap V(next obs) = 4
REWARDS = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
VALUES = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
BOOT = [99.0, 0.0, 99.0, 99.0, 10.0, 4.0]  # 99: ignored (not a path end)
END = [False, True, False, False, True, True]

# by hand: delta_t = r_t + g V_{t+1} - V_t, A_t = delta_t + g l A_{t+1} within a path
ADV = [1.25, 1.0, 3.78125, 5.125, 7.5, 5.0]
TARGET = [1.75, 2.0, 5.28125, 7.125, 10.0, 8.0]
RET = [2.0, 2.0, 7.5, 9.0, 10.0, 8.0]


def test_gae_hand_computed():
    adv, target, ret = gae(np.array(REWARDS), np.array(VALUES), np.array(BOOT), np.array(END), 0.5, 0.5)
    np.testing.assert_allclose(adv, ADV, rtol=1e-6)
    np.testing.assert_allclose(target, TARGET, rtol=1e-6)
    np.testing.assert_allclose(ret, RET, rtol=1e-6)


def test_reference_matches_hand_computed():
    adv, target, ret = gae_reference(REWARDS, VALUES, BOOT, END, 0.5, 0.5)
    np.testing.assert_allclose(adv, ADV)
    np.testing.assert_allclose(target, TARGET)
    np.testing.assert_allclose(ret, RET)


def test_gae_matches_path_by_path_reference_random():
    rng = np.random.default_rng(0)
    n = 400
    r = rng.normal(size=n)
    v = rng.normal(size=n)
    boot = rng.normal(size=n)
    end = rng.random(n) < 0.03
    end[-1] = True
    boot[rng.random(n) < 0.5] = 0.0
    got = gae(r, v, boot, end, 0.995, 0.97)
    want = gae_reference(r, v, boot, end, 0.995, 0.97)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=2e-4, atol=2e-4)
