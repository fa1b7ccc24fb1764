"""The running normaliser against a transcription of OmniSafe 0.5.0's Normalizer."""

import jax
import jax.numpy as jnp
import numpy as np

from exotherm.algos.normalize import norm_apply, norm_apply_np, norm_init, norm_push, norm_push_apply, norm_push_batch


class OmniSafeNormalizer:
    """omnisafe/common/normalizer.py (0.5.0), NumPy float64, one sample per call."""

    def __init__(self, shape, clip=5.0):
        self.shape, self.clip, self.first = shape, clip, True
        self.mean = np.zeros(shape)
        self.sumsq = np.zeros(shape)
        self.count = 0
        self.std = np.zeros(shape)

    def normalize(self, x):
        x = np.asarray(x, float)
        raw = x.reshape((1, *self.shape))
        if self.first:
            self.mean = raw.mean(0)
            self.sumsq = ((raw - self.mean) ** 2).sum(0)
            self.count = 1
            self.first = False
        else:
            count = self.count + 1
            mean_raw = raw.mean(0)
            delta = mean_raw - self.mean
            self.mean = self.mean + delta * 1 / count
            self.sumsq = self.sumsq + ((raw - mean_raw) ** 2).sum(0) + delta**2 * self.count * 1 / count
            self.count = count
        with np.errstate(invalid="ignore", divide="ignore"):
            var = self.sumsq / (self.count - 1)
        self.std = np.maximum(np.sqrt(var), 1e-2)
        if self.count <= 1:
            return x
        return np.clip((x - self.mean) / self.std, -self.clip, self.clip)


def _run(shape, xs):
    ref = OmniSafeNormalizer(shape)
    st = norm_init(shape)
    step = jax.jit(norm_push_apply)
    outs, refs = [], []
    for x in xs:
        st, y = step(st, jnp.asarray(x, jnp.float32))
        outs.append(np.asarray(y))
        refs.append(ref.normalize(x))
    return st, ref, np.array(outs), np.array(refs)


def test_vector_normaliser_matches_omnisafe():
    rng = np.random.default_rng(1)
    xs = rng.normal([0.8, 360.0, 0.0], [0.1, 5.0, 0.5], size=(300, 3))
    st, ref, out, want = _run((3,), xs)
    np.testing.assert_array_equal(out[0], xs[0].astype(np.float32))  # first sample passes through
    np.testing.assert_allclose(out, want, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(st.mean, ref.mean, rtol=1e-5)
    np.testing.assert_allclose(st.std, ref.std, rtol=1e-4)
    assert int(st.count) == 300


def test_scalar_normaliser_clip_and_std_floor():
    xs = [0.0] * 50 + [1.0]  # std floor 1e-2 while constant, then a clipped outlier
    st, ref, out, want = _run((), xs)
    np.testing.assert_allclose(out, want, atol=1e-5)
    assert out[-1] == 5.0  # (1 - mean) / std far above the clip
    assert float(st.std) >= 1e-2


def test_apply_without_update_and_numpy_version():
    rng = np.random.default_rng(2)
    xs = rng.normal(size=(50, 2)) * 3 + 1
    st, _, _, _ = _run((2,), xs)
    x = np.array([0.5, -20.0], np.float32)
    y = np.asarray(norm_apply(st, jnp.asarray(x)))
    y_np = norm_apply_np(np.asarray(st.mean), np.asarray(st.std), int(st.count), x)
    np.testing.assert_allclose(y, y_np, rtol=1e-6)
    assert y[1] == -5.0
    assert int(norm_apply(st, jnp.asarray(x)).shape[0]) == 2


def test_batch_push_equals_pushing_one_by_one():
    """norm_push_batch (APG's normaliser): the weighted rows at once = norm_push of each kept row in turn."""
    rng = np.random.default_rng(0)
    x = rng.normal([0.5, 360.0], [0.1, 5.0], size=(3, 40, 2)).astype(np.float32)
    w = rng.random((3, 40)) > 0.3
    a = b = norm_init((2,))
    for xs, ws in zip(x, w, strict=True):
        a = norm_push_batch(a, xs, ws)
        for row in xs[ws]:
            b = norm_push(b, row)
    assert int(a.count) == int(b.count) == int(w.sum())
    for u, v in zip(a, b, strict=True):
        np.testing.assert_allclose(np.asarray(u, float), np.asarray(v, float), rtol=2e-4, atol=1e-3)
