"""Test settings: two host devices (sharding tests), float64 available, strict rank promotion
is not forced globally because the batched code relies on explicit shapes."""
import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
