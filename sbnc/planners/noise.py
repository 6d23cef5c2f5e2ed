"""The noise model Sigma(theta, psi) of eq. (5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def noise_std(theta: jax.Array | float, psi: jax.Array | float, num_knots: int) -> jax.Array:
    """Per-knot standard deviation of eq. (5): sigma_k = theta * (k / K) ** psi.

    Eq. (5) writes Sigma(theta, psi) = theta * diag(1/K, 2/K, ..., 1)^psi (x) I_m. We read
    theta as the *standard-deviation* scale (so theta is in the units of the controls
    and theta = sigma of MPPI when psi = 0), i.e. the perturbation of knot k is
    y_k ~ N(0, sigma_k^2 I_m). psi = 0 gives constant noise over the horizon; a larger
    psi admits noise later in the plan, committing to its early knots.

    Args:
        theta: overall noise scale (> 0).
        psi: time-warping exponent (>= 0).
        num_knots: K, the number of control knots.

    Returns:
        Array of shape (K,), the standard deviation of each knot's perturbation.
    """
    ramp = jnp.arange(1, num_knots + 1, dtype=jnp.float32) / num_knots
    return jnp.asarray(theta, jnp.float32) * ramp ** jnp.asarray(psi, jnp.float32)


def covariance(theta: float, psi: float, num_knots: int, nu: int) -> jax.Array:
    """The full (K*m) x (K*m) covariance of eq. (5), knot-major (for analysis and tests)."""
    return jnp.kron(jnp.diag(noise_std(theta, psi, num_knots) ** 2), jnp.eye(nu))
