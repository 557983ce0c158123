"""A perturbation kind and a metric, each with its unit (docs/EXTENDING.md, sections 3 and 4)."""
import jax.numpy as jnp

from omnijax import metrics, perturbations

ARM_LENGTH = perturbations.register_kind("demo_arm_length", perturbations.Kind(
    "plant arm length l (1 + eps), the controller keeps the nominal l", "relative",
    {"uniform": [0.02, 0.05]}, {"sign": "random"}, acts_on="parameters",
    apply=lambda draw, eps: draw._replace(plant=draw.plant._replace(l=draw.plant.l * (1 + eps)))))

PEAK_ALT_ERR = metrics.register("demo_peak_alt_err", metrics.Metric(
    init=lambda dtype: jnp.zeros((), dtype),
    accumulate=lambda peak, s: jnp.maximum(peak, s.in_window * jnp.abs(s.x[2] - s.ref[2])),
    finish=lambda peak, n_eval: peak, unit="m"))
