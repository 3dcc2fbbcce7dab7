"""10,000 sequential PSDA updates with Runnalls reduction keep the belief well formed."""

from __future__ import annotations

import numpy as np

from oacmab import GaussianMixture, psda_update, runnalls_reduce

THRESHOLD = 10  # the paper reduces a belief to 10 mixands whenever it exceeds 10


def test_ten_thousand_psda_updates_with_runnalls() -> None:
    rng = np.random.default_rng(12345)
    n_context, n_labels = 2, 3
    d = n_context * n_labels
    true_theta = rng.uniform(0.0, 1.0, size=(n_context, n_labels))
    belief = GaussianMixture.from_gaussian(np.full(d, 0.5), 5.0 * np.eye(d))
    max_seen = 0
    for step in range(10_000):
        # x = x_c + x_k with binary elements (x = 0 happens and must be handled)
        x = (rng.integers(0, 2, n_context) + rng.integers(0, 2, n_context)).astype(float)
        fp_rate = float(rng.uniform(0.0, 0.5))
        if rng.random() < fp_rate:
            label = int(rng.integers(n_labels))  # a wrong report: uniform over labels
        else:
            logits = true_theta.T @ x
            p = np.exp(logits - logits.max())
            label = int(rng.choice(n_labels, p=p / p.sum()))
        if step % 1000 == 999:
            label = n_labels - 1 - int(np.argmax(true_theta.T @ x))  # an unlikely report
            fp_rate = 0.0 if step % 2000 == 999 else 1.0
        belief, gamma = psda_update(belief, x, label, fp_rate)
        max_seen = max(max_seen, belief.n_components)
        if belief.n_components > THRESHOLD:
            belief = runnalls_reduce(belief, THRESHOLD)

        assert belief.n_components <= THRESHOLD
        assert np.all(np.isfinite(gamma)) and abs(gamma.sum() - 1.0) < 1e-12
        assert np.all(gamma >= 0)
        assert np.all(belief.weights >= 0)
        assert abs(belief.weights.sum() - 1.0) < 1e-9, step
        assert np.all(np.isfinite(belief.weights))
        assert np.all(np.isfinite(belief.means))
        assert np.all(np.isfinite(belief.covs))
        np.testing.assert_array_equal(belief.covs, np.swapaxes(belief.covs, -1, -2))
        np.linalg.cholesky(belief.covs)  # raises LinAlgError unless every cov is SPD
    assert max_seen == 2 * THRESHOLD  # the reduction was exercised at full size
    # Sanity. softmax is invariant to adding a constant to a row Theta[c, :], so the C
    # directions e_c (x) 1_F keep the prior variance 5 exactly; 10,000 mostly correct labels
    # concentrate the belief in the d - C identifiable directions.
    eigenvalues = np.linalg.eigvalsh(belief.cov())
    np.testing.assert_allclose(eigenvalues[-n_context:], 5.0, rtol=1e-6)
    assert np.all(eigenvalues[:-n_context] < 0.01), eigenvalues
